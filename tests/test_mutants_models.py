"""Tests written for mutants of fmus/models that survived the unit tests (bench/MUTATION.md).

Each test checks the models against something independent of the code under test: a
closed form (the Erlang step response of a chain of lags, the minimum-jerk profile),
scipy (lsim), a symmetry (linearity in J, scale invariance of the network's inputs,
periodicity), a hand computation, or the documented message a user reads. Tolerances are
stated where the comparison is not exact; the random numbers are seeded.
"""
from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest
from scipy import signal

from fmus.models import ModelInstance
from fmus.models.dob import BinomialLowPass, DisturbanceObserver, DobParams
from fmus.models.errors import InputError, ModelError, ParameterError
from fmus.models.estimator import DekfRnnEstimator, EstimatorParams
from fmus.models.plant import BallScrewPlant
from fmus.models.trajectory import POINT_TO_POINT, Trajectory, TrajectoryParams


def erlang_step(omega: float, order: int, t: float) -> float:
    """Step response at t of (omega / (s + omega))^order from rest: the Erlang CDF
    1 - exp(-omega t) sum_{k < order} (omega t)^k / k!."""
    x = omega * t
    return 1.0 - math.exp(-x) * sum(x**k / math.factorial(k) for k in range(order))


# -- dob.py ----------------------------------------------------------------------------------
def test_low_pass_default_sample_time_is_one_millisecond():
    # one held step of w = 1 from rest: the Erlang CDF at omega T (relative 1e-12)
    lp = BinomialLowPass(50.0, 3, 1)
    lp.update([1.0])
    assert lp.output[0] == pytest.approx(erlang_step(50.0, 3, 1e-3), rel=1e-12)


def test_low_pass_takes_a_new_sample_time_when_the_step_changes():
    lp = BinomialLowPass(50.0, 3, 1, 1e-3)
    lp.update([1.0], 4e-3)  # a 4 ms step on a filter made for 1 ms
    assert lp.output[0] == pytest.approx(erlang_step(50.0, 3, 4e-3), rel=1e-12)
    lp.update([1.0], 4e-3)
    assert lp.output[0] == pytest.approx(erlang_step(50.0, 3, 8e-3), rel=1e-12)


@pytest.mark.parametrize("order", [4, 5])
def test_second_derivative_of_one_channel_matches_lsim(order):
    # Q s^2 w of channel 1 of 3 against scipy's lsim of omega^n s^2 / (s + omega)^n on the
    # held input (absolute 1e-7 on values up to ~1e2); order >= 4, where x[-3] is not row 0
    omega, T = 40.0, 1e-3
    t = np.arange(0.0, 0.5, T)
    w = np.sin(2 * np.pi * 3 * t) + 0.5 * t**2
    lp = BinomialLowPass(omega, order, 3, T)
    got = []
    for wk in w:
        got.append(lp.second_derivative_of(1))
        lp.update([0.0, wk, 0.0])
    den = np.poly(-omega * np.ones(order))
    _, ref, _ = signal.lsim(([omega**order, 0, 0], den), w, t, interp=False)
    np.testing.assert_allclose(got[1:], ref[1:], rtol=0, atol=1e-7)


def test_low_pass_state_with_integer_entries_loads_as_floats():
    # a hand-written (or JSON from another writer) state may hold integers
    lp = BinomialLowPass(50.0, 3, 2, 1e-3)
    lp.load_state({"T": 1e-3, "x": [[1, 2], [1, 2], [1, 2]]})  # at rest at w = (1, 2)
    lp.update([1.0, 2.0])
    np.testing.assert_allclose(lp.output, [1.0, 2.0], rtol=1e-14)


def test_dob_default_sample_time_is_one_millisecond():
    # at rest (q constant), a torque step u = 1: T_d_dob is Q[u], the Erlang CDF (relative 1e-12)
    dob = DisturbanceObserver(DobParams(omega=50.0, order=3))
    dob.update(1.0, 0.0, 0.0)
    assert dob.T_d_dob == pytest.approx(erlang_step(50.0, 3, 1e-3), rel=1e-12)


def test_dob_uses_its_sample_time_and_each_steps_size():
    dob = DisturbanceObserver(DobParams(omega=50.0, order=3), T=1e-2)
    dob.update(1.0, 0.25, 0.0)  # u - T_f_hat = 0.75
    assert dob.T_d_dob == pytest.approx(0.75 * erlang_step(50.0, 3, 1e-2), rel=1e-12)
    dob = DisturbanceObserver(DobParams(omega=50.0, order=3), T=1e-3)
    dob.update(1.0, 0.0, 0.0, 5e-3)
    assert dob.T_d_dob == pytest.approx(erlang_step(50.0, 3, 5e-3), rel=1e-12)


def test_dob_reset_holds_the_extra_channels_at_their_values():
    # at rest: each channel of the low-pass holds its constant input (DC gain 1)
    dob = DisturbanceObserver(extra=2)
    dob.reset(0.3, (1.5, -2.0))
    np.testing.assert_array_equal(dob.filtered(), [1.5, -2.0])
    dob.update(0.0, 0.0, 0.3, extra=(1.5, -2.0))
    np.testing.assert_allclose(dob.filtered(), [1.5, -2.0], rtol=1e-14)
    dob.reset(0.3)  # without values: the extra channels at 0
    np.testing.assert_array_equal(dob.filtered(), [0.0, 0.0])
    assert dob.T_d_dob == 0.0


# -- estimator.py ----------------------------------------------------------------------------
def est_params(**flat):
    return EstimatorParams.from_flat(flat)


def test_estimator_message_for_another_network_size():
    with pytest.raises(ParameterError, match=r"the estimator's network takes exactly 2 inputs \(q_dot and q, scaled\)"):
        from fmus.models.rnn_learner import RnnParams

        EstimatorParams(network=RnnParams(n_inputs=3))


def test_estimator_dob_steps_with_the_step_it_is_given():
    # still at q = 0 with a torque u = 1 held for 4 ms on an estimator built for 1 ms:
    # T_d_dob = Q[u] at 4 ms, the Erlang CDF of the DOB's chain (omega 20, order 3; relative 1e-12)
    est = DekfRnnEstimator(est_params(), step=1e-3)
    est.update(0.0, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], 4e-3)
    assert est.output(est.t, [0.0] * 7).T_d_dob == pytest.approx(erlang_step(20.0, 3, 4e-3), rel=1e-12)


def test_estimator_dob_uses_the_estimators_inertia():
    # T_d_dob = Q[u - T_f_hat] - J Q[s^2 q]: with u = T_f_hat = 0 it is proportional to J
    # (relative 1e-12); the position accelerates (q = t^2 / 2 + 0.01 sin(40 t))
    runs = {}
    for J in (0.246, 0.5):
        est = DekfRnnEstimator(est_params(J=J, learning=0))
        out = []
        for k in range(200):
            t = k * 1e-3
            q = 0.5 * t * t + 0.01 * math.sin(40 * t)
            est.update(t, [q, t, 0.0, 0.0, 0.0, 0.0, 0.0], 1e-3)
            out.append(est.T_d_dob)
        runs[J] = np.array(out)
    assert np.max(np.abs(runs[0.246])) > 1e-3
    np.testing.assert_allclose(runs[0.5] / 0.5, runs[0.246] / 0.246, rtol=1e-12, atol=0)


def test_estimator_starts_its_filters_at_rest_at_the_first_sample():
    # held still at q = 0.5 from the first sample on: nothing accelerates, so T_d_dob stays 0
    # (absolute 1e-12), and the filtered network inputs are the inputs themselves
    est = DekfRnnEstimator(est_params(learning=0))
    for k in range(50):
        est.update(k * 1e-3, [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1e-3)
        assert abs(est.T_d_dob) < 1e-12
    np.testing.assert_allclose(est.dob.filtered()[:2], est.features(0.5, 0.0), rtol=1e-13)


def test_estimator_outputs_before_any_update_and_when_disabled():
    est = DekfRnnEstimator()
    assert est.output(0.0, [0.0] * 7).innovation == 0.0  # no update yet: no innovation
    off = DekfRnnEstimator(est_params(enabled=0))
    for k in range(20):
        off.update(k * 1e-3, [0.01 * k, 0.3, 1.0, 0.2, 0.1, -0.1, 0.05], 1e-3)
        assert tuple(off.output(off.t, [0.01 * k, 0.3, 1.0, 0.2, 0.1, -0.1, 0.05])) == (0.0, 0.0, 0.0, 0.0)


def test_estimator_innovation_output_is_target_minus_prediction_with_frozen_weights():
    # learning off and training on the raw inputs: the training stream sees what the prediction
    # stream sees, with the same weights, so innovation(n) = T_d_dob(n) - T_d_hat(n) (exactly)
    est = DekfRnnEstimator(est_params(learning=0, align_inputs=0))
    rng = np.random.default_rng(5)
    for k in range(100):
        q, q_dot = 0.1 * math.sin(0.02 * k), 0.2 * math.cos(0.02 * k)
        before = est.output(est.t, [q, q_dot, 0.0, 0.0, 0.0, 0.0, 0.0])
        est.update(k * 1e-3, [q, q_dot, float(rng.normal(0.0, 0.3)), 0.0, 0.0, 0.0, 0.0], 1e-3)
        after = est.output(est.t, [q, q_dot, 0.0, 0.0, 0.0, 0.0, 0.0])
        assert after.innovation == before.T_d_dob - before.T_d_hat
        assert after.T_d_dob == est.T_d_dob


def test_estimator_state_round_trip_restores_the_outputs():
    est = DekfRnnEstimator(est_params(learning_delay=0.0, dead_zone=0.0))
    for k in range(300):
        est.update(k * 1e-3, [0.05 * math.sin(0.01 * k), 0.5 * math.cos(0.01 * k), 0.1, 0.02, 0.01, -0.01, 0.02], 1e-3)
    fresh = DekfRnnEstimator(est_params(learning_delay=0.0, dead_zone=0.0))
    fresh.load_state(json.loads(json.dumps(est.state())))
    x = [0.01, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert tuple(fresh.output(fresh.t, x)) == tuple(est.output(est.t, x))


def test_estimator_features_are_scale_invariant():
    # the network sees q_dot / q_dot_scale and q / q_scale: doubling q_scale and the position,
    # halving q_dot_scale and the velocity, gives the same network input and output (exactly)
    a = DekfRnnEstimator(est_params(q_scale=0.1, q_dot_scale=0.1))
    b = DekfRnnEstimator(est_params(q_scale=0.2, q_dot_scale=0.05))
    assert a.features(0.03, 0.4) == pytest.approx((4.0, 0.3), rel=1e-15)
    for q, q_dot in ((0.03, 0.4), (-0.2, 0.05)):
        assert a.T_d_hat(q, q_dot) == b.T_d_hat(2 * q, q_dot / 2)


@pytest.mark.parametrize("q, q_dot, says", [(math.nan, 0.1, "q = nan"), (0.1, math.inf, "q_dot = inf")])
def test_estimator_features_refuse_a_non_finite_input_by_name(q, q_dot, says):
    with pytest.raises(InputError, match=f"estimator inputs .*{says}.* must be finite"):
        DekfRnnEstimator().features(q, q_dot)


def test_estimator_learns_from_the_learning_delay_on():
    # learning_delay = 0.1 s: no weight update before t = 0.1 s, one at t = 0.1 s itself
    est = DekfRnnEstimator(est_params(learning_delay=0.1, dead_zone=0.0))
    w0 = est.learner.w.copy()
    for k in range(100):  # t = 0 .. 0.099 s, torque steps that the DOB sees
        est.update(k * 1e-3, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], 1e-3)
    np.testing.assert_array_equal(est.learner.w, w0)
    est.update(0.1, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], 1e-3)
    assert not np.array_equal(est.learner.w, w0)


