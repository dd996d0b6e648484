"""The master over in-process components: ordering, algorithms, loops, bad input."""
import math

import numpy as np
import pytest

from fmus.models import BallScrewPlant, Input, Model, Output, PlantParams
from fmus.models.controller import BacksteppingController, ControllerParams
from fmus.models.params import Params
from fmus.models.trajectory import Trajectory, TrajectoryParams
from orchestrator.cosim.components import ModelComponent
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.master import AlgebraicLoopError, Connection, Master
from orchestrator.study.runner import closed_loop_master, run_closed_loop

from loops import hand_written_loop  # tests/ is on sys.path (pytest rootdir-relative import)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_master_equals_the_hand_written_loop(algorithm):
    n = 3000
    result, stats = run_closed_loop("S1", "R1", "ABFO", stop_time=n * 1e-3, algorithm=algorithm)
    q, u = hand_written_loop(n, jacobi=algorithm == "jacobi")
    assert stats.steps == n and len(result) == n + 1
    # 1e-12: the components see t_n + h where the hand loop has (n + 1) h (one ulp)
    np.testing.assert_allclose(result["plant.q"][:n], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result["controller.u"][:n], u, rtol=0, atol=1e-12)


def test_gauss_seidel_stages_follow_dependencies():
    master = closed_loop_master()
    text = master.describe()
    stage_of = {}
    for k, st in enumerate(master.stages):
        for _, _, outs in st.gets:
            for c, v in outs:
                stage_of[f"{c}.{v}"] = k
    # state outputs first; the network's T_d_hat needs q and q_dot; u needs T_d_hat
    assert stage_of["plant.q"] == 0 and stage_of["trajectory.q_d"] == 0, text
    assert stage_of["estimator.T_d_hat"] == 1, text
    assert stage_of["controller.u"] == 2 and stage_of["controller.T_f_hat"] == 1, text


class _Echo(Model):
    """y = x: direct feedthrough, to build an algebraic loop."""

    identifier = "Echo"
    description = "y = x"
    Params = Params
    inputs = (Input("x", "1", "in"),)
    outputs = (Output("y", "1", "out", depends_on=("x",)),)

    def _reset(self):
        pass

    def _output(self, t, u):
        return self.Outputs(u[0])

    def _update(self, t, u, dt):
        pass


def test_algebraic_loop_is_reported_with_its_variables():
    a, b = ModelComponent("a", _Echo), ModelComponent("b", _Echo)
    with pytest.raises(AlgebraicLoopError, match=r"a\.y.*b\.y|b\.y.*a\.y"):
        Master([a, b], [Connection.parse("a.y -> b.x"), Connection.parse("b.y -> a.x")], 1e-3)
    # Jacobi breaks the loop with a step of delay
    Master([a, b], [Connection.parse("a.y -> b.x"), Connection.parse("b.y -> a.x")], 1e-3, "jacobi")


@pytest.mark.parametrize("text, message", [
    ("plant.nope -> controller.q", "no variable 'nope'"),
    ("plant.q -> controller.u", "is a output; expected input"),
    ("plant.q -> robot.q", "no component 'robot'"),
    ("plant.q controller.q", "is not 'comp.var -> comp.var'"),
])
def test_bad_connections_are_named(text, message):
    comps = [ModelComponent("plant", "BallScrewPlant"), ModelComponent("controller", "BacksteppingController")]
    with pytest.raises(UsageError, match=message):
        Master(comps, [Connection.parse(text)], 1e-3)


def test_bad_step_and_algorithm():
    with pytest.raises(UsageError, match="positive"):
        closed_loop_master(step=0.0)
    with pytest.raises(UsageError, match="unknown algorithm"):
        closed_loop_master(algorithm="newton")


def test_bad_parameter_value_is_named():
    master = closed_loop_master()
    with pytest.raises(UsageError, match="J = -1"):
        master.initialize(0.0, 1.0, {"plant": {"J": -1.0}})
    with pytest.raises(UsageError, match="no variable 'sigma_9'"):
        closed_loop_master().initialize(0.0, 1.0, {"plant": {"sigma_9": 1.0}})


def test_csv_is_readable_by_fmpy(tmp_path):
    from fmpy.util import read_csv

    master = closed_loop_master()
    master.initialize(0.0, 0.5)
    result, _ = master.run(0.0, 0.5, ["plant.q", "controller.u"], csv_path=tmp_path / "out.csv")
    back = read_csv(tmp_path / "out.csv")
    assert back.dtype.names == ("time", "plant.q", "controller.u")
    for name in back.dtype.names:
        np.testing.assert_array_equal(back[name], result[name])


