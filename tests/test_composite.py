"""The composite mode (controller mode 4): the on-line least squares of the friction
parameters and the composite term of the adaptive laws, against hand computations;
the Lyapunov sign test in this mode; exactness in the matched case; bounded estimates
over 300 s; the state round trip."""
import math

import numpy as np
import pytest

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.controller import ABFORO, COMPOSITE, BacksteppingController, ControllerParams
from fmus.models.dob import BinomialLowPass
from fmus.models.friction import LuGreParams, phi1, phi2
from fmus.models.identifier import FrictionIdentifier, IdentifierParams, smallest_eigenvalue, solve_spd
from fmus.models.trajectory import Trajectory, TrajectoryParams
from test_controller import ControllerInputs, drift_run, largest_rise, lyapunov_run

NOMINAL = LuGreParams()
J = 0.246
GAMMA = (2e4, 2e6, 50.0)


def spd(rng, n):
    M = rng.normal(size=(n, n))
    return M @ M.T + 0.1 * np.eye(n)


def test_the_identifier_step_against_a_hand_computation():
    # N = 2: the velocity is the least-squares slope of 4 positions centred on the step,
    # z_m the nominal LuGre state advanced exactly over it, every channel through Q(s)
    # and the high-pass; R and b gain T phi phi^T and T phi tau, after lambda
    T, N = 1e-3, 2
    p = IdentifierParams(half_window=N, delay=0.0, memory=2.0, omega=30.0, highpass=0.7, q_ref=0.1)
    fid = FrictionIdentifier(p, NOMINAL, J, T)
    rng = np.random.default_rng(3)
    q = np.cumsum(rng.normal(0.0, 2e-4, 12)) + 1e-3 * np.arange(12)
    u = rng.normal(0.0, 0.2, 12)
    lp = BinomialLowPass(30.0, 3, 7, T)   # the same filter, run by hand beside it
    z, low, R, b = 0.0, None, np.zeros((5, 5)), np.zeros(5)
    lam, k_hp = math.exp(-T / 2.0), 1.0 - math.exp(-0.7 * T)
    for n in range(12):
        fid.update(n * T, u[n], q[n], T)
        if n < 2 * N - 1:
            continue
        c = n - N                                                  # the step [t_c, t_c + T]
        v = (-1.5 * q[c - 1] - 0.5 * q[c] + 0.5 * q[c + 1] + 1.5 * q[c + 2]) / (5.0 * T)
        g = NOMINAL.T_c + (NOMINAL.T_s - NOMINAL.T_c) * math.exp(-(v / NOMINAL.q_dot_s) ** 2)
        a = NOMINAL.sigma_0 * abs(v) / g
        z_mean = z + (v - a * z) * T * phi2(a * T)
        s = q[c] / 0.1
        w = [u[c], q[c], z_mean, -abs(v) / g * z_mean, v, s, s ** 3]
        if n == 2 * N - 1:
            lp.reset([0.0] + w[1:])
        X = lp.x
        raw = np.r_[X[-1, 0] - J * 30.0 ** 2 * (X[-3, 1] - 2 * X[-2, 1] + X[-1, 1]), X[-1, 2:]]
        low = raw.copy() if low is None else low
        hp = raw - low
        low = low + k_hp * (raw - low)
        R = lam * R + T * np.outer(hp[1:], hp[1:])
        b = lam * b + T * hp[1:] * hp[0]
        lp.update(w, T)
        z = z + (v - a * z) * T * phi1(a * T)
        assert fid.z_m == pytest.approx(z, rel=1e-12, abs=1e-18)
        np.testing.assert_allclose(fid.R, R, rtol=1e-10, atol=1e-22)
        np.testing.assert_allclose(fid.b, b, rtol=1e-10, atol=1e-22)
    assert np.abs(R).max() > 0.0


