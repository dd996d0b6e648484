"""The master over in-process components: ordering, algorithms, loops, bad input."""
import math

import numpy as np
import pytest

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.blocks import Block, Variable
from fmus.models.controller import BacksteppingController, ControllerInputs, ControllerParams
from fmus.models.params import Params
from fmus.models.trajectory import REFERENCES, Trajectory
from orchestrator.components import BlockComponent
from orchestrator.errors import UsageError
from orchestrator.master import AlgebraicLoopError, Connection, Master
from orchestrator.runner import closed_loop_master, run_closed_loop


def hand_written_loop(n, jacobi=False, dt=1e-3):
    """The closed loop written out by hand, independently of the master."""
    plant = BallScrewPlant(PlantParams(), dt)
    ctrl = BacksteppingController(ControllerParams(mode=1))
    traj = Trajectory(REFERENCES["R1"])
    q, u = [], []
    x_prev = ControllerInputs(0, 0, 0, 0, 0)  # inputs before the first exchange: start values
    for k in range(n):
        r = traj(k * dt)
        m = plant.measured
        x = ControllerInputs(r.q_d, r.q_d_dot, r.q_d_ddot, m.q, m.q_dot, 0.0, plant.z, plant.T_d)
        if jacobi:
            # u is sampled before this step's inputs are set: computed from x_prev
            out = ctrl.output(x_prev)
            ctrl.update(x, ctrl.output(x), dt)
            x_prev = x
        else:
            out = ctrl.output(x)
            ctrl.update(x, out, dt)
        q.append(m.q)
        u.append(out.u)
        plant.step(out.u, dt)
    return np.array(q), np.array(u)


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


class _Echo(Block):
    """y = x: direct feedthrough, to build an algebraic loop."""

    model_identifier = "Echo"
    description = "y = x"
    params_class = Params
    signals = (Variable("x", "input", "1", "in"), Variable("y", "output", "1", "out", depends_on=("x",)))

    def _build(self, params):
        class M:
            def state(self):
                return None
        return M()

    def _step(self, t, dt):
        pass

    def _evaluate(self):
        self.values["y"] = self.values["x"]


def test_algebraic_loop_is_reported_with_its_variables():
    a, b = BlockComponent("a", _Echo()), BlockComponent("b", _Echo())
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
    comps = [BlockComponent("plant", "BallScrewPlant"), BlockComponent("controller", "BacksteppingController")]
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
