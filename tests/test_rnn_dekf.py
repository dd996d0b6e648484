"""The recurrent network (RTRL gradients) and its DEKF training (paper eqs. 19-24).

Oracles: central finite differences through the recurrent state, a textbook global
EKF and a textbook per-group DEKF written here with plain matrix formulas, simple
baselines for the learning test. All random numbers are seeded.
"""
from __future__ import annotations

import ast
import json
import math
import pathlib
import sys

import numpy as np
import pytest

from fmus.models.dekf import DecoupledEKF, DekfParams
from fmus.models.errors import InputError, ParameterError, StateError
from fmus.models.rnn import RecurrentMLP, RnnStream
from fmus.models.rnn_learner import RnnDekfLearner, RnnParams

MODELS = pathlib.Path(__file__).resolve().parents[1] / "fmus" / "models"


# -- helpers -------------------------------------------------------------------
def run_sequence(net: RecurrentMLP, w: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Outputs y(1..n) of the network over inputs X, from h1(0) = 0 (reference forward)."""
    h1 = np.zeros(net.n_hidden1)
    ys = []
    for x in X:
        y, h1 = net.output(w, x, h1)
        ys.append(y)
    return np.array(ys)


def rtrl_sequence(net: RecurrentMLP, w: np.ndarray, X: np.ndarray) -> np.ndarray:
    """C(n) = dy(n)/dw for every n by the reference RTRL step, from h1(0) = 0, P(0) = 0."""
    h1 = np.zeros(net.n_hidden1)
    P = np.zeros((net.n_hidden1, net.n_w1))
    Cs = []
    for x in X:
        _, h1, P, C = net.output_and_gradient(w, x, h1, P)
        Cs.append(C)
    return np.array(Cs)


def friction_signals(n: int, noise: float, seed: int = 123, hold_drift_after: int | None = None):
    """Velocity sinusoid (0.2 rad/s, 0.5 Hz) at 1 kHz, scaled inputs, and the target:
    a velocity-dependent friction residual plus a slowly drifting offset (N.m), the
    drift held constant from sample ``hold_drift_after`` on if given."""
    dt, A, omega = 1e-3, 0.2, np.pi
    t = np.arange(n) * dt
    v = A * np.sin(omega * t)
    v_dot = A * omega * np.cos(omega * t)
    drift = 0.01 * np.sin(2 * np.pi * t / 40.0)
    if hold_drift_after is not None:
        drift[hold_drift_after:] = drift[hold_drift_after - 1]
    target = 0.02 * np.tanh(v / 0.05) - 0.01 * v + drift
    measured = target + noise * np.random.default_rng(seed).standard_normal(n)
    X = np.stack([v / A, v_dot / (A * omega), np.zeros(n)], axis=1)  # O(1) inputs; third unused
    return X, target, measured


# -- structure -----------------------------------------------------------------
def test_layout_and_groups():
    net = RecurrentMLP(3, 6, 4)
    assert net.n_weights == 6 * 10 + 4 * 7 + 5 == 93
    sizes = [g.stop - g.start for g in net.groups]
    assert sizes == [10] * 6 + [7] * 4 + [5]
    # groups tile the weight vector in order
    assert net.groups[0].start == 0 and net.groups[-1].stop == 93
    assert all(a.stop == b.start for a, b in zip(net.groups, net.groups[1:]))
    W1, W2, w3 = net.unpack(np.arange(93.0))
    assert W1[2, 0] == 20.0 and W2[1, 0] == 67.0 and w3[-1] == 92.0  # row-major blocks


def test_fast_stream_equals_reference_step():
    # the preallocated hot path and the allocating reference compute the same numbers
    # (tolerance 1e-15 absolute: same formulas, possibly different summation order)
    net = RecurrentMLP(3, 6, 4, output_scale=0.05)
    w = net.initial_weights(0.5, seed=3)
    stream = RnnStream(net, w, sensitivities=True)
    C = np.zeros(net.n_weights)
    h1, P = np.zeros(6), np.zeros((6, net.n_w1))
    rng = np.random.default_rng(7)
    for _ in range(50):
        x = rng.uniform(-1, 1, 3)
        y_ref, h1, P, C_ref = net.output_and_gradient(w, x, h1, P)
        y = stream.step_with_gradient(x, C)
        assert abs(y - y_ref) <= 1e-15
        np.testing.assert_allclose(stream.h1, h1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(stream.P, P, rtol=0, atol=1e-15)
        np.testing.assert_allclose(C, C_ref, rtol=0, atol=1e-15)


# -- gradients -------------------------------------------------------------------
def test_rtrl_gradient_matches_finite_differences_through_recurrence():
    net = RecurrentMLP(3, 6, 4, output_scale=0.05)
    w = net.initial_weights(0.6, seed=11)  # large enough that the recurrence matters
    X = np.random.default_rng(5).uniform(-1, 1, (20, 3))
    C = rtrl_sequence(net, w, X)  # (20, N)

    # central differences of the whole 20-step sequence from the same h1(0) = 0;
    # h = 1e-5: truncation ~h^2 |y'''| ~ 1e-10 relative, rounding ~1e-16 |y| / h ~ 1e-13
    h = 1e-5
    C_fd = np.empty_like(C)
    for i in range(net.n_weights):
        wp, wm = w.copy(), w.copy()
        wp[i] += h
        wm[i] -= h
        C_fd[:, i] = (run_sequence(net, wp, X) - run_sequence(net, wm, X)) / (2 * h)

    # each node-decoupled group's C_k at every step: relative error <= 1e-6 (norm-wise)
    for n in range(20):
        for k, g in enumerate(net.groups):
            err = np.linalg.norm(C[n, g] - C_fd[n, g]) / np.linalg.norm(C_fd[n, g])
            assert err <= 1e-6, f"step {n}, group {k}: relative error {err:.2e}"

    # the test is sensitive to the recurrence: a gradient that ignores the past
    # (P(n-1) = 0 at every step) misses the hidden-1 groups by far more than 1e-6
    h1 = np.zeros(6)
    P0 = np.zeros((6, net.n_w1))
    for x in X:
        h1_prev = h1
        _, h1, _, C_trunc = net.output_and_gradient(w, x, h1_prev, P0)
    g1 = net.slice_w1
    assert np.linalg.norm(C_trunc[g1] - C_fd[-1, g1]) / np.linalg.norm(C_fd[-1, g1]) > 1e-2


# -- the filter against textbook formulas -----------------------------------------
def _schedule(base: float, anneal: float, decay: float, n: int) -> float:
    """R(n) or Q(n) of the annealing schedule, computed here independently."""
    value = anneal * base
    for _ in range(n):
        value = max(base, decay * value)
    return value


# Rounding-level differences in the covariance grow along a run when R is small
# against C K C^T (each update is then nearly a Newton step): with the default R,
# merely symmetrizing the textbook P, (P + P^T)/2, moved the weights by 3e-10 after
# 200 updates (1e-15 noise injected into P: 1e-9), and the K of this implementation
# and of the textbook one differed by 3e-12 after 20 updates.
# So the 200-update comparison uses R = 1e-2 N.m^2 (annealed from 5e-2, Q annealed
# too), where the two agree to 3e-14, and the default parameters are compared over
# 10 updates.
EKF_CASES = [
    pytest.param(dict(seed=4, init_scale=0.3, R=1e-2, R_anneal=5.0, R_decay=0.99,
                      Q_anneal=10.0, Q_decay=0.98), 200, id="R=1e-2-annealed-200-updates"),
    pytest.param({}, 10, id="defaults-10-updates"),
]


@pytest.mark.parametrize("changes, n_updates", EKF_CASES)
def test_global_ekf_equals_textbook_global_ekf(changes, n_updates):
    params = RnnParams(decoupled=0, **changes)
    learner = RnnDekfLearner(params)
    net = learner.net
    assert len(learner.ekf.K) == 1 and learner.ekf.K[0].shape == (93, 93)

    # textbook global EKF on the full weight vector (plain matrix formulas)
    w = net.initial_weights(params.init_scale, params.seed)
    P = np.eye(net.n_weights) / params.epsilon
    h1, S = np.zeros(6), np.zeros((6, net.n_w1))
    X, _, d = friction_signals(n_updates, noise=0.002)
    for n in range(n_updates):
        R = _schedule(params.R, params.R_anneal, params.R_decay, n)
        Q = _schedule(params.Q, params.Q_anneal, params.Q_decay, n)
        y, h1, S, C = net.output_and_gradient(w, X[n], h1, S)
        H = C[None, :]  # 1 x N measurement matrix
        innovation = d[n] - y
        gain = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)  # N x 1
        w = w + (gain * innovation).ravel()
        P = P - gain @ H @ P + Q * np.eye(net.n_weights)
        phi = learner.train(X[n], d[n])
        assert abs(phi - innovation) <= 1e-12

    # tolerance 1e-12, absolute, with weights O(1) and covariances O(1/epsilon = 10)
    np.testing.assert_allclose(learner.w, w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(learner.ekf.K[0], P, rtol=0, atol=1e-12)
    assert np.abs(w - net.initial_weights(params.init_scale, params.seed)).max() > 1e-3  # it learned


@pytest.mark.parametrize("changes, n_updates", EKF_CASES)
def test_decoupled_ekf_equals_textbook_per_group_formulas(changes, n_updates):
    params = RnnParams(**changes)
    learner = RnnDekfLearner(params)
    net = learner.net
    w = net.initial_weights(params.init_scale, params.seed)
    K = [np.eye(g.stop - g.start) / params.epsilon for g in net.groups]
    h1, S = np.zeros(6), np.zeros((6, net.n_w1))
    X, _, d = friction_signals(n_updates, noise=0.002)
    for n in range(n_updates):
        R = _schedule(params.R, params.R_anneal, params.R_decay, n)
        Q = _schedule(params.Q, params.Q_anneal, params.Q_decay, n)
        y, h1, S, C = net.output_and_gradient(w, X[n], h1, S)
        Ck = [C[None, g] for g in net.groups]  # 1 x W_k
        Gamma = np.linalg.inv(sum(c @ Kk @ c.T for c, Kk in zip(Ck, K)) + R)  # (19)
        Gk = [Kk @ c.T @ Gamma for c, Kk in zip(Ck, K)]  # (20)
        phi = d[n] - y  # (21)
        w = w.copy()
        for g, G in zip(net.groups, Gk):
            w[g] += (G * phi).ravel()  # (22)
        K = [Kk - G @ c @ Kk + Q * np.eye(len(Kk)) for Kk, G, c in zip(K, Gk, Ck)]  # (23)
        learner.train(X[n], d[n])
    # tolerance 1e-12, absolute (weights O(1), covariances O(1/epsilon = 10))
    np.testing.assert_allclose(learner.w, w, rtol=0, atol=1e-12)
    for Kk, K_ref in zip(learner.ekf.K, K):
        np.testing.assert_allclose(Kk, K_ref, rtol=0, atol=1e-12)
    assert np.abs(w - net.initial_weights(params.init_scale, params.seed)).max() > 1e-3  # it learned


def test_annealing_schedule():
    p = DekfParams(R=1e-4, R_anneal=100.0, R_decay=0.99, Q=1e-7, Q_anneal=10.0, Q_decay=0.995)
    ekf = DecoupledEKF([slice(0, 3)], p)
    w = np.zeros(3)
    ekf.C[:] = [0.1, 0.0, -0.1]
    assert ekf.r == pytest.approx(1e-2, rel=1e-15) and ekf.q == pytest.approx(1e-6, rel=1e-15)
    for n in range(1, 1001):
        ekf.update(w, 0.0)
        # geometric decay to the floor (1e-12 relative: repeated products vs. one power)
        assert ekf.r == pytest.approx(max(1e-4, 1e-2 * 0.99 ** n), rel=1e-12)
        assert ekf.q == pytest.approx(max(1e-7, 1e-6 * 0.995 ** n), rel=1e-12)
    assert ekf.r == 1e-4 and ekf.q == 1e-7 and ekf.n_updates == 1000


# -- learning --------------------------------------------------------------------
def run_learning(params: RnnParams, n_train: int, n_frozen: int = 0, delay: int = 20, noise: float = 0.002):
    """Online learning with a target delayed by ``delay`` samples (as the disturbance
    observer's is) and inputs aligned with it; prediction on current inputs. Returns the
    prediction errors (target - prediction, N.m) and the target. After n_train samples
    learning stops and the drift is held, to check the map the weights hold."""
    X, target, measured = friction_signals(n_train + n_frozen, noise, hold_drift_after=n_train)
    learner = RnnDekfLearner(params)
    err = np.empty(n_train + n_frozen)
    for k in range(n_train + n_frozen):
        if k == n_train:
            learner.learning = False
        err[k] = target[k] - learner.predict(X[k])
        if k >= delay:
            learner.train(X[k - delay], measured[k - delay])
    return err, target


def test_learning_baselines():
    # the baselines quoted below, computed on the same signals (N = 20000, delay 20)
    X, target, measured = friction_signals(20000, noise=0.002)
    rms_target = np.sqrt(np.mean(target ** 2))
    assert rms_target == pytest.approx(0.0184, abs=1e-4)
    A = np.column_stack([X[:, :2], np.ones(len(X))])  # best affine map of the inputs
    coef, *_ = np.linalg.lstsq(A, target, rcond=None)
    assert np.sqrt(np.mean((target - A @ coef) ** 2)) / rms_target > 0.3
    best = math.inf  # best exponential smoother of the delayed, noisy target
    for alpha in (0.5, 0.3, 0.2, 0.1, 0.05):
        y, err = 0.0, []
        for k in range(20, 20000):
            y += alpha * (measured[k - 20] - y)
            err.append(target[k] - y)
        best = min(best, np.sqrt(np.mean(np.square(err[2000:]))) / rms_target)
    assert best > 0.1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learns_friction_residual_online(seed):
    # Target RMS 0.0184 N.m; measurement noise 0.002 N.m (0.11 of it); target delayed
    # 20 samples. Baselines (test_learning_baselines): predicting zero gives 1.0; the
    # best affine map of the inputs 0.33 (0.29 even given the exact drift as a
    # regressor); the best exponential smoother of the delayed target 0.11. So a
    # prediction error below 0.1 of the target RMS over samples 14000-20000 (14 to 20 s,
    # seven periods of the velocity) means the network learned the nonlinear, drifting
    # map from the inputs. Seeds 0-11 gave 0.031-0.084 with the default parameters
    # (seeds 0, 1, 2: 0.050, 0.054, 0.031). Already within the first 2000 samples the
    # error must be below 0.15, half the affine map's (seeds 0-11: at most 0.12).
    err, target = run_learning(RnnParams(seed=seed), n_train=20000)
    rms_target = np.sqrt(np.mean(target ** 2))
    assert np.sqrt(np.mean(err[:2000] ** 2)) / rms_target < 0.15
    assert np.sqrt(np.mean(err[14000:] ** 2)) / rms_target < 0.1


def test_learned_map_holds_without_learning():
    # After 20 s of learning (default seed) learning stops and the drift is held; over
    # the next 4 s (two periods) the frozen network's error must stay below 0.2 of the
    # target RMS, better than the best affine map of the inputs (0.33): the weights
    # hold the nonlinear map, it is not only tracking. Seed 0 gives 0.13; seeds 0-11
    # gave 0.06-0.32 (the node-decoupled filter generalizes less evenly than the
    # global one, 0.05-0.10), so this bound is for the default seed only.
    err, target = run_learning(RnnParams(), n_train=20000, n_frozen=4000)
    rms_target = np.sqrt(np.mean(target[:20000] ** 2))
    assert np.sqrt(np.mean(err[20000:] ** 2)) / rms_target < 0.2


# -- covariance health --------------------------------------------------------------
def _check_covariances(ekf: DecoupledEKF, where: str) -> None:
    for k, K in enumerate(ekf.K):
        assert np.array_equal(K, K.T), f"{where}: K_{k} is not exactly symmetric"
        np.linalg.cholesky(K)  # raises LinAlgError unless positive definite
        assert np.linalg.eigvalsh(K).min() > 0.0, f"{where}: K_{k} has a non-positive eigenvalue"


@pytest.mark.parametrize("label, changes, n", [
    pytest.param("defaults", {}, 100_000, marks=pytest.mark.soak),
    # R tiny and Q at its floor drive K toward singularity: the floor q must hold it
    pytest.param("tiny R, Q at floor", {"R": 1e-12, "Q": 1e-11, "Q_anneal": 1.0}, 100_000, marks=pytest.mark.soak),
    ("defaults", {}, 10_000),
    ("global EKF", {"decoupled": 0}, 10_000),
])
def test_covariances_stay_symmetric_positive_definite(label, changes, n):
    # symmetry is exact by construction (tolerance 0); positive definite: Cholesky
    # succeeds and the smallest eigenvalue is > 0, checked every 1000 updates
    learner = RnnDekfLearner(RnnParams(**changes))
    rng = np.random.default_rng(9)
    t = np.arange(n) * 1e-3
    v = np.sin(2 * np.pi * 0.5 * t) + 0.3 * np.sin(2 * np.pi * 3.1 * t)
    X = np.stack([v, np.cos(2 * np.pi * 0.5 * t), np.sin(2 * np.pi * 0.05 * t)], axis=1)
    d = 0.02 * np.tanh(v / 0.25) - 0.01 * v + 0.002 * rng.standard_normal(n)
    for k in range(n):
        learner.predict(X[k])
        learner.train(X[k], d[k])
        if k % 1000 == 999:
            _check_covariances(learner.ekf, f"{label}, update {k + 1}")
            assert np.isfinite(learner.w).all()
    assert learner.ekf.n_updates == n


# -- state -------------------------------------------------------------------------
def test_state_round_trip_is_bit_identical():
    learner = RnnDekfLearner(RnnParams(seed=5))
    X, _, d = friction_signals(1400, noise=0.002)

    def advance(lrn, start, stop):
        out = []
        for k in range(start, stop):
            out.append(lrn.predict(X[k]))
            out.append(lrn.train(X[k - 20], d[k - 20]) if k >= 20 else 0.0)
            if k == start + 150:  # toggle learning inside the replayed window
                lrn.learning = not lrn.learning
        return out

    advance(learner, 0, 800)  # mid-annealing of Q (Q_anneal = 10, decays over ~2300 updates)
    saved = learner.state()
    text = json.dumps(saved)
    first = advance(learner, 800, 1100)
    end_state = learner.state()

    learner.load_state(saved)
    assert advance(learner, 800, 1100) == first  # bit-identical floats
    assert learner.state() == end_state

    learner.load_state(json.loads(text))  # through JSON (float repr round-trips exactly)
    assert advance(learner, 800, 1100) == first

    fresh = RnnDekfLearner(RnnParams(seed=5))  # a new learner of the same params
    fresh.load_state(json.loads(text))
    assert advance(fresh, 800, 1100) == first
    assert fresh.state() == end_state


def test_state_is_plain_python():
    def check(obj):
        if isinstance(obj, dict):
            for key, value in obj.items():
                assert isinstance(key, str)
                check(value)
        elif isinstance(obj, list):
            for value in obj:
                check(value)
        else:
            assert type(obj) in (float, int, bool), type(obj)
    check(RnnDekfLearner().state())


def test_load_state_rejects_mismatched_layout():
    saved = RnnDekfLearner(RnnParams(n_hidden1=5)).state()
    with pytest.raises(StateError, match="layout"):
        RnnDekfLearner().load_state(saved)
    saved = RnnDekfLearner().state()
    saved["ekf"]["K"] = saved["ekf"]["K"][:-1]
    with pytest.raises(StateError, match="groups"):
        RnnDekfLearner().load_state(saved)


# -- behaviour of the learner -------------------------------------------------------------
def test_learning_off_changes_no_weight_or_covariance():
    learner = RnnDekfLearner()
    X, _, d = friction_signals(300, noise=0.002)
    for k in range(100):
        learner.train(X[k], d[k])
    learner.learning = False
    w = learner.w.copy()
    K = [Kk.copy() for Kk in learner.ekf.K]
    r, q, n = learner.ekf.r, learner.ekf.q, learner.ekf.n_updates
    h1 = learner.trainer.h1.copy()
    net = learner.net
    for k in range(100, 300):
        y_ref, h1 = net.output(w, X[k], h1)
        phi = learner.train(X[k], d[k])
        assert phi == pytest.approx(d[k] - y_ref, abs=1e-15)  # innovation target - output
    assert np.array_equal(learner.w, w)
    assert all(np.array_equal(a, b) for a, b in zip(learner.ekf.K, K))
    assert (learner.ekf.r, learner.ekf.q, learner.ekf.n_updates) == (r, q, n)
    np.testing.assert_allclose(learner.trainer.h1, h1, rtol=0, atol=1e-15)  # the stream advanced


def test_predict_does_not_learn_and_streams_are_separate():
    learner = RnnDekfLearner()
    learner.learning = False
    X, _, d = friction_signals(200, noise=0.0)
    w = learner.w.copy()
    for k in range(200):
        y = learner.predict(X[k])
        # same weights, same inputs from the same zero state: both streams agree exactly
        assert d[k] - learner.train(X[k], d[k]) == pytest.approx(y, abs=1e-15)
    assert np.array_equal(learner.w, w)
    learner.predict(X[0])  # advancing one stream does not move the other
    assert not np.array_equal(learner.predictor.h1, learner.trainer.h1)


def test_innovation_is_computed_before_the_update():
    learner = RnnDekfLearner()
    x = [0.3, -0.2, 0.5]
    y = learner.net.output(learner.w, x, np.zeros(6))[0]
    assert learner.train(x, 0.05) == pytest.approx(0.05 - y, abs=1e-15)


def test_deterministic_given_seed():
    X, _, d = friction_signals(500, noise=0.002)
    runs = []
    for seed in (3, 3, 4):
        learner = RnnDekfLearner(RnnParams(seed=seed))
        out = [(learner.predict(X[k]), learner.train(X[k], d[k])) for k in range(500)]
        runs.append((out, learner.state()))
    assert runs[0] == runs[1]
    assert runs[0][0] != runs[2][0]


def test_bad_inputs_raise_and_leave_state_unchanged():
    learner = RnnDekfLearner()
    learner.train([0.1, 0.2, 0.3], 0.01)
    before = learner.state()
    with pytest.raises(InputError, match="NaN or inf"):
        learner.predict([0.1, float("nan"), 0.3])
    with pytest.raises(InputError, match="NaN or inf"):
        learner.train([0.1, float("inf"), 0.3], 0.01)
    with pytest.raises(InputError, match="target"):
        learner.train([0.1, 0.2, 0.3], float("nan"))
    with pytest.raises(InputError, match="n_inputs = 3"):
        learner.predict([0.1, 0.2])
    with pytest.raises(InputError, match="n_inputs = 3"):
        learner.train(0.1, 0.01)
    assert learner.state() == before


# -- parameters ---------------------------------------------------------------------
@pytest.mark.parametrize("changes, name", [
    ({"n_inputs": 0}, "n_inputs"),
    ({"n_hidden1": 2.5}, "n_hidden1"),
    ({"n_hidden2": -1}, "n_hidden2"),
    ({"output_scale": 0.0}, "output_scale"),
    ({"init_scale": -0.1}, "init_scale"),
    ({"seed": -1}, "seed"),
    ({"decoupled": 2}, "decoupled"),
    ({"epsilon": 0.0}, "epsilon"),
    ({"Q": float("nan")}, "Q"),
    ({"Q": 1e-14}, "Q"),  # below the floor 1e-12/epsilon
    ({"R": 0.0}, "R"),
    ({"R": float("inf")}, "R"),
    ({"R_anneal": 0.5}, "R_anneal"),
    ({"Q_anneal": 0.9}, "Q_anneal"),
    ({"R_decay": 1.5}, "R_decay"),
    ({"Q_decay": 0.0}, "Q_decay"),
    ({"epsilon": "0.1"}, "epsilon"),
])
def test_bad_params_raise(changes, name):
    with pytest.raises(ParameterError, match=rf"RnnParams\.{name} ="):
        RnnParams(**changes)


def test_params_have_units_and_descriptions():
    specs = RnnParams.flat_params()
    assert {"n_inputs", "n_hidden1", "n_hidden2", "epsilon", "Q", "R", "seed", "decoupled"} <= set(specs)
    for name, fp in specs.items():
        assert fp.spec.unit and fp.spec.description, name
    assert specs["R"].spec.unit == "N.m2" and specs["output_scale"].spec.unit == "N.m"