# -- trajectory.py ---------------------------------------------------------------------------
def test_point_to_point_mid_move_is_the_minimum_jerk_midpoint():
    # s = 1/2: position 10/8 - 15/16 + 6/32 = 1/2 of the stroke, the peak velocity 15/8 A / T,
    # zero acceleration (T = move_fraction / (2 frequency) = 1.2 s); relative 1e-12
    p = TrajectoryParams(shape=POINT_TO_POINT, amplitude=0.5, frequency=0.25, move_fraction=0.6, offset=0.1)
    r = Trajectory(p).reference(0.6)
    assert r.q_d == pytest.approx(0.1 + 0.25, rel=1e-12)
    assert r.q_d_dot == pytest.approx(15 / 8 * 0.5 / 1.2, rel=1e-12)
    assert r.q_d_ddot == pytest.approx(0.0, abs=1e-12)
    # the way back, half a period later: the midpoint again, moving down
    back = Trajectory(p).reference(2.0 + 0.6)
    assert back.q_d == pytest.approx(0.1 + 0.25, rel=1e-12) and back.q_d_dot == pytest.approx(-15 / 8 * 0.5 / 1.2)


def test_point_to_point_repeats_every_period():
    p = TrajectoryParams(shape=POINT_TO_POINT, amplitude=0.5, frequency=0.25, move_fraction=0.6)
    traj = Trajectory(p)
    for t in np.linspace(0.05, 3.95, 40):
        a, b = traj.reference(t), traj.reference(t + 4.0)
        assert b == pytest.approx(a, abs=1e-12)  # absolute 1e-12 (t + 4 s rounds)


# -- contract.py -----------------------------------------------------------------------------
def _model(name: str, bases=(), **attrs):
    """A Model subclass made here, so that its class creation runs inside the test."""
    from fmus.models.contract import Model
    from fmus.models.params import Params

    body = {"identifier": name, "description": "made by a test", "Params": Params, "_reset": lambda self: None,
            "_output": lambda self, t, u: self.Outputs(*([t] * len(self.outputs))),
            "_update": lambda self, t, u, dt: None, **attrs}
    return type(name, bases or (Model,), body)


def test_a_model_class_gets_named_tuples_of_its_declarations():
    from fmus.models.contract import Input, Output

    M = _model("Two", inputs=(Input("a", "m", "first", 1.0), Input("b", "s", "second", 2.0)),
               outputs=(Output("y", "1", "out", ("a",)),))
    assert M.Inputs._fields == ("a", "b") and tuple(M.Inputs()) == (1.0, 2.0)  # the start values
    assert M.Inputs.__name__ == "TwoInputs" and M.Outputs.__name__ == "TwoOutputs"
    assert M.Outputs._fields == ("y",)
    # a subclass that declares only its inputs, or only its outputs, gets both tuples anew
    only_in = _model("OnlyIn", (M,), inputs=(Input("a", "m", "first"), Input("c", "1", "third", 3.0)))
    assert only_in.Inputs._fields == ("a", "c") and tuple(only_in.Inputs()) == (0.0, 3.0)
    assert only_in.Outputs.__name__ == "OnlyInOutputs" and only_in.Outputs._fields == ("y",)
    only_out = _model("OnlyOut", (M,), outputs=(Output("z", "1", "out"), Output("w", "1", "out")))
    assert only_out.Outputs._fields == ("z", "w") and only_out.Inputs.__name__ == "OnlyOutInputs"
    # one that declares neither keeps its base's
    assert _model("Neither", (M,)).Inputs is M.Inputs


def test_an_output_depending_on_an_unknown_input_is_refused_by_name():
    from fmus.models.contract import Input, Output

    with pytest.raises(TypeError, match=r"^Bad\.y depends on \['nope'\], which are not inputs$"):
        _model("Bad", inputs=(Input("a", "1", "in"),), outputs=(Output("y", "1", "out", ("a", "nope")),))


def test_output_is_evaluated_at_the_time_asked_for():
    # the sine reference at t = 0.3 s, not at the model's own time: A sin(2 pi f t) (relative 1e-15)
    traj = Trajectory(TrajectoryParams(amplitude=0.05, frequency=0.2))
    assert traj.output(0.3).q_d == pytest.approx(0.05 * math.sin(2 * math.pi * 0.2 * 0.3), rel=1e-15)


def test_loading_another_models_state_names_both():
    state = BallScrewPlant().state()
    with pytest.raises(Exception, match=r"^a state of 'BallScrewPlant' cannot be loaded into Trajectory$"):
        Trajectory().load_state(state)


def test_parameter_variables_carry_unit_description_type_and_range():
    # what the modelDescription lists, as the declarations in plant.py and sensors.py state them
    v = {x.name: x for x in BallScrewPlant.variables()}
    assert (v["J"].causality, v["J"].unit, v["J"].description, v["J"].type, v["J"].range, v["J"].start) == (
        "parameter", "kg.m2", "inertia of motor and ball-screw", "Real", "(0, inf)", 0.246)
    d = v["dac_bits"]
    assert (d.unit, d.description, d.type, d.range, d.start) == (
        "1", "DAC bits; 0 = ideal actuator (clamp only)", "Integer", "an integer in [0, 32]", 12)
    assert v["ripple_phase"].range == "(-inf, inf)"


# -- params.py -------------------------------------------------------------------------------
def test_range_text_of_every_kind_of_bound():
    from fmus.models.params import ParamSpec

    assert ParamSpec("s", "x", lt=1.5).range_text() == "(-inf, 1.5)"
    assert ParamSpec("s", "x", gt=0.0, le=2.0).range_text() == "(0, 2]"
    assert ParamSpec("s", "x", ge=1.0, integer=True).range_text() == "an integer in [1, inf)"
    assert ParamSpec("s", "x").range_text() == "(-inf, inf)"


def _records():
    """Two levels of nested records, made here so that flattening runs inside the test."""
    import dataclasses

    from fmus.models.params import Params, group, param

    @dataclasses.dataclass(frozen=True)
    class Inner(Params):
        a: float = param(1.0, "m", "length a", gt=0.0)
        n: int = param(2, "1", "count", ge=1, le=9, integer=True)

    @dataclasses.dataclass(frozen=True)
    class Middle(Params):
        x: float = param(0.5, "s", "time x")
        inner: Inner = group(Inner, prefix="in_", names={"n": "count"}, describe="inner {}",
                             ranges={"n": {"le": 4}})

    @dataclasses.dataclass(frozen=True)
    class Outer(Params):
        middle: Middle = group(Middle, prefix="m_", describe="middle {}", default=Middle(x=0.25))
        y: float = param(3.0, "1", "y")

    return Inner, Middle, Outer


def test_nested_records_flatten_with_prefixes_renames_descriptions_and_ranges():
    Inner, Middle, Outer = _records()
    flat = Middle.flat_params()
    assert list(flat) == ["x", "in_a", "count"]
    assert [(f.path, f.default) for f in flat.values()] == [(("x",), 0.5), (("inner", "a"), 1.0), (("inner", "n"), 2)]
    assert flat["in_a"].spec.description == "inner length a" and flat["in_a"].spec.unit == "m"
    assert flat["count"].spec.range_text() == "an integer in [1, 4]"  # the group's narrower bound
    outer = Outer.flat_params()
    assert list(outer) == ["m_x", "m_in_a", "m_count", "y"]
    assert outer["m_in_a"].spec.description == "middle inner length a"
    assert outer["m_count"].spec.range_text() == "an integer in [1, 4]"
    assert outer["m_x"].default == 0.25  # the group's default record
    o = Outer.from_flat(m_count=3, m_in_a=2.0)
    assert (o.middle.inner.n, o.middle.inner.a, o.middle.x, o.y) == (3, 2.0, 0.25, 3.0)
    assert o.flat() == {"m_x": 0.25, "m_in_a": 2.0, "m_count": 3, "y": 3.0}
    with pytest.raises(ParameterError, match=r"^Outer\.m_count = 5 is out of range; allowed: an integer in \[1, 4\]$"):
        Outer.from_flat(m_count=5)


