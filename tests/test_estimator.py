"""The DEKF-RNN estimator with its disturbance observer, on the simulated plant."""
import json
import math

import numpy as np
import pytest

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.errors import InputError, ParameterError
from fmus.models.estimator import DekfRnnEstimator, EstimatorParams

DT = 1e-3


def ripple_run(align: int, n: int = 40000, seed: int = 0):
    """A PD-held sine (+-0.15 rad, 0.25 Hz) on the quantized plant with a position ripple
    T_d = 0.03 sin(8 q); the DOB is told the true friction, so its target is Q[T_d].
    Returns the estimator's prediction error relative to the ripple's RMS over the
    first 4 s and the last 8 s."""
    plant = BallScrewPlant(PlantParams.from_flat(ripple_amplitude=0.03, ripple_wavenumber=8.0), step=DT)
    est = DekfRnnEstimator(EstimatorParams.from_flat(align_inputs=align, seed=seed, dead_zone=0.0,
                                                     learning_delay=0.0), step=DT)
    err, ripple = [], []
    for i in range(n):
        t = i * DT
        q_d = 0.15 * math.sin(0.5 * math.pi * t)
        q_d_dot = 0.15 * 0.5 * math.pi * math.cos(0.5 * math.pi * t)
        m = plant.measured
        u = 20 * (q_d - m.q) + 3 * (q_d_dot - m.q_dot) + 0.09 * math.tanh(m.q_dot / 0.01)
        err.append(est.T_d_hat(m.q, m.q_dot) - plant.T_d)
        ripple.append(plant.T_d)
        est.update(t, est.Inputs(m.q, m.q_dot, u, plant.T_f), DT)
        plant.update(t, [u], DT)
    err = np.array(err)
    scale = np.sqrt(np.mean(np.square(ripple)))
    return np.sqrt(np.mean(err[:4000] ** 2)) / scale, np.sqrt(np.mean(err[-8000:] ** 2)) / scale


@pytest.fixture(scope="module")
def aligned():
    return ripple_run(align=1)


def test_learns_a_position_ripple_online(aligned):
    # bound: after 40 s (4e4 updates) the prediction error is below 5 % of the ripple's
    # RMS (measured 0.8 %), and well below the first 4 s (measured 18 %)
    early, late = aligned
    assert late < 0.05
    assert late < 0.25 * early


def test_aligned_inputs_avoid_learning_the_lag(aligned):
    # trained on raw inputs against the lagging DOB target, the network learns the lag:
    # its error stays near 24 % (measured), more than 3x the aligned one
    _, late_raw = ripple_run(align=0, n=20000)
    assert late_raw > 0.15
    assert late_raw > 3 * aligned[1]


def _drive(est, n, seed=3):
    rng = np.random.default_rng(seed)
    for k in range(n):
        q, q_dot = 0.05 * math.sin(k * 3e-3), 0.05 * 3 * math.cos(k * 3e-3) + rng.normal(0, 1e-3)
        est.update(est.t, est.Inputs(q, q_dot, 0.1 * math.sin(k * 7e-3) + rng.normal(0, 0.02), 0.0), DT)
    return est


def params(**flat):
    return EstimatorParams.from_flat(flat)


def test_state_round_trip_is_bit_identical_through_json():
    est = _drive(DekfRnnEstimator(params(learning_delay=0.0, dead_zone=0.0)), 3000)
    saved = json.loads(json.dumps(est.state()))
    a = [(_drive(est, 1, seed=k).innovation, est.T_d_hat(0.01, 0.02)) for k in range(200)]
    fresh = DekfRnnEstimator(params(learning_delay=0.0, dead_zone=0.0))
    fresh.load_state(saved)
    b = [(_drive(fresh, 1, seed=k).innovation, fresh.T_d_hat(0.01, 0.02)) for k in range(200)]
    assert a == b


def test_learning_off_and_dead_zone_freeze_the_weights():
    for p in (params(learning=0, learning_delay=0.0), params(dead_zone=10.0, learning_delay=0.0),
              params(learning_delay=100.0)):
        est = DekfRnnEstimator(p)
        w0 = est.learner.w.copy()
        _drive(est, 500)
        np.testing.assert_array_equal(est.learner.w, w0)
    est = _drive(DekfRnnEstimator(params(learning_delay=0.0, dead_zone=0.0)), 500)
    assert not np.array_equal(est.learner.w, DekfRnnEstimator().learner.w)


def test_deterministic_given_the_seed():
    a = _drive(DekfRnnEstimator(params(seed=7, learning_delay=0.0, dead_zone=0.0)), 1000)
    b = _drive(DekfRnnEstimator(params(seed=7, learning_delay=0.0, dead_zone=0.0)), 1000)
    c = _drive(DekfRnnEstimator(params(seed=8, learning_delay=0.0, dead_zone=0.0)), 1000)
    assert a.state() == b.state()
    assert a.learner.w.tolist() != c.learner.w.tolist()


def test_output_changes_no_state():
    est = _drive(DekfRnnEstimator(params(learning_delay=0.0)), 100)
    before = est.state()
    est.output(est.t, est.Inputs(0.3, -0.2, 0.1, 0.0))
    assert est.state() == before


def test_bad_inputs_and_parameters():
    est = DekfRnnEstimator()
    with pytest.raises(InputError, match="q_dot = nan"):
        est.output(0.0, est.Inputs(0.0, math.nan, 0.0, 0.0))
    with pytest.raises(InputError, match="u = inf"):
        est.update(0.0, est.Inputs(0.0, 0.0, math.inf, 0.0), DT)
    with pytest.raises(ParameterError, match="order"):
        params(dob_order=2)
    with pytest.raises(ParameterError, match="dead_zone"):
        params(dead_zone=-1.0)