def test_the_normal_equations_are_the_least_squares_fit_of_alpha():
    # eliminating the nuisance (Schur complement) gives the alpha part of the full
    # least-squares solution (Frisch-Waugh-Lovell), here against numpy's solve
    rng = np.random.default_rng(7)
    fid = FrictionIdentifier(IdentifierParams(), NOMINAL, J)
    for _ in range(5):
        R, b = spd(rng, 5), rng.normal(size=5)
        fid.R, fid.b = R.tolist(), b.tolist()
        Ra, ba = fid.normal_equations()
        ridge = 1e-9 * (R[3, 3] + R[4, 4])
        Rr = R + np.diag([0, 0, 0, ridge, ridge])
        np.testing.assert_allclose(Ra, R[:3, :3] - R[:3, 3:] @ np.linalg.solve(Rr[3:, 3:], R[3:, :3]), rtol=1e-12)
        np.testing.assert_allclose(np.linalg.solve(Ra, ba), np.linalg.solve(Rr, b)[:3], rtol=1e-9)


def test_solve_and_the_smallest_eigenvalue_against_numpy():
    rng = np.random.default_rng(11)
    for _ in range(20):
        A, x = spd(rng, 3), rng.normal(size=3)
        np.testing.assert_allclose(solve_spd(A.tolist(), (A @ x).tolist()), x, rtol=1e-10)
        assert smallest_eigenvalue(A.tolist()) == pytest.approx(np.linalg.eigvalsh(A)[0], rel=1e-9)
    assert smallest_eigenvalue(np.diag([2.0, 2.0, 2.0]).tolist()) == 2.0


def test_the_composite_term_against_a_hand_computation():
    # kappa (R_a + epsilon Gamma^-1)^-1 (b_a - R_a alpha) while engaged; engaged when the
    # fit is further than `engage` (relative, Euclidean) and the weakest direction's
    # information at least min_information; released below `release` or that information
    p = IdentifierParams(rate=2.0, epsilon=0.03, engage=0.05, release=0.005, min_information=1e-3)
    fid = FrictionIdentifier(p, NOMINAL, J)
    alpha = np.array([86.4, 406.08, 4.71])
    scale = alpha.copy()
    R = np.zeros((5, 5))
    R[:3, :3] = np.diag([1e-5, 1e-6, 1e-2])    # Gamma^1/2 R Gamma^1/2 = diag(0.2, 2, 0.5): excited
    R[3:, 3:] = np.eye(2)
    fid.R = R.tolist()
    target = alpha * np.array([1.3, 0.9, 1.1])
    fid.b = np.r_[R[:3, :3] @ target, 0.0, 0.0].tolist()
    rates, x = fid.composite_rates(alpha, GAMMA, scale)
    hand = np.linalg.solve(R[:3, :3] + 0.03 * np.diag(1 / np.array(GAMMA)), R[:3, :3] @ (target - alpha))
    np.testing.assert_allclose(x, hand, rtol=1e-12)
    np.testing.assert_allclose(rates, 2.0 * hand, rtol=1e-12)
    assert fid.engaged and fid.excitation == pytest.approx(0.2 / 1e-3, rel=1e-9)
    # within 5 % but beyond 0.5 %: still engaged (hysteresis); within 0.5 %: released
    near = alpha + 0.02 * (target - alpha) / np.linalg.norm((target - alpha) / scale)
    fid.b = np.r_[R[:3, :3] @ near, 0.0, 0.0].tolist()
    assert fid.composite_rates(alpha, GAMMA, scale)[0] != [0.0, 0.0, 0.0] and fid.engaged
    fid.b = np.r_[R[:3, :3] @ (alpha * 1.001), 0.0, 0.0].tolist()
    assert fid.composite_rates(alpha, GAMMA, scale)[0] == [0.0, 0.0, 0.0] and not fid.engaged
    # 2 % away from a released state: not engaged (below `engage`)
    fid.b = np.r_[R[:3, :3] @ near, 0.0, 0.0].tolist()
    assert fid.composite_rates(alpha, GAMMA, scale)[0] == [0.0, 0.0, 0.0] and not fid.engaged
    # far, but one direction without information: not engaged
    R[1, 1] = 1e-12
    fid.R, fid.b = R.tolist(), np.r_[R[:3, :3] @ target, 0.0, 0.0].tolist()
    fid.composite_rates(alpha, GAMMA, scale)
    assert not fid.engaged and fid.excitation < 1.0