def test_a_flat_name_used_twice_is_refused():
    import dataclasses

    from fmus.models.params import Params, group, param

    Inner, _, _ = _records()

    @dataclasses.dataclass(frozen=True)
    class Twice(Params):
        a: float = param(1.0, "m", "clashes with Inner.a")
        inner: Inner = group(Inner)

    with pytest.raises(TypeError, match=r"^Twice: the flat parameter name 'a' is used twice$"):
        Twice.flat_params()


# -- instance.py -----------------------------------------------------------------------------
def test_instance_reads_any_mix_of_variables_before_and_after_initialization():
    from fmus.models.controller import BacksteppingController

    inst = ModelInstance(BacksteppingController)
    i = inst.index
    assert inst.get_many([i["u"], i["y_1"]]) == [0.0, 0.0]  # outputs before initialization: their start
    assert inst.get(i["E_hat"]) == 0.0
    inst.initialize(0.0)
    inst.set(i["q_d"], 0.1)
    inst.set(i["q"], 0.125)
    y_1 = 0.125 - 0.1  # the output y_1 = q - q_d
    assert inst.get_many([i["k_1"], i["q"], i["y_1"]]) == [20.0, 0.125, y_1]
    assert inst.get_many((i["y_1"], i["q_d"])) == [y_1, 0.1]
    assert inst.get_many([i["y_1"]]) == [y_1]  # another list of the same outputs: its own plan
    assert inst.get_many([i["u"], i["y_1"]])[1] == y_1


def test_instance_computes_the_outputs_once_until_an_input_they_depend_on_changes():
    from fmus.models.estimator import DekfRnnEstimator

    calls = []

    class Counting(DekfRnnEstimator):
        def _output(self, t, u):
            calls.append(t)
            return super()._output(t, u)

    inst = ModelInstance(Counting)
    inst.initialize(0.0)
    outs = [inst.index[n] for n in ("T_d_hat", "T_d_dob", "innovation")]
    inst.get_many(outs)
    inst.get_many(outs)
    assert len(calls) == 1
    inst.set_many([inst.index["u"]], [0.5])  # no output depends on u directly
    inst.get_many(outs)
    assert len(calls) == 1
    inst.set_many([inst.index["q"]], [0.0])  # the first input, set to the value it has: nothing changed
    inst.get_many(outs)
    assert len(calls) == 1
    inst.set_many([inst.index["q"]], [0.01])  # T_d_hat depends on q
    inst.get_many(outs)
    assert len(calls) == 2


def test_instance_initializes_at_the_start_time_given_or_zero():
    # the sine reference q_d = A sin(2 pi f t), q_d_dot = A 2 pi f cos(2 pi f t) (relative 1e-15)
    w = 2 * math.pi * 0.2
    inst = ModelInstance(Trajectory)
    inst.initialize()
    assert inst.get(inst.index["q_d"]) == 0.0
    assert inst.get(inst.index["q_d_dot"]) == pytest.approx(0.05 * w, rel=1e-15)
    inst.initialize(0.25)
    assert inst.get(inst.index["q_d"]) == pytest.approx(0.05 * math.sin(w * 0.25), rel=1e-15)


def test_instance_messages_name_the_model_and_the_variable():
    inst = ModelInstance(BallScrewPlant)
    with pytest.raises(ModelError, match=r"^BallScrewPlant: a step before initialization$"):
        inst.do_step(0.0, 1e-3)
    with pytest.raises(InputError, match=r"^BallScrewPlant: input u = nan is not finite; "
                                         r"check the component that drives it$"):
        inst.set(inst.index["u"], math.nan)
    with pytest.raises(InputError, match=r"^BallScrewPlant: q is an output; it cannot be set$"):
        inst.set(inst.index["q"], 1.0)  # the first output
    with pytest.raises(InputError, match=r"^BallScrewPlant: input u = inf is not finite"):
        inst.set_many([inst.index["u"]], [math.inf])
    with pytest.raises(InputError, match=r"^BallScrewPlant: q is an output; it cannot be set$"):
        inst.set_many([inst.index["q"]], [1.0])


def test_instance_retunes_a_tunable_parameter_after_initialization():
    from fmus.models.controller import BacksteppingController

    inst = ModelInstance(BacksteppingController)
    inst.initialize(0.0)
    for setter in (lambda i, v: inst.set(i, v), lambda i, v: inst.set_many([i], [v])):
        setter(inst.index["k_1"], 30.0)
        assert inst.model.params.k_1 == 30.0 and inst.get(inst.index["k_1"]) == 30.0
        inst.set(inst.index["k_1"], 20.0)
    with pytest.raises(ParameterError, match="k_2 = -1 1/s is out of range"):
        inst.set_many([inst.index["k_2"]], [-1.0])


def test_instance_set_many_sets_parameters_and_inputs_of_any_model():
    # a model with fewer parameters than inputs: indices of parameters and inputs do not overlap
    import dataclasses

    from fmus.models.contract import Input, Output
    from fmus.models.params import Params, param

    @dataclasses.dataclass(frozen=True)
    class OneParam(Params):
        gain: float = param(2.0, "1", "gain")

    M = _model("Gain", Params=OneParam, inputs=tuple(Input(n, "1", n) for n in ("a", "b", "c")),
               outputs=(Output("y", "1", "gain * a", ("a",)),),
               _output=lambda self, t, u: self.Outputs(self.params.gain * u[0]))
    inst = ModelInstance(M)
    i = inst.index
    inst.set_many([i["gain"], i["a"], i["b"]], [3.0, 0.5, 0.0])
    assert inst.parameters["gain"] == 3.0 and inst.u == [0.5, 0.0, 0.0]
    inst.initialize(0.0)
    assert inst.get(i["y"]) == 1.5
    inst.set_many([i["a"], i["c"]], [0.5, 7.0])
    assert inst.u == [0.5, 0.0, 7.0] and inst.get(i["y"]) == 1.5


# -- friction.py -----------------------------------------------------------------------------
def test_steady_state_friction_at_rest_is_zero():
    from fmus.models.friction import LuGre

    assert LuGre().steady_state(0.0) == 0.0
    assert LuGre().steady_state(-0.0) == 0.0


# -- controller.py ---------------------------------------------------------------------------
def test_controller_outputs_its_initial_estimates_from_the_nominal_model():
    # alpha0_hat = sigma_0, alpha3_hat = sigma_0 sigma_1, alpha4_hat = sigma_1 + sigma_2 (AB: sigma_2),
    # z0_hat = z1_hat = E_hat = 0 (ControllerParams' descriptions; paper Table 1)
    from fmus.models.controller import AB, ABFO, BacksteppingController, ControllerParams

    x = [0.0] * 8
    out = BacksteppingController(ControllerParams(mode=ABFO)).output(0.0, x)
    assert (out.z0_hat, out.z1_hat, out.E_hat) == (0.0, 0.0, 0.0)
    assert (out.alpha0_hat, out.alpha3_hat, out.alpha4_hat) == pytest.approx((86.4, 86.4 * 4.7, 4.71), rel=1e-15)
    assert BacksteppingController(ControllerParams(mode=AB)).output(0.0, x).alpha4_hat == 0.01
    given = ControllerParams(alpha0_hat_0=50.0, alpha3_hat_0=0.0, alpha4_hat_0=0.0, z0_hat_0=1e-4, z1_hat_0=-1e-4,
                             E_hat_0=0.2)
    out = BacksteppingController(given).output(0.0, x)
    assert tuple(out)[4:10] == (1e-4, -1e-4, 50.0, 0.0, 0.0, 0.2)


def _drive_controller(ctrl, n, k0=0):
    for k in range(k0, k0 + n):
        t = k * 1e-3
        x = [0.05 * math.sin(t), 0.05 * math.cos(t), -0.05 * math.sin(t), 0.049 * math.sin(t),
             0.05 * math.cos(t) + 0.01, 0.002, 1e-4, 0.003]
        ctrl.update(t, x, 1e-3 if k % 7 else 2e-3)
    return x


@pytest.mark.parametrize("mode", [0, 1, 2])
def test_controller_state_round_trip_through_json(mode):
    # the restored controller continues exactly as the original (outputs and state, bit-identical)
    from fmus.models.controller import BacksteppingController, ControllerParams

    a = BacksteppingController(ControllerParams(mode=mode, u_max=0.05))  # saturates now and then
    _drive_controller(a, 300)
    saved = json.loads(json.dumps(a.state()))
    b = BacksteppingController(ControllerParams(mode=mode, u_max=0.05))
    b.load_state(saved)
    assert b.saturated == a.saturated and b.dt == a.dt
    xa, xb = _drive_controller(a, 50, 300), _drive_controller(b, 50, 300)
    assert tuple(a.output(a.t, xa)) == tuple(b.output(b.t, xb)) and a.state() == b.state()


# -- plant.py --------------------------------------------------------------------------------
def test_plant_state_round_trip_restores_every_output():
    from fmus.models import PlantParams

    plant = BallScrewPlant(PlantParams.from_flat(ripple_amplitude=0.01), step=1e-3)
    for k in range(200):
        plant.update(k * 1e-3, [0.3 * math.sin(0.01 * k)], 1e-3)
    fresh = BallScrewPlant(PlantParams.from_flat(ripple_amplitude=0.01), step=1e-3)
    fresh.load_state(json.loads(json.dumps(plant.state())))
    assert tuple(fresh.output(fresh.t, [0.0])) == tuple(plant.output(plant.t, [0.0]))
    assert fresh.output(fresh.t, [0.0]).u_applied != 0.0