def test_a_run_that_starts_later_keeps_one_clock():
    # a plant started at 1.0 s with a load step at 1.5 s: T_d steps at master time 1.5 s.
    # (Before the base class owned the time, the plant restarted its own clock at 0 and
    # stepped T_d at 2.501 s: measured on main of 2026-12.)
    master = Master([ModelComponent("plant", "BallScrewPlant")], [], 1e-3)
    master.initialize(1.0, 3.0, {"plant": {"load_torque": 0.05, "load_time": 1.5}})
    result, _ = master.run(1.0, 3.0, ["plant.T_d"])
    jumps = np.flatnonzero(np.diff(result["plant.T_d"]))
    assert len(jumps) == 1 and result["time"][jumps[0] + 1] == pytest.approx(1.5, abs=1e-12)
    assert result["plant.T_d"][-1] == 0.05


# -- what is recorded, against a loop stepped by hand ---------------------------------------------
class _Source(Model):
    """y = s with s' = cos(3 t): a state output (no direct feedthrough)."""

    identifier = "Source"
    description = "y = s, s' = cos(3 t)"
    Params = Params
    outputs = (Output("y", "1", "state"),)

    def _reset(self):
        self.s = 0.0

    def _output(self, t, u):
        return self.Outputs(self.s)

    def _update(self, t, u, dt):
        self.s += dt * math.cos(3.0 * t)


class _Gain(Model):
    """y = 2 x (connected), w = x^2 + s (recorded only), both direct feedthrough; s' = x."""

    identifier = "Gain"
    description = "y = 2 x, w = x^2 + s, s' = x"
    Params = Params
    inputs = (Input("x", "1", "in"),)
    outputs = (Output("y", "1", "2 x", depends_on=("x",)), Output("w", "1", "x^2 + s", depends_on=("x",)),
               Output("s", "1", "state"))

    def _reset(self):
        self.s = 0.0

    def _output(self, t, u):
        return self.Outputs(2.0 * u[0], u[0] ** 2 + self.s, self.s)

    def _update(self, t, u, dt):
        self.s += dt * u[0]


_CHAIN = ["source.y -> gain.x", "gain.y -> sink.x"]  # two direct-feedthrough components in a row
_RECORDED = ["source.y", "gain.y", "gain.w", "gain.s", "sink.y", "sink.w", "sink.s"]


def _hand_stepped_chain(start: float, h: float, n: int, jacobi: bool) -> np.ndarray:
    """The rows (time first, then _RECORDED) of source -> gain -> sink, stepped by hand.

    Gauss-Seidel: each output from the inputs of the same instant. Jacobi: every output
    sampled with the inputs of the previous instant (start values 0 at the first), the
    inputs then set from those samples, and the step taken with them. The last row, at
    start + n h, is exchanged and recorded without a step."""
    s_src = s_gain = s_sink = 0.0
    x_gain = x_sink = 0.0  # the inputs' start values
    rows = []
    for k in range(n + 1):
        t = start + k * h
        y_src = s_src
        if not jacobi:
            x_gain = y_src
        y_gain, w_gain = 2.0 * x_gain, x_gain ** 2 + s_gain
        if not jacobi:
            x_sink = y_gain
        y_sink, w_sink = 2.0 * x_sink, x_sink ** 2 + s_sink
        rows.append((t, y_src, y_gain, w_gain, s_gain, y_sink, w_sink, s_sink))
        if jacobi:
            x_gain, x_sink = y_src, y_gain
        if k < n:
            s_src += h * math.cos(3.0 * t)
            s_gain += h * x_gain
            s_sink += h * x_sink
    return np.array(rows)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_recorded_rows_are_those_of_a_hand_stepped_loop(algorithm):
    # Gauss-Seidel records a direct-feedthrough output computed from the same step's inputs
    # (also one that is recorded but drives nothing, gain.w); Jacobi records the outputs it
    # sampled before any input changed. The components are listed downstream first, so that
    # reading them in the system's order would be wrong; the run starts at 0.5 s, and the last
    # row is at 0.5 + 40 h.
    start, h, n = 0.5, 0.01, 40
    comps = [ModelComponent("sink", _Gain), ModelComponent("gain", _Gain), ModelComponent("source", _Source)]
    master = Master(comps, [Connection.parse(c) for c in _CHAIN], h, algorithm)
    master.initialize(start, start + n * h)
    result, stats = master.run(start, start + n * h, _RECORDED)
    expected = _hand_stepped_chain(start, h, n, jacobi=algorithm == "jacobi")
    assert stats.steps == n and len(result) == n + 1
    np.testing.assert_allclose(result["time"], expected[:, 0], rtol=0, atol=1e-12)
    for j, name in enumerate(_RECORDED, start=1):
        np.testing.assert_allclose(result[name], expected[:, j], rtol=0, atol=1e-12, err_msg=name)
    assert result["time"][-1] == pytest.approx(start + n * h, abs=1e-12)