def test_one_step_of_the_composite_laws_against_a_hand_computation():
    # alpha_hat(n+1) = alpha_hat + T (tracking law + kappa correction), the tracking law
    # being the paper's (eqs. 34-36, tested in test_controller.py); E_hat as in ABFORO
    cp = ControllerParams(mode=COMPOSITE)
    ctrl = BacksteppingController(cp)
    R = np.zeros((5, 5))
    R[:3, :3] = np.diag([1e-5, 1e-6, 1e-2])
    R[3:, 3:] = np.eye(2)
    target = np.array([1.2 * 86.4, 1.1 * 406.08, 1.3 * 4.71])
    ctrl.friction_id.R, ctrl.friction_id.b = R.tolist(), np.r_[R[:3, :3] @ target, 0.0, 0.0].tolist()
    x = ControllerInputs(0.01, 0.05, 0.0, 0.0095, 0.048, 0.003)
    law = ctrl.law(x)
    before = np.array([ctrl.alpha0_hat, ctrl.alpha3_hat, ctrl.alpha4_hat])
    paper = ctrl.rates(x, law)
    z0 = ctrl.z0_hat
    y_2, h = law.y_2, law.h
    assert paper["alpha0_hat"] == pytest.approx(-(2e4 / J) * y_2 * z0, rel=1e-12)
    correction = np.linalg.solve(R[:3, :3] + cp.friction_id.epsilon * np.diag(1 / np.array(GAMMA)),
                                 R[:3, :3] @ (target - before))
    ctrl.update(0.0, x, 1e-3)
    hand = before + 1e-3 * (np.array([paper[k] for k in ("alpha0_hat", "alpha3_hat", "alpha4_hat")])
                            + cp.friction_id.rate * correction)
    np.testing.assert_allclose([ctrl.alpha0_hat, ctrl.alpha3_hat, ctrl.alpha4_hat], hand, rtol=1e-12)
    assert ctrl.E_hat == pytest.approx(-cp.rho * y_2 / J * 1e-3, rel=1e-12)
    out = ctrl.output(1e-3, x)
    np.testing.assert_allclose([out.alpha0_fit, out.alpha3_fit, out.alpha4_fit], before + correction, rtol=1e-12)
    assert out.composite_on == 1.0


@pytest.mark.parametrize("mode", [0, 1, ABFORO, 3])
def test_the_composite_outputs_are_zero_in_the_other_modes(mode):
    ctrl = BacksteppingController(ControllerParams(mode=mode))
    out = ctrl.output(0.0, ControllerInputs(0.01, 0.05, 0.0, 0.0095, 0.048))
    assert (out.alpha0_fit, out.alpha3_fit, out.alpha4_fit, out.composite_on, out.excitation) == (0.0,) * 5
    assert ctrl.friction_id is None


COMPOSITE_SIGN_TEST = {"mode": COMPOSITE, "friction_id": IdentifierParams(delay=1.0, min_information=1e-6)}


def test_lyapunov_function_does_not_increase_in_the_composite_mode():
    # matched plant and controller, ideal sensing: the least squares are exact (b_a =
    # R_a alpha), so the composite term adds -kappa x^T (A + eps I)^-1 A x <= 0 to
    # dV_4/dt: V_4 must not rise by more than the paper's 1e-5 of V_4(0) (measured
    # 2.4e-7, as in ABFORO), and falls far below ABFORO's 0.60 (measured 0.094)
    trace = {}
    V = lyapunov_run(trace=trace, **COMPOSITE_SIGN_TEST)
    assert largest_rise(V) <= 1e-5 * V[0]
    assert V[-1] < 0.2 * V[0]
    assert any(trace["engaged"])  # engaged after the reversal at 2 s (measured from 2.4 s)


@pytest.mark.parametrize("flip", ["composite", "alpha0_hat"])
def test_the_sign_test_catches_a_flipped_sign_in_the_composite_mode(flip):
    # the composite term with its sign flipped pushes alpha_hat away from the fit: V_4
    # climbs by 3.7 V_4(0); a flipped tracking law (alpha0_hat) is still caught
    V = lyapunov_run(flip, **COMPOSITE_SIGN_TEST)
    assert largest_rise(V) > 1e-2 * V[0]