# -- rnn.py, dekf.py, rnn_learner.py ---------------------------------------------------------
def test_preview_twice_gives_the_same_output_and_a_training_stream_can_preview():
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2, 0.5)
    w = net.initial_weights(0.3, 1)
    s = RnnStream(net, w, sensitivities=False)
    y = s.preview([0.2, -0.1])
    assert s.preview([0.2, -0.1]) == y == net.output(w, [0.2, -0.1], np.zeros(3))[0]
    t = RnnStream(net, w, sensitivities=True)
    C = np.zeros(net.n_weights)
    y1 = t.step_with_gradient([0.2, -0.1], C)
    y2 = t.preview([0.3, 0.0])  # after a gradient step: from the hidden state of that step
    assert y2 == net.output(w, [0.3, 0.0], net.output(w, [0.2, -0.1], np.zeros(3))[1])[0] and y1 == y


def test_a_stream_without_sensitivities_gives_no_gradient():
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2)
    s = RnnStream(net, net.initial_weights(0.1, 0), sensitivities=False)
    says = r"^this stream was made without sensitivities; it cannot give dy/dw$"
    with pytest.raises(ModelError, match=says):
        s.step_with_gradient([0.0, 0.0], np.zeros(net.n_weights))
    with pytest.raises(ModelError, match=says):
        s.gradient(np.zeros(net.n_weights))


@pytest.mark.parametrize("make", [lambda n: np.zeros(n, dtype=np.float32), lambda n: np.zeros(n + 1),
                                  lambda n: np.zeros(2 * n)[::2], lambda n: [0.0] * n])
def test_a_gradient_buffer_must_be_a_contiguous_float64_vector(make):
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2)
    s = RnnStream(net, net.initial_weights(0.1, 0), sensitivities=True)
    s.step([0.1, 0.2])
    with pytest.raises(ParameterError, match=rf"^gradient buffer must be a contiguous float64 array of shape "
                                             rf"\({net.n_weights},\)$"):
        s.gradient(make(net.n_weights))


def test_stream_state_that_does_not_fit_is_refused_by_name():
    from fmus.models.errors import StateError
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2)
    w = net.initial_weights(0.1, 0)
    train = RnnStream(net, w, sensitivities=True)
    with pytest.raises(StateError, match=r"^saved hidden state has 4 values; this network has n_hidden1 = 3$"):
        train.load_state({"h1": [0.0] * 4, "P": [0.0] * train.P.size})
    with pytest.raises(StateError, match=r"^saved stream has no RTRL sensitivities 'P'; it was not a training "
                                         r"stream$"):
        train.load_state(RnnStream(net, w, sensitivities=False).state())
    with pytest.raises(StateError, match=rf"^saved sensitivities have 5 values; this network needs {train.P.size}$"):
        train.load_state({"h1": [0.0] * 3, "P": [0.0] * 5})


def test_ekf_and_learner_state_that_does_not_fit_is_refused_by_name():
    from fmus.models.dekf import DecoupledEKF, DekfParams
    from fmus.models.errors import StateError
    from fmus.models.rnn_learner import RnnDekfLearner, RnnParams

    ekf = DecoupledEKF([slice(0, 2), slice(2, 5)], DekfParams())
    saved = ekf.state()
    saved["K"][0] = saved["K"][0][:3]
    with pytest.raises(StateError, match=r"^saved covariance of group 0 has 3 values; this one needs 4$"):
        ekf.load_state(saved)
    learner = RnnDekfLearner(RnnParams(n_inputs=2))
    saved = learner.state()
    other = RnnDekfLearner(RnnParams(n_inputs=2, n_hidden1=5)).state()
    with pytest.raises(StateError, match=r"^saved learner has layout \[n_inputs, n_hidden1, n_hidden2, decoupled\] = "
                                         r"\[2, 5, 4, 1\]; this one has \[2, 6, 4, 1\]; build the learner with the "
                                         r"same RnnParams$"):
        learner.load_state(other)
    saved["weights"] = saved["weights"][:-1]
    with pytest.raises(StateError, match=rf"^saved weights have {learner.w.size - 1} values; this network has "
                                         rf"{learner.w.size}$"):
        learner.load_state(saved)


def exact_phi(x: float, k: int) -> Fraction:
    """phi1 (k = 1) or phi2 (k = 2) at the float x, in exact rationals: sum_n (-x)^n / (n + k)!
    (the Taylor series of (1 - e^-x) / x and (x - 1 + e^-x) / x^2; 40 terms, exact to far below
    1e-30 for x <= 1)."""
    xf = Fraction(x)
    return sum((-xf) ** n / math.factorial(n + k) for n in range(40))


@pytest.mark.parametrize("x", [0.0, 5e-5, 9.99e-5, 1e-4, 3e-3, 9.9e-3, 1e-2, 0.5, 3.0])
def test_phi1_phi2_match_the_exact_series(x):
    # both branches (series below 1e-4 / 1e-2, expm1 above) to 5e-14 relative: the truncation
    # error of the short series at the switch is x^3 / 24 (phi1, 4.2e-14 at 1e-4) and 2 x^5 / 5040
    # (phi2, 3.9e-14 at 1e-2); a wrong series coefficient is off by 1e-11 or more there
    from fmus.models.friction import phi1, phi2

    assert phi1(x) == pytest.approx(float(exact_phi(x, 1)), rel=5e-14, abs=0)
    assert phi2(x) == pytest.approx(float(exact_phi(x, 2)), rel=5e-14, abs=0)


@pytest.mark.parametrize("v", [5e-8, 2e-5, 1e-3, 0.1, 0.2])  # a h = 4e-9 (both series), 1.6e-6, 7.9e-5, 9.7e-3, 0.02
def test_z_step_is_the_exact_solution_at_frozen_velocity(v):
    # z' = v - a z with a = sigma_0 |v| / g(v) held over h: z(h) = z + (v - a z) h phi1(a h), its
    # mean z + (v - a z) h phi2(a h), with phi1, phi2 summed exactly, in rationals: to 5e-14 of the
    # increment (the series' truncation, as above; x + expm1(-x) cancels to 1e-14 at a h = 0.02)
    # plus the rounding of the result (1 ulp)
    from fmus.models.friction import LuGre, LuGreParams

    p = LuGreParams()
    lugre = LuGre(p)
    h = 1e-4
    a = p.sigma_0 * abs(v) / (p.T_c + (p.T_s - p.T_c) * math.exp(-(v / p.q_dot_s) ** 2))
    assert lugre.rate(v) == pytest.approx(a, rel=1e-15) and lugre.rate(-v) == lugre.rate(v)
    x = a * h
    for z in (0.0, 3e-5, -2e-4):
        d = (Fraction(v) - Fraction(a) * Fraction(z)) * Fraction(h)
        for got, k in zip(lugre.z_step(z, v, h), (1, 2)):
            increment = d * exact_phi(x, k)
            assert abs(Fraction(got) - z - increment) <= 5e-14 * abs(increment) + math.ulp(got)


def test_friction_parameters_scaled_and_their_relation():
    from fmus.models.friction import LuGre, LuGreParams

    p = LuGreParams()
    s = p.scaled(T_c=1.25, sigma_1=0.5)
    assert (s.T_c, s.sigma_1) == (p.T_c * 1.25, p.sigma_1 * 0.5)
    assert (s.T_s, s.q_dot_s, s.sigma_0, s.sigma_2) == (p.T_s, p.q_dot_s, p.sigma_0, p.sigma_2)
    assert LuGreParams(T_c=0.1, T_s=0.1).T_s == 0.1  # T_s = T_c: no Stribeck dip, allowed
    with pytest.raises(ParameterError, match=r"^LuGreParams\.T_s = 0\.09 N\.m is below T_c = 0\.1 N\.m; the static "
                                             r"friction torque must be at least the Coulomb torque$"):
        LuGreParams(T_c=0.1, T_s=0.09)
    assert LuGre(s).params is s


def test_inertia_declares_a_positive_inertia_in_kg_m2():
    # paper.inertia is what every J in the parameter records is (paper Table 1: 0.246 kg m^2)
    import dataclasses

    from fmus.models.paper import inertia
    from fmus.models.params import Params

    @dataclasses.dataclass(frozen=True)
    class WithJ(Params):
        J: float = inertia("the inertia a test assumes")
        J_2: float = inertia("another", 0.5)

    spec = WithJ.flat_params()["J"].spec
    assert (WithJ().J, WithJ().J_2, spec.unit, spec.description, spec.range_text()) == (
        0.246, 0.5, "kg.m2", "the inertia a test assumes", "(0, inf)")
    with pytest.raises(ParameterError, match="out of range"):
        WithJ(J=0.0)


def test_input_and_output_declarations_are_the_variables_an_fmu_lists():
    # what modelDescription.xml shows for a declared input and output (contract.Variable's fields)
    from fmus.models.contract import Input, Output

    u = Input("u", "N.m", "torque command", 0.5)
    assert (u.name, u.causality, u.unit, u.description, u.start, u.type, u.depends_on) == (
        "u", "input", "N.m", "torque command", 0.5, "Real", ())
    assert Input("w", "1", "weight").start == 0.0
    q = Output("q", "rad", "position", ["u"])
    assert (q.name, q.causality, q.unit, q.description, q.start, q.type, q.depends_on) == (
        "q", "output", "rad", "position", 0.0, "Real", ("u",))


def test_model_reset_goes_back_to_the_start_time_given():
    traj = Trajectory(start_time=0.7)
    traj.update(0.7, (), 1e-3)
    traj.reset(0.25)
    assert traj.t == 0.25
    traj.reset()
    assert traj.t == 0.0


def test_retune_refuses_another_record_and_fixed_parameters_by_name():
    from fmus.models.controller import BacksteppingController, ControllerParams

    ctrl = BacksteppingController()
    with pytest.raises(TypeError, match=r"^BacksteppingController takes ControllerParams, not TrajectoryParams$"):
        ctrl.retune(TrajectoryParams())
    fixed = ControllerParams.from_flat(mode=2, J=0.3, k_1=30.0)  # k_1 is tunable, mode and J are not
    with pytest.raises(ParameterError, match=r"^BacksteppingController: parameter mode, J is fixed after "
                                             r"initialization; only tunable parameters can change between steps$"):
        ctrl.retune(fixed)
    ctrl.retune(ControllerParams.from_flat(k_1=30.0))
    assert ctrl.params.k_1 == 30.0


def test_a_model_without_state_refuses_a_state_with_content():
    traj = Trajectory()
    traj.load_state(traj.state())  # its own (empty) state loads
    with pytest.raises(Exception, match=r"^Trajectory has no internal state to load$"):
        traj.load_state({"model": "Trajectory", "t": 0.0, "state": {"x": 1.0}})


def test_instance_names_the_tunable_parameters_when_a_fixed_one_is_set():
    from fmus.models.controller import BacksteppingController

    inst = ModelInstance(BacksteppingController)
    inst.initialize(0.0)
    tunable = [v for v in inst.tunable()]
    assert "k_1" in tunable and "J" not in tunable
    with pytest.raises(ParameterError, match=rf"^BacksteppingController: parameter J is fixed after initialization; "
                                             rf"tunable ones: {', '.join(tunable)}$"):
        inst.set(inst.index["J"], 0.3)
    plant = ModelInstance(BallScrewPlant)
    plant.initialize(0.0)
    assert plant.tunable() == []
    with pytest.raises(ParameterError, match=r"^BallScrewPlant: parameter J is fixed after initialization; "
                                             r"tunable ones: none$"):
        plant.set(plant.index["J"], 0.3)


def test_instance_state_round_trip_in_process():
    # what an FMU's fmi2GetFMUstate / fmi2SetFMUstate carry (tests/test_fmus.py runs them through
    # the built FMUs, in another process): parameters, inputs and the model's state, bit-identically
    inst = ModelInstance(BallScrewPlant)
    before = inst.state()
    assert before["state"] is None and before["model"] == "BallScrewPlant"
    inst.set(inst.index["J"], 0.3)
    inst.initialize(0.0)
    for k in range(50):
        inst.set(inst.index["u"], 0.2 * math.sin(0.1 * k))
        inst.do_step(k * 1e-3, 1e-3)
    saved = json.loads(json.dumps(inst.state()))
    assert set(saved) == {"model", "parameters", "inputs", "state"} and saved["parameters"]["J"] == 0.3
    outputs = [inst.index[v.name] for v in BallScrewPlant.outputs]
    expected = inst.get_many(outputs)
    fresh = ModelInstance(BallScrewPlant)  # not initialized: the model is built from the saved parameters
    fresh.load_state(saved)
    assert fresh.parameters == inst.parameters and fresh.u == inst.u and fresh.model.params.J == 0.3
    assert fresh.get_many(outputs) == expected and fresh.model.t == pytest.approx(0.05, abs=1e-15)
    fresh.do_step(0.05, 1e-3)
    inst.do_step(0.05, 1e-3)
    assert fresh.get_many(outputs) == inst.get_many(outputs)
    same = ModelInstance(BallScrewPlant)  # initialized with the same parameters: its model is kept
    same.set(same.index["J"], 0.3)
    same.initialize(0.0)
    model = same.model
    same.load_state(saved)
    assert same.model is model and same.get_many(outputs) == expected
    again = ModelInstance(BallScrewPlant)  # not initialized, the saved parameters already set
    again.set(again.index["J"], 0.3)
    again.load_state(saved)
    assert again.get_many(outputs) == expected
    other = ModelInstance(BallScrewPlant)  # initialized with other parameters: a new model, of the saved ones
    other.initialize(0.0)
    other.load_state(saved)
    assert other.model.params.J == 0.3 and other.get_many(outputs) == expected
    fresh.load_state(before)  # a state saved before initialization: no model again
    assert fresh.model is None and fresh.parameters["J"] == 0.246
    with pytest.raises(Exception, match=r"^a state of 'Trajectory' cannot be loaded into BallScrewPlant$"):
        fresh.load_state(ModelInstance(Trajectory).state())
    for broken in ({**saved, "inputs": []}, {**saved, "parameters": {"J": 0.3}}):
        with pytest.raises(Exception, match=r"^the saved BallScrewPlant has other variables than this one$"):
            fresh.load_state(broken)


def test_param_is_fixed_unless_declared_tunable_and_group_keeps_descriptions():
    import dataclasses

    from fmus.models.params import Params, group, param

    @dataclasses.dataclass(frozen=True)
    class Inner(Params):
        a: float = param(1.0, "m", "length a")
        b: float = param(2.0, "m", "length b", tunable=True)

    @dataclasses.dataclass(frozen=True)
    class Outer(Params):
        inner: Inner = group(Inner)

    flat = Outer.flat_params()
    assert (flat["a"].spec.tunable, flat["b"].spec.tunable) == (False, True)
    assert (flat["a"].spec.description, flat["b"].spec.description) == ("length a", "length b")


def test_rls_state_from_another_writer_with_integers_continues_like_floats():
    # a state written by hand or another tool may hold integers; theta and P stay float64 and the
    # next update is the same as from the float state (exactly)
    from fmus.models.projection import ForgettingRls

    a, b = ForgettingRls(3, 0.99, 10.0), ForgettingRls(3, 0.99, 10.0)
    a.load_state({"theta": [0.0, 1.0, 0.0], "P": [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]]})
    b.load_state({"theta": [0, 1, 0], "P": [[2, 0, 0], [0, 2, 0], [0, 0, 2]]})
    phi = np.array([0.1, -0.2, 0.3])
    assert b.update(phi, 0.5) == a.update(phi, 0.5)
    np.testing.assert_array_equal(b.theta, a.theta)
    np.testing.assert_array_equal(b.P, a.P)
    assert b.theta.dtype == b.P.dtype == np.float64


def test_stream_reset_is_a_fresh_stream():
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2, 0.5)
    w = net.initial_weights(0.3, 1)
    used, fresh = RnnStream(net, w, sensitivities=True), RnnStream(net, w, sensitivities=True)
    C_used, C_fresh = np.zeros(net.n_weights), np.zeros(net.n_weights)
    for x in ([0.2, -0.1], [0.4, 0.3]):
        used.step_with_gradient(x, C_used)
    used.preview([0.1, 0.1])
    used.reset()
    assert not used.h1.any() and not used.P.any()
    assert used.step_with_gradient([0.3, 0.2], C_used) == fresh.step_with_gradient([0.3, 0.2], C_fresh)
    np.testing.assert_array_equal(C_used, C_fresh)
    plain, new = RnnStream(net, w, sensitivities=False), RnnStream(net, w, sensitivities=False)
    plain.step([0.2, -0.1])
    plain.preview([0.5, 0.5])
    plain.reset()
    assert plain.step([0.3, 0.2]) == new.step([0.3, 0.2])
    plain.reset()
    assert plain.preview([0.3, 0.2]) == RnnStream(net, w, sensitivities=False).preview([0.3, 0.2])


def test_learner_state_restores_whether_it_learns():
    from fmus.models.rnn_learner import RnnDekfLearner, RnnParams

    for learning in (False, True):
        a = RnnDekfLearner(RnnParams(n_inputs=2))
        a.learning = learning
        b = RnnDekfLearner(RnnParams(n_inputs=2))
        b.learning = not learning
        b.load_state(json.loads(json.dumps(a.state())))
        assert b.learning is learning


def test_controller_outputs_the_back_stepping_law_computed_by_hand():
    # AB mode, nominal estimates (alpha4_hat = sigma_2 = 0.01): y_1 = q - q_d, a_1 = q_d' - k_1 y_1,
    # y_2 = q' - a_1, a_1' = q_d'' - k_1 (q' - q_d'), u = J (-y_1 - k_2 y_2 + a_1') + alpha4_hat q'
    # (paper eqs. 7-11 without the observers); unsaturated, then clipped at u_max (relative 1e-14)
    from fmus.models.controller import AB, BacksteppingController, ControllerParams

    J, k_1, k_2, alpha4 = 0.246, 20.0, 40.0, 0.01
    q_d, q_d_dot, q_d_ddot, q, q_dot = 0.1, 0.2, -0.5, 0.104, 0.15
    y_1 = q - q_d
    y_2 = q_dot - (q_d_dot - k_1 * y_1)
    u = J * (-y_1 - k_2 * y_2 + q_d_ddot - k_1 * (q_dot - q_d_dot)) + alpha4 * q_dot
    out = BacksteppingController(ControllerParams(mode=AB)).output(0.0, [q_d, q_d_dot, q_d_ddot, q, q_dot, 0, 0, 0])
    assert (out.u, out.y_1, out.y_2, out.T_f_hat, out.T_f_v_hat) == pytest.approx(
        (u, y_1, y_2, alpha4 * q_dot, alpha4 * q_dot), rel=1e-14)
    small = BacksteppingController(ControllerParams(mode=AB, u_max=0.1))
    assert abs(u) > 0.1 and small.output(0.0, [q_d, q_d_dot, q_d_ddot, q, q_dot, 0, 0, 0]).u == math.copysign(0.1, u)


def test_estimator_target_output_is_the_dob_estimate_it_trained_on():
    # with the friction regressors at 0 the least-squares fit takes nothing out: the target of the
    # update at n is T_d_dob(n), the DOB's estimate before the update (exactly)
    est = DekfRnnEstimator(est_params(learning_delay=0.0, dead_zone=0.0))
    for k in range(60):
        u = [0.01 * k, 0.3, 0.2 * math.sin(0.3 * k), 0.05, 0.0, 0.0, 0.0]
        before = est.output(est.t, u)
        est.update(k * 1e-3, u, 1e-3)
        after = est.output(est.t, u)
        assert after.T_d_target == before.T_d_dob
    assert after.T_d_target != 0.0


def test_instance_of_a_model_without_inputs_refuses_setting_its_first_output():
    # Trajectory has no inputs: the variable after the parameters is the output q_d
    inst = ModelInstance(Trajectory)
    with pytest.raises(InputError, match=r"^Trajectory: q_d is an output; it cannot be set$"):
        inst.set(inst.index["q_d"], 1.0)