def test_matched_ideal_sensing_the_fit_converges_to_the_plant_parameters():
    # the least squares against an independent truth: the plant's own sigma_0,
    # sigma_0 sigma_1 and sigma_1 + sigma_2, with the plant's friction x1.4 (S2) and the
    # nominal model told the paper's values (ideal sensing, 20 s of R1)
    dt = 1e-3
    plant = BallScrewPlant(PlantParams.from_flat(counts_per_rev=0, dac_bits=0, friction_scale=1.4), step=dt)
    ctrl = BacksteppingController(ControllerParams(mode=COMPOSITE))
    traj = Trajectory(TrajectoryParams(amplitude=0.05, frequency=0.2))
    for k in range(20000):
        r = traj.reference(k * dt)
        x = ControllerInputs(r.q_d, r.q_d_dot, r.q_d_ddot, plant.q, plant.q_dot)
        u = ctrl.output(k * dt, x).u
        ctrl.update(k * dt, x, dt)
        plant.update(k * dt, [u], dt)
    f = plant.params.true_friction()
    truth = np.array([f.sigma_0, f.sigma_0 * f.sigma_1 / 1.4, f.sigma_1 + f.sigma_2])  # alpha_3 w.r.t. the nominal h
    Ra, ba = ctrl.friction_id.normal_equations()
    np.testing.assert_allclose(np.linalg.solve(Ra, ba), truth, rtol=2e-3)    # measured within 0.03 %
    # the adaptive estimate follows in the well-excited direction (measured 1.5 % off);
    # the damping (alpha_3, alpha_4 together) is excited at the reversals only and is
    # still on its way after 20 s (measured -14 %)
    assert ctrl.alpha0_hat == pytest.approx(truth[0], rel=0.03)
    assert 406.08 < ctrl.alpha3_hat < truth[1] and 4.71 < ctrl.alpha4_hat < truth[2]


def test_the_state_round_trips_in_the_composite_mode():
    ctrl = BacksteppingController(ControllerParams(mode=COMPOSITE, friction_id=IdentifierParams(delay=0.05)))
    rng = np.random.default_rng(2)
    xs = [ControllerInputs(0.0, 0.0, 0.0, *rng.normal(0, [1e-3, 0.05]), 0.001) for _ in range(400)]
    for k, x in enumerate(xs[:200]):
        ctrl.update(k * 1e-3, x, 1e-3)
    saved = ctrl.state()
    other = BacksteppingController(ControllerParams(mode=COMPOSITE, friction_id=IdentifierParams(delay=0.05)))
    other.load_state(saved)
    for k, x in enumerate(xs[200:], start=200):
        for c in (ctrl, other):
            c.update(k * 1e-3, x, 1e-3)
        assert ctrl.output(k * 1e-3, x) == other.output(k * 1e-3, x)
    assert other.state() == ctrl.state()


@pytest.mark.soak
def test_300_s_of_drift_keep_every_estimate_bounded():
    # the drift of test_controller's ABFORO case, the composite mode as shipped
    cp = ControllerParams(mode=COMPOSITE)
    result, early, late = drift_run("composite", cp)
    for name in ("alpha0_fit", "alpha3_fit", "alpha4_fit"):  # the fit stays within a factor 2 of nominal
        nominal = getattr(cp, f"{name[:6]}_nominal")
        values = result[f"controller.{name}"][result["time"] > 5.0]
        assert 0.5 * nominal < values.min() and values.max() < 2.0 * nominal, name
    assert late < 1.5 * early
    assert result["controller.composite_on"].max() == 1.0  # the drift engaged the composite term


@pytest.mark.benchmark
def test_on_a_reference_that_barely_moves_the_composite_term_stays_off():
    # the excitation probe of cosim compare (R1 at 0.002 rad, +-13 counts, S2), 20 s: the
    # least squares' weakest direction gets at most 0.08 of the information the term
    # needs (measured 0.076 over 40 s), so the term never acts and the run is ABFORO's
    # bit for bit; on R1 itself (0.05 rad) it engages at 4.2 s (docs/benchmark.md)
    from orchestrator.study.experiment import PROBE
    from orchestrator.study.runner import run_closed_loop

    runs = {m: run_closed_loop(PROBE["scenario"], PROBE["reference"], m, stop_time=20.0,
                               overrides=PROBE["overrides"])[0] for m in ("ABFORO", "composite")}
    c = runs["composite"]
    assert c["controller.composite_on"].max() == 0.0
    assert 0.0 < c["controller.excitation"].max() < 0.1
    for name in ("controller.u", "plant.q_true", "controller.alpha0_hat", "controller.alpha3_hat"):
        assert np.array_equal(runs["ABFORO"][name], c[name]), name