def test_plant_outputs_at_rest_under_a_torque_below_breakaway():
    # u = 0.05 N.m < T_s held for 3 s from rest: the bristles carry it (presliding), so at the end
    # T_f = u_applied, z = T_f / sigma_0, q_dot_true = 0 (the bristle mode, 18.7 rad/s at
    # damping ratio 0.51, has decayed to e^-28); u_applied is u on the 12-bit DAC's grid (half an
    # LSB of 20 V / 4096 * K_amp * K_t), q the true position on the encoder's grid (2 pi / 40000)
    plant = BallScrewPlant()
    for k in range(3000):
        plant.update(k * 1e-3, [0.05], 1e-3)
    out = plant.output(plant.t, [0.05])
    lsb = 20.0 / 4096 * 2.72 * 0.3
    assert abs(out.u_applied - 0.05) <= lsb / 2 and out.u_applied != 0.05
    assert out.T_f == pytest.approx(out.u_applied, rel=1e-9)
    assert out.z == pytest.approx(out.u_applied / 86.4, rel=1e-9)
    assert out.q_true > out.z  # the bristle relaxes a little while it moves (z' = q' - a(q') z)
    assert abs(out.q_dot_true) < 1e-9 and abs(out.q_dot) < 1e-3
    count = 2 * math.pi / 40000
    assert abs(out.q - out.q_true) <= count and out.q / count == pytest.approx(round(out.q / count), abs=1e-9)
    assert (out.T_d, out.T_d_ahead) == (0.0, 0.0)


def test_T_d_ahead_is_the_ripple_over_the_coming_step_with_drifting_friction():
    # ripple T_d = A sin(k q) and friction drift on (friction_at depends on t): T_d_ahead, asked
    # before a step, is the mean of T_d over that step with the torque held; the trapezoid of T_d at
    # its ends agrees to dt^2 / 12 |T_d''| ~ 7e-8 N.m (T_d'' ~ A (k q')^2 with q' = 0.32 rad/s)
    from fmus.models import PlantParams

    p = PlantParams.from_flat(ripple_amplitude=0.005, ripple_wavenumber=40.0, drift_amplitude=0.3,
                              drift_time_constant=1.0)
    plant = BallScrewPlant(p)
    for k in range(400):
        plant.update(k * 1e-3, [0.3], 1e-3)
    before = plant.output(plant.t, [0.3])
    plant.update(plant.t, [0.3], 1e-3)
    after = plant.output(plant.t, [0.3])
    assert abs(before.q_dot_true) > 0.1 and abs(before.T_d) > 1e-3
    assert before.T_d_ahead == pytest.approx(0.5 * (before.T_d + after.T_d), abs=2e-7)


def test_dekf_process_noise_floor_against_the_initial_covariance():
    # Q epsilon >= 1e-12 is required (the floor must dominate rounding in K = I / epsilon)
    from fmus.models.dekf import DekfParams

    assert DekfParams(Q=1e-12, epsilon=1.0).Q == 1e-12  # at the floor: allowed
    with pytest.raises(ParameterError, match=r"^DekfParams\.Q = 1e-10 is below 1e-12/epsilon = 1e-09; the process "
                                             r"noise is the floor that keeps K positive definite and must dominate "
                                             r"rounding in K = I/epsilon: raise q or epsilon$"):
        DekfParams(Q=1e-10, epsilon=1e-3)


def test_an_outer_group_narrows_a_range_declared_two_levels_down():
    # Outer's group of Middle names the flat parameter of Middle's group of Inner ("count")
    import dataclasses

    from fmus.models.params import Params, group

    _, Middle, _ = _records()

    @dataclasses.dataclass(frozen=True)
    class Narrow(Params):
        middle: Middle = group(Middle, ranges={"count": {"le": 3}})

    assert Narrow.flat_params()["count"].spec.range_text() == "an integer in [1, 3]"


def test_dekf_refuses_a_non_finite_innovation_by_name():
    from fmus.models.dekf import DecoupledEKF, DekfParams

    ekf = DecoupledEKF([slice(0, 2)], DekfParams())
    with pytest.raises(InputError, match=r"^DEKF innovation = nan is not finite; check the target signal$"):
        ekf.update(np.zeros(2), math.nan)


def test_dob_keeps_its_parameters():
    p = DobParams(omega=30.0)
    assert DisturbanceObserver(p).params is p


def test_estimator_projection_forgets_at_its_memory_and_target_starts_at_zero():
    # lambda = exp(-T / projection_memory) (the docstring of estimator.py; T = 1 ms, memory 100 s)
    est = DekfRnnEstimator(est_params(projection_memory=100.0), step=1e-3)
    assert est.projection.forgetting == pytest.approx(math.exp(-1e-5), rel=1e-15)
    assert est.output(0.0, [0.0] * 7).T_d_target == 0.0  # no update yet: no target


def test_estimator_trains_on_the_filtered_inputs_when_aligned():
    # learning off: with align_inputs = 0 the training stream sees x, the same as the prediction, so
    # innovation = T_d_dob - T_d_hat exactly (test above); with align_inputs = 1 it sees Q[x], which
    # lags a moving x, so the two differ; and they equal a stream of the same weights fed Q[x]
    from fmus.models.rnn import RnnStream

    est = DekfRnnEstimator(est_params(learning=0, align_inputs=1))
    stream = RnnStream(est.learner.net, est.learner.w.copy(), sensitivities=False)
    differs = False
    for k in range(100):
        q, q_dot = 0.1 * math.sin(0.02 * k), 0.2 * math.cos(0.02 * k)
        u = [q, q_dot, 0.3 * math.sin(0.5 * k), 0.0, 0.0, 0.0, 0.0]
        before = est.output(est.t, u)
        if k > 0:
            y_train = stream.step(est.dob.filtered()[:2])
        est.update(k * 1e-3, u, 1e-3)
        if k == 0:
            y_train = stream.step(est.features(q, q_dot))  # the first sample: filters at rest at x
        after = est.output(est.t, u)
        assert after.innovation == before.T_d_dob - y_train
        differs |= after.innovation != before.T_d_dob - before.T_d_hat
    assert differs


def test_ripple_torque_with_its_phase():
    # T_d = A sin(k q + phase) (DisturbanceParams' description), by hand (relative 1e-15)
    from fmus.models.plant import DisturbanceParams

    d = DisturbanceParams(ripple_amplitude=0.01, ripple_wavenumber=4.0, ripple_phase=0.5)
    assert d.torque(0.0, 0.3) == pytest.approx(0.01 * math.sin(4.0 * 0.3 + 0.5), rel=1e-15)


def test_rls_forgetting_factor_range_and_covariance_clamp():
    # with no excitation (phi = 0) P grows as lambda^-n until its trace reaches n p_max, where
    # it is held: trace(P) = n p_max (relative 1e-12); p_max defaults to 1e3 p0
    from fmus.models.projection import ForgettingRls

    with pytest.raises(InputError, match=r"^RLS forgetting factor 0.0 must be in \(0, 1\]$"):
        ForgettingRls(3, 0.0, 1.0)
    assert ForgettingRls(3, 1.0, 1.0).forgetting == 1.0
    for p_max, limit in ((50.0, 50.0), (None, 1e3 * 2.0)):
        rls = ForgettingRls(3, 0.5, 2.0, p_max)
        for _ in range(40):  # 2 * 2^40 would be far past any limit
            rls.update(np.zeros(3), 1.0)
        assert np.trace(rls.P) == pytest.approx(3 * limit, rel=1e-12)
        np.testing.assert_allclose(rls.P, np.eye(3) * limit, rtol=1e-12)


def test_a_training_stream_does_not_take_a_preview_for_a_step():
    # a preview on a sensitivity stream must not short-cut step(), which also advances P; and a
    # prediction stream reuses a preview only for the same inputs
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2, 0.5)
    w = net.initial_weights(0.3, 2)
    a, b = RnnStream(net, w, sensitivities=True), RnnStream(net, w, sensitivities=True)
    a.preview([0.2, -0.1])
    assert a.step([0.2, -0.1]) == b.step([0.2, -0.1])
    Ca, Cb = np.zeros(net.n_weights), np.zeros(net.n_weights)
    a.gradient(Ca)
    b.gradient(Cb)
    np.testing.assert_array_equal(Ca, Cb)
    p, q = RnnStream(net, w, sensitivities=False), RnnStream(net, w, sensitivities=False)
    p.preview([0.2, -0.1])
    assert p.step([0.3, 0.0]) == q.step([0.3, 0.0])


def test_dead_zone_holds_the_weights_at_its_edge():
    # no update while |innovation| <= dead_zone: exactly at the edge the weights stay
    from fmus.models.rnn_learner import RnnDekfLearner, RnnParams

    probe, learner = RnnDekfLearner(RnnParams(n_inputs=2)), RnnDekfLearner(RnnParams(n_inputs=2))
    probe.learning = False
    edge = abs(probe.train([0.1, 0.2], 0.5))
    w0 = learner.w.copy()
    learner.train([0.1, 0.2], 0.5, edge)
    np.testing.assert_array_equal(learner.w, w0)
    learner.train([0.1, 0.2], 0.5, 0.0)
    assert not np.array_equal(learner.w, w0)


def test_dekf_groups_must_be_consecutive_non_empty_slices_from_zero():
    from fmus.models.dekf import DecoupledEKF, DekfParams

    ekf = DecoupledEKF([slice(0, 2), slice(2, 5)], DekfParams())
    assert (ekf.n_weights, ekf.sizes) == (5, [2, 3])
    for groups, shown in (([slice(0, 2), slice(3, 5)], r"\[slice\(0, 2, None\), slice\(3, 5, None\)\]"),
                          ([slice(0, 2), slice(2, 2)], r"\[slice\(0, 2, None\), slice\(2, 2, None\)\]")):
        with pytest.raises(ParameterError, match=rf"^DEKF groups must be non-empty consecutive slices from 0; "
                                                 rf"got {shown}$"):
            DecoupledEKF(groups, DekfParams())


@pytest.mark.parametrize("sizes, says", [((0, 3, 2), "n_inputs = 0"), ((2, True, 2), "n_hidden1 = True"),
                                         ((2, 3, 2.5), "n_hidden2 = 2.5")])
def test_network_sizes_must_be_positive_integers(sizes, says):
    from fmus.models.rnn import RecurrentMLP

    with pytest.raises(ParameterError, match=rf"^RecurrentMLP\.{says} is not a positive integer$"):
        RecurrentMLP(*sizes)


def test_network_output_scale_must_be_finite_and_positive():
    from fmus.models.rnn import RecurrentMLP

    assert RecurrentMLP(1, 1, 1).output_scale == 1.0  # the smallest network, unscaled by default
    for bad in (math.inf, 0.0, -1.0):
        with pytest.raises(ParameterError, match=rf"^RecurrentMLP\.output_scale = {bad!r} N\.m must be finite and "
                                                 rf"> 0$"):
            RecurrentMLP(2, 3, 2, bad)


def test_stream_weights_and_inputs_are_checked_by_name():
    from fmus.models.rnn import RecurrentMLP, RnnStream

    net = RecurrentMLP(2, 3, 2)
    n = net.n_weights
    for w in (np.zeros(n, dtype=np.float32), np.zeros(n + 1), np.zeros(2 * n)[::2], [0.0] * n):
        with pytest.raises(ParameterError, match=rf"^RnnStream needs a contiguous float64 weight vector of shape "
                                                 rf"\({n},\)$"):
            RnnStream(net, w, sensitivities=False)
    s = RnnStream(net, net.initial_weights(0.1, 0), sensitivities=False)
    with pytest.raises(InputError, match=r"^network input x = 5\.0 has None entries; this network takes "
                                         r"n_inputs = 2$"):
        s.step(5.0)
    with pytest.raises(InputError, match=r"^network input x = \[nan, 0\.0\] has NaN or inf \(or entries beyond "
                                         r"1e150\); inputs must be finite and scaled to O\(1\)$"):
        s.step([math.nan, 0.0])


def test_observers_advance_by_the_exact_solution_over_the_step():
    # z_hat' = q' - r z_hat + eta with r = sigma_0 h, h = |q'| / g(q') (nominal g), eta_0 = -y_2 / J,
    # eta_1 = y_2 h / J, all held over dt = 1 ms: z(dt) = z e^(-r dt) + (q' + eta) (1 - e^(-r dt)) / r
    # (paper eqs. 13, 14, 37, 38), by hand (relative 1e-12)
    from fmus.models.controller import ABFO, BacksteppingController, ControllerParams

    J, k_1, sigma_0, T_c, T_s, v_s, dt = 0.246, 20.0, 86.4, 0.088, 0.11, 0.056, 1e-3
    z0_0, z1_0 = 1e-4, -2e-4
    ctrl = BacksteppingController(ControllerParams(mode=ABFO, z0_hat_0=z0_0, z1_hat_0=z1_0), step=dt)
    q_d, q_d_dot, q, q_dot = 0.1, 0.2, 0.104, 0.15
    law = ctrl.law([q_d, q_d_dot, 0.0, q, q_dot, 0.0, 0.0, 0.0])
    y_2 = q_dot - (q_d_dot - k_1 * (q - q_d))
    h = abs(q_dot) / (T_c + (T_s - T_c) * math.exp(-(q_dot / v_s) ** 2))
    r = sigma_0 * h
    decay, gain = math.exp(-r * dt), -math.expm1(-r * dt) / r
    assert (law.y_2, law.h) == pytest.approx((y_2, h), rel=1e-14)
    assert law.z0_next == pytest.approx(z0_0 * decay + (q_dot - y_2 / J) * gain, rel=1e-12)
    assert law.z1_next == pytest.approx(z1_0 * decay + (q_dot + y_2 * h / J) * gain, rel=1e-12)
    assert ctrl.eta(0.3, 2.0) == pytest.approx((-0.3 / J, 0.3 * 2.0 / J), rel=1e-15)


def test_oracle_form_changes_nothing_outside_the_oracle():
    # oracle_form is read in the oracle mode only: ABFO with either form runs the same (exactly)
    from fmus.models.controller import ABFO, BacksteppingController, ControllerParams

    a = BacksteppingController(ControllerParams(mode=ABFO, oracle_form=0))
    b = BacksteppingController(ControllerParams(mode=ABFO, oracle_form=1))
    xa, xb = _drive_controller(a, 200), _drive_controller(b, 200)
    assert tuple(a.output(a.t, xa)) == tuple(b.output(b.t, xb)) and a.state() == b.state()


def test_unpack_refuses_a_weight_vector_of_another_size():
    from fmus.models.rnn import RecurrentMLP

    net = RecurrentMLP(2, 3, 2)
    with pytest.raises(ParameterError, match=rf"^weight vector has shape \(5,\); this network needs "
                                             rf"\({net.n_weights},\)$"):
        net.unpack(np.zeros(5))


def test_observers_take_the_step_they_are_given():
    # the first update with 2 ms on a controller made for 1 ms: z_hat over 2 ms, by hand as above
    from fmus.models.controller import ABFO, BacksteppingController, ControllerParams

    J, k_1, sigma_0, T_c, T_s, v_s, dt = 0.246, 20.0, 86.4, 0.088, 0.11, 0.056, 2e-3
    ctrl = BacksteppingController(ControllerParams(mode=ABFO, z0_hat_0=1e-4, z1_hat_0=-2e-4), step=1e-3)
    q_d, q_d_dot, q, q_dot = 0.1, 0.2, 0.104, 0.15
    ctrl.update(0.0, [q_d, q_d_dot, 0.0, q, q_dot, 0.7, 0.0, 0.0], dt)  # T_d_hat = 0.7: not a velocity
    y_2 = q_dot - (q_d_dot - k_1 * (q - q_d))
    h = abs(q_dot) / (T_c + (T_s - T_c) * math.exp(-(q_dot / v_s) ** 2))
    r = sigma_0 * h
    decay, gain = math.exp(-r * dt), -math.expm1(-r * dt) / r
    assert ctrl.z0_hat == pytest.approx(1e-4 * decay + (q_dot - y_2 / J) * gain, rel=1e-12)
    assert ctrl.z1_hat == pytest.approx(-2e-4 * decay + (q_dot + y_2 * h / J) * gain, rel=1e-12)


def _oracle_inputs(z_ff=3e-4, T_d_ff=0.02):
    return [0.1, 0.2, -0.5, 0.104, 0.15, 0.01, z_ff, T_d_ff]


def test_oracle_is_the_abforo_law_with_the_true_disturbance_fed_forward():
    # oracle_form 0: u = u(ABFORO) + T_d_ff, T_f_hat = T_f_hat(ABFORO) + T_d_ff, and it adapts as
    # ABFORO does (relative 1e-14); T_d_ff is the plant's disturbance over the coming step
    from fmus.models.controller import ABFORO, ORACLE, BacksteppingController, ControllerParams

    x = _oracle_inputs()
    oracle = BacksteppingController(ControllerParams(mode=ORACLE, oracle_form=0))
    abforo = BacksteppingController(ControllerParams(mode=ABFORO))
    o, a = oracle.output(0.0, x), abforo.output(0.0, x)
    assert (o.u, o.T_f_hat) == pytest.approx((a.u + 0.02, a.T_f_hat + 0.02), rel=1e-14)
    assert (o.T_f_z0_hat, o.T_f_z1_hat, o.T_f_v_hat) == (a.T_f_z0_hat, a.T_f_z1_hat, a.T_f_v_hat)
    oracle.update(0.0, x, 1e-3)
    assert oracle.alpha4_hat != 4.71 and oracle.z0_hat != 0.0  # adapts and observes
    # with T_d_ff = 0 the oracle is ABFORO, also once E_hat has moved (exactly)
    oracle = BacksteppingController(ControllerParams(mode=ORACLE, oracle_form=0))
    abforo = BacksteppingController(ControllerParams(mode=ABFORO))
    for k in range(300):
        t = k * 1e-3
        x = [0.05 * math.sin(t), 0.05 * math.cos(t), -0.05 * math.sin(t), 0.049 * math.sin(t),
             0.05 * math.cos(t) + 0.01, 0.002, 1e-4, 0.0]
        assert tuple(oracle.output(t, x)) == tuple(abforo.output(t, x))
        oracle.update(t, x, 1e-3)
        abforo.update(t, x, 1e-3)
    assert oracle.E_hat != 0.0


def test_oracle_state_feed_forward_uses_the_true_bristle_state_by_hand():
    # oracle_form 1: T_f_hat = sigma_0 z_ff - sigma_0 sigma_1 h z_ff + (sigma_1 + sigma_2) q' + T_d_ff,
    # u = J (-y_1 - k_2 y_2 + a_1') + T_f_hat (the friction part from the true z, no T_d_hat, no E_hat);
    # nothing adapts (relative 1e-13)
    from fmus.models.controller import ORACLE, BacksteppingController, ControllerParams

    J, k_1, k_2, s0, s1, s2, T_c, T_s, v_s = 0.246, 20.0, 40.0, 86.4, 4.7, 0.01, 0.088, 0.11, 0.056
    ctrl = BacksteppingController(ControllerParams(mode=ORACLE, oracle_form=1))
    for z_ff in (3e-4, -1e-4):
        x = _oracle_inputs(z_ff)
        q_d, q_d_dot, q_d_ddot, q, q_dot = x[:5]
        y_1 = q - q_d
        y_2 = q_dot - (q_d_dot - k_1 * y_1)
        h = abs(q_dot) / (T_c + (T_s - T_c) * math.exp(-(q_dot / v_s) ** 2))
        T_f = s0 * z_ff - s0 * s1 * h * z_ff + (s1 + s2) * q_dot
        u = J * (-y_1 - k_2 * y_2 + q_d_ddot - k_1 * (q_dot - q_d_dot)) + T_f + 0.02
        out = ctrl.output(0.0, x)
        assert (out.u, out.T_f_hat) == pytest.approx((u, T_f + 0.02), rel=1e-13)
    before = ctrl.state()
    ctrl.update(0.0, x, 1e-3)
    assert ctrl.state()["state"] == before["state"]


def test_given_initial_estimates_below_one_are_taken():
    # alpha*_hat_0 >= 0 is a given initial estimate (< 0 means nominal), also 0 and values below 1
    from fmus.models.controller import ABFO, BacksteppingController, ControllerParams

    for a0 in (0.0, 0.5):
        out = BacksteppingController(ControllerParams(mode=ABFO, alpha0_hat_0=a0)).output(0.0, [0.0] * 8)
        assert out.alpha0_hat == a0
    assert BacksteppingController().saturated is False  # a fresh controller has not saturated


def test_plant_initial_bristle_state_within_its_bound():
    # |z0| <= T_s / sigma_0 = 0.11 / 86.4 rad (paper Table 1), with the scale factors applied
    from fmus.models import PlantParams

    bound = 0.11 / 86.4
    assert PlantParams.from_flat(z0=bound).z0 == bound
    assert PlantParams.from_flat(z0=-bound).z0 == -bound
    with pytest.raises(ParameterError, match=r"^PlantParams\.z0 = 0\.00190972 rad is outside the bristle bound "
                                             r"T_s / sigma_0 = 0\.00127315 rad \(scale factors applied\)$"):
        PlantParams.from_flat(z0=1.5 * bound)
    assert PlantParams.from_flat(z0=1.5 * bound, T_s_scale=1.5).z0 == 1.5 * bound


def test_encoder_counter_must_hold_one_revolution_with_its_sign():
    # counts_per_rev < 2^(counter_bits - 1): the signed register holds one revolution
    from fmus.models.sensors import EncoderParams

    assert EncoderParams(counter_bits=16, counts_per_rev=2**15 - 1).counts_per_rev == 2**15 - 1
    with pytest.raises(ParameterError, match=r"^EncoderParams\.counter_bits = 16 cannot hold one revolution "
                                             r"\(32768 counts\); use at least 17 bits$"):
        EncoderParams(counter_bits=16, counts_per_rev=2**15)


def test_unknown_flat_parameters_are_named_with_the_known_ones():
    from fmus.models.friction import LuGreParams

    with pytest.raises(ParameterError, match=r"^LuGreParams has no parameter T_x, sigma_9; known: T_c, T_s, "
                                             r"q_dot_s, sigma_0, sigma_1, sigma_2$"):
        LuGreParams.from_flat(sigma_9=1.0, T_x=2.0)


def test_model_input_checks_name_the_inputs():
    with pytest.raises(InputError, match=r"^BallScrewPlant takes 1 inputs \(u\); got 2$"):
        BallScrewPlant().output(0.0, [0.0, 0.0])
    with pytest.raises(InputError, match=r"^DekfRnnEstimator takes 7 inputs \(q, q_dot, u, T_f_hat, T_f_z0_hat, "
                                         r"T_f_z1_hat, T_f_v_hat\); got 1$"):
        DekfRnnEstimator().output(0.0, [0.0])
    with pytest.raises(InputError, match=r"^Trajectory takes 0 inputs \(none\); got 1$"):
        Trajectory().output(0.0, [0.0])
    with pytest.raises(InputError, match=r"^BallScrewPlant: input u = inf is not finite; check the component that "
                                         r"drives it$"):
        BallScrewPlant().update(0.0, [math.inf], 1e-3)


def test_plant_friction_scale_factors_and_drift_by_hand():
    # true friction: each parameter times its scale, T_c and T_s times 1 + a (1 - exp(-t / tau))
    # (VariationParams' descriptions; relative 1e-15); the q_dot_s of the record is kept
    from fmus.models import PlantParams

    p = PlantParams.from_flat(sigma_0_scale=2.0, sigma_1_scale=0.5, q_dot_s=0.1, drift_amplitude=0.5,
                              drift_time_constant=1.0)
    f0, f2 = p.true_friction(), p.true_friction(2.0)
    assert (f0.sigma_0, f0.sigma_1, f0.q_dot_s, f0.T_c) == pytest.approx((172.8, 2.35, 0.1, 0.088), rel=1e-15)
    assert f2.T_c == pytest.approx(0.088 * (1 + 0.5 * (1 - math.exp(-2.0))), rel=1e-15)
    plant = BallScrewPlant(p)
    assert plant.friction_at(2.0).params.T_s == pytest.approx(0.11 * (1 + 0.5 * (1 - math.exp(-2.0))), rel=1e-15)
    with pytest.raises(ParameterError, match=r"^PlantParams: with the scale factors applied, LuGreParams\.T_s = "
                                             r"0\.11 N\.m is below T_c = 0\.176 N\.m"):
        PlantParams.from_flat(T_c_scale=2.0)


def test_plant_starts_at_rest_where_it_is_told():
    # the velocity estimate starts at the initial state: q0 = 0.3 rad at rest stays at rest (to
    # 1e-9 rad/s after 10 steps), q_dot0 = 0.1 rad/s is the first estimate; no torque applied yet
    from fmus.models import PlantParams

    plant = BallScrewPlant(PlantParams.from_flat(q0=0.3))
    assert plant.output(0.0, [0.0]).u_applied == 0.0
    for k in range(10):
        plant.update(k * 1e-3, [0.0], 1e-3)
    assert abs(plant.output(plant.t, [0.0]).q_dot) < 1e-9
    assert BallScrewPlant(PlantParams.from_flat(q_dot0=0.1)).output(0.0, [0.0]).q_dot == 0.1
    ripple = BallScrewPlant(PlantParams.from_flat(ripple_amplitude=0.01, q0=0.1))  # T_d_ahead before any step
    assert ripple.output(0.0, [0.0]).T_d_ahead == pytest.approx(0.01 * math.sin(4.0 * 0.1), abs=1e-6)


def test_counter_unwrapper_undoes_the_wrap_of_a_16_bit_register():
    # a signed 16-bit count: registers 0..65535, the count continues across the wrap both ways
    from fmus.models.sensors import CounterUnwrapper

    u = CounterUnwrapper(16)
    assert u.count == 0 and u.last_register == 0
    assert [u.update(r) for r in (65530, 6, 32000, 64000, 100)] == [-6, 6, 32000, 64000, 65636]  # moves < 2^15
    assert CounterUnwrapper(16, 65535).count == -1 and CounterUnwrapper(16, 70000).last_register == 70000 - 65536
    assert CounterUnwrapper(16, 5, 65541).count == 65541
    assert [u.update(r) for r in (32000, 6)] == [65536 + 32000, 65536 + 6]  # back by 31994, more than 2^14
    assert (CounterUnwrapper(16, 20000).count, CounterUnwrapper(16, 32768).count) == (20000, -32768)


def test_velocity_observer_gain_places_the_error_poles_at_exp_minus_omega_t():
    # (I - L C) Phi with the hand-built double integrator with disturbance has the characteristic
    # polynomial (z - e^(-omega T))^3 (coefficients to 1e-12); Phi and Gamma as built by hand
    from fmus.models.velocity import VelocityObserver, VelocityObserverParams, observer_gain

    J, omega, T = 0.246, 150.0, 1e-3
    Phi = np.array([[1.0, T, -T * T / (2 * J)], [0.0, 1.0, -T / J], [0.0, 0.0, 1.0]])
    Phi_got, Gamma, L = observer_gain(J, omega, T)
    np.testing.assert_array_equal(Phi_got, Phi)
    np.testing.assert_array_equal(Gamma, [T * T / (2 * J), T / J, 0.0])
    A = (np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])) @ Phi
    np.testing.assert_allclose(np.poly(A), np.poly([math.exp(-omega * T)] * 3), rtol=0, atol=1e-12)
    obs = VelocityObserver(VelocityObserverParams(), T)
    assert (obs.q, obs.v, obs.d) == (0.0, 0.0, 0.0)
    with pytest.raises(ParameterError, match=r"^VelocityObserver: inertia J = 0\.0 must be positive$"):
        VelocityObserver(VelocityObserverParams(), T, J=0.0)


def test_model_construction_and_steps_are_checked_by_name():
    with pytest.raises(TypeError, match=r"^BallScrewPlant takes PlantParams, not TrajectoryParams$"):
        BallScrewPlant(TrajectoryParams())
    assert BallScrewPlant().nominal_step == 1e-3
    for step in (0.0, math.inf, -1e-3):
        with pytest.raises(InputError, match=rf"^BallScrewPlant: step {step} s must be positive and finite$"):
            BallScrewPlant(step=step)
    plant = BallScrewPlant()
    for dt in (0.0, math.inf, -1e-3):
        with pytest.raises(InputError, match=rf"^BallScrewPlant: step size {dt} s must be positive and finite$"):
            plant.update(0.0, [0.0], dt)


def test_records_check_their_values_and_groups_by_name():
    from fmus.models import PlantParams
    from fmus.models.friction import LuGreParams
    from fmus.models.params import ParamSpec

    with pytest.raises(ParameterError, match=r"out of range"):
        ParamSpec("s", "x", lt=1.5).check("R", "x", 1.5)  # the open bound itself is outside
    with pytest.raises(ParameterError, match=r"^LuGreParams\.sigma_0 = -1"):
        LuGreParams(sigma_0=-1.0)
    with pytest.raises(ParameterError, match=r"^PlantParams\.friction must be a LuGreParams, not TrajectoryParams$"):
        PlantParams(friction=TrajectoryParams())
