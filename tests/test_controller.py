"""The adaptive back-stepping controller: Lyapunov signs, convergence, bounds, observers."""
import math

import numpy as np
import pytest

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.controller import ABFO, ABFORO, BacksteppingController, ControllerParams
from fmus.models.errors import InputError
from fmus.models.estimator import DekfRnnEstimator, EstimatorParams
from fmus.models.trajectory import Trajectory, TrajectoryParams

ControllerInputs = BacksteppingController.Inputs


def control_step(ctrl: BacksteppingController, x, dt: float):
    """The law at the current sample, then the estimators advanced over dt."""
    law = ctrl.law(x)
    ctrl.update(ctrl.t, x, dt)
    return law


def advance(plant: BallScrewPlant, u: float, dt: float) -> None:
    plant.update(plant.t, [u], dt)

RATES = ["eta_0", "eta_1", "alpha0_hat", "alpha3_hat", "alpha4_hat", "E_hat"]


class FlippedController(BacksteppingController):
    """The controller with the sign of one law flipped (to show the test can fail)."""

    flip: str | None = None

    def eta(self, y_2, h):
        eta_0, eta_1 = super().eta(y_2, h)
        return (-eta_0 if self.flip == "eta_0" else eta_0), (-eta_1 if self.flip == "eta_1" else eta_1)

    def rates(self, x, out):
        r = super().rates(x, out)
        if self.flip in r:
            r[self.flip] = -r[self.flip]
        return r

    def composite_rates(self):
        r = super().composite_rates()
        return {k: -v for k, v in r.items()} if self.flip == "composite" else r


def lyapunov_run(flip=None, dt=1e-4, T=4.0, network=False, trace=None, mode=ABFORO, **more):
    """Matched plant and controller, ideal sensing, constant T_d.

    Returns V_4 (paper eq. 32) at every sample, with the true alphas
    alpha_0 = sigma_0, alpha_3 = sigma_0 sigma_1, alpha_4 = sigma_1 + sigma_2 and
    E = T_d - T_d_hat. Without the network T_d_hat = 0, so E = T_d is constant. With
    ``network`` the combined law runs: the estimator (DOB, projection of the friction
    regressors, DEKF-trained network) closes the loop through T_d_hat, so E(t) moves
    with the network; then V_4 minus the network's own work on the E-term,
    W(t) = sum of [(E_hat - E_new)^2 - (E_hat - E_old)^2] / (2 rho) over the samples
    (the only term of dV_4/dt the controller's laws do not cancel, exactly as
    discretized), is returned. ``trace`` (a dict), if given, receives T_d_hat and W.
    """
    E = 0.02
    pp = PlantParams.from_flat(counts_per_rev=0, dac_bits=0, load_torque=E, max_substep=dt)
    f = pp.true_friction()
    a0, a3, a4 = f.sigma_0, f.sigma_0 * f.sigma_1, f.sigma_1 + f.sigma_2
    # adaptation gains 10x the defaults, so that every law moves V_4 visibly in 4 s
    cp = ControllerParams(mode=mode, alpha0_hat_0=0.8 * a0, alpha3_hat_0=1.2 * a3, alpha4_hat_0=0.9 * a4,
                          gamma_0=2e5, gamma_3=2e7, gamma_4=500.0, **more)
    ctrl = FlippedController(cp)
    ctrl.flip = flip
    plant = BallScrewPlant(pp, step=dt)
    est = DekfRnnEstimator(EstimatorParams.from_flat(learning_delay=0.5), step=dt) if network else None
    # q_d = 0.2 (1 - cos(pi t / 2)): starts at rest where the plant is, reverses at 2 s and 4 s
    traj = Trajectory(TrajectoryParams(amplitude=0.2, frequency=0.25, offset=0.2, phase=-math.pi / 2))
    V = np.empty(int(round(T / dt)))
    W, E_prev = 0.0, None
    for k in range(len(V)):
        r = traj.reference(k * dt)
        T_d_hat = est.T_d_hat(plant.q, plant.q_dot) if network else 0.0
        E_k = E - T_d_hat
        if E_prev is not None:  # the network's work on the E-term of V_4 over the last sample
            W += ((ctrl.E_hat - E_k) ** 2 - (ctrl.E_hat - E_prev) ** 2) / (2 * cp.rho)
        E_prev = E_k
        x = ControllerInputs(r.q_d, r.q_d_dot, r.q_d_ddot, plant.q, plant.q_dot, T_d_hat)
        out = ctrl.law(x)
        if flip is None:
            assert out.u == out.u_unsat  # no saturation: the pure laws
        zt0, zt1 = plant.z - ctrl.z0_hat, plant.z - ctrl.z1_hat
        V[k] = (0.5 * out.y_1**2 + 0.5 * out.y_2**2 + (ctrl.E_hat - E_k) ** 2 / (2 * cp.rho)
                + 0.5 * a0 * zt0**2 + 0.5 * a3 * zt1**2
                + (a0 - ctrl.alpha0_hat) ** 2 / (2 * cp.gamma_0)
                + (a3 - ctrl.alpha3_hat) ** 2 / (2 * cp.gamma_3)
                + (a4 - ctrl.alpha4_hat) ** 2 / (2 * cp.gamma_4)) - W
        if network:
            est.update(est.t, [plant.q, plant.q_dot, out.u, out.T_f_hat, *out.T_f_terms], dt)
        if trace is not None:
            trace.setdefault("T_d_hat", []).append(T_d_hat)
            trace.setdefault("W", []).append(W)
            if ctrl.friction_id is not None:
                trace.setdefault("engaged", []).append(ctrl.friction_id.engaged)
                trace.setdefault("alpha", []).append((ctrl.alpha0_hat, ctrl.alpha3_hat, ctrl.alpha4_hat))
        ctrl.update(ctrl.t, x, dt)
        advance(plant, out.u, dt)
    return V


def largest_rise(V):
    """The largest amount V climbs above its running minimum."""
    return float(np.max(V - np.minimum.accumulate(V)))


def test_lyapunov_function_does_not_increase():
    # the laws as docs/models.md reads them make dV_4/dt = -k1 y1^2 - k2 y2^2 - ... <= 0;
    # discretized at 0.1 ms V_4 must not rise by more than 1e-5 of V_4(0) (measured 2.4e-7)
    V = lyapunov_run()
    assert V[-1] < 0.8 * V[0]  # measured 0.6: the parameter errors decay only with excitation
    assert largest_rise(V) <= 1e-5 * V[0]


@pytest.mark.parametrize("flip", RATES)
def test_lyapunov_test_catches_each_flipped_sign(flip):
    # with any one sign of eqs. 34-39 flipped, V_4 climbs by > 1e-2 of V_4(0)
    # (measured: 0.022 for eta_0, the weakest, up to 205 for alpha3_hat)
    V = lyapunov_run(flip)
    assert largest_rise(V) > 1e-2 * V[0]


def test_lyapunov_function_with_the_network_in_the_loop():
    # the combined law: the network's T_d_hat (trained on the DOB target with the friction
    # regressors projected out) enters u and moves E = T_d - T_d_hat. The controller's
    # laws still cancel every cross term, so V_4 minus the network's work on the E-term
    # must not rise by more than the same 1e-5 of V_4(0) as without the network
    # (measured 2.3e-7, as without it), while the network does learn (T_d_hat moves)
    trace = {}
    V = lyapunov_run(network=True, trace=trace)
    assert largest_rise(V) <= 1e-5 * V[0]
    assert V[-1] < 0.8 * V[0]  # measured 0.58
    assert abs(trace["T_d_hat"][-1] - 0.02) < 0.005  # N.m: the network holds the load (measured 0.0187)
    # its work on V_4 is far larger than any rise left: the correction is not idle
    assert abs(trace["W"][-1]) > 100 * largest_rise(V)  # measured 5.9e-5 against 2.7e-10


@pytest.mark.parametrize("flip", RATES)
@pytest.mark.slow
def test_lyapunov_test_with_the_network_still_catches_each_flipped_sign(flip):
    # the network in the loop does not mask a wrong sign: with any one sign flipped,
    # V_4 - W climbs by > 1e-2 of V_4(0) (measured: 0.043 for alpha0_hat, the weakest
    # here, 0.10 for eta_0, up to 205 for alpha3_hat)
    V = lyapunov_run(flip, network=True)
    assert largest_rise(V) > 1e-2 * V[0]


def test_nominal_ideal_sensing_converges_with_bounded_estimates():
    dt = 1e-3
    plant = BallScrewPlant(PlantParams.from_flat(counts_per_rev=0, dac_bits=0), step=dt)
    cp = ControllerParams(mode=ABFO)
    ctrl = BacksteppingController(cp)
    traj = Trajectory(TrajectoryParams(amplitude=0.05, frequency=0.2))
    err = []
    bounds = cp.bounds()
    for k in range(40000):
        r = traj.reference(k * dt)
        out = control_step(ctrl, ControllerInputs(r.q_d, r.q_d_dot, r.q_d_ddot, plant.q, plant.q_dot), dt)
        advance(plant, out.u, dt)
        err.append(plant.q - traj.reference((k + 1) * dt).q_d)
        for name, (lo, hi) in bounds.items():
            assert lo <= getattr(ctrl, name) <= hi
    err = np.abs(np.array(err))
    early, late = err[:5000].max(), np.sqrt(np.mean(err[30000:] ** 2))
    assert late < 1e-6  # rad; measured 2.5e-7
    assert late < 0.01 * early


def drift_run(mode: str, cp: ControllerParams):
    """S3's lubrication change as a slow drift (T_c, T_s up 30 % with a 60 s time constant,
    sigma_2 doubled), 300 s of R1 in ``mode``, 40000 counts/rev, checked: every value
    finite, every estimate inside its range, the command within u_max. Returns the
    result and the RMS tracking error over [20, 40] s and over [280, 300] s."""
    from orchestrator.study.runner import run_closed_loop

    overrides = {"plant.drift_amplitude": 0.3, "plant.drift_time_constant": 60.0, "plant.sigma_2_scale": 2.0}
    result, stats = run_closed_loop("S1", "R1", mode, stop_time=300.0, overrides=overrides)
    assert stats.steps == 300000
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name])), name
    for name, (lo, hi) in cp.bounds().items():
        values = result[f"controller.{name}"]
        assert values.min() >= lo and values.max() <= hi, name
    assert np.max(np.abs(result["controller.u"])) <= cp.u_max
    t = result["time"]
    e = result["plant.q_true"] - result["trajectory.q_d"]
    return result, np.sqrt(np.mean(e[(t > 20) & (t < 40)] ** 2)), np.sqrt(np.mean(e[t > 280] ** 2))


@pytest.mark.soak
def test_drift_300_s_keeps_everything_bounded():
    # ABFORO with its reconstructed-error estimator; the drift is followed: the late error
    # stays near the early one
    _, early, late = drift_run("ABFORO", ControllerParams())
    assert late < 2.0 * early


@pytest.mark.parametrize("which", ["z0_hat", "z1_hat"])
def test_each_observer_alone_converges_to_the_true_bristle_state(which):
    # reference = the plant's own state, so y_2 = 0 and eta_0 = eta_1 = 0: each observer
    # runs alone, z_tilde' = -sigma_0 h z_tilde; with the parameters known and the
    # plant moving, z_hat -> z. Open-loop torque, ideal sensing, wrong initial z_hat.
    dt = 2e-4
    plant = BallScrewPlant(PlantParams.from_flat(counts_per_rev=0, dac_bits=0), step=dt)
    ctrl = BacksteppingController(ControllerParams(mode=ABFO, gamma_0=0.0, gamma_3=0.0, gamma_4=0.0,
                                                   z0_hat_0=1e-3, z1_hat_0=-1e-3))
    bound = 0.11 / 86.4
    errs = []
    for k in range(30000):
        x = ControllerInputs(plant.q, plant.q_dot, 0.0, plant.q, plant.q_dot)
        out = control_step(ctrl, x, dt)
        assert out.y_2 == 0.0
        advance(plant, 0.2 * math.sin(2 * math.pi * 0.5 * k * dt), dt)
        errs.append(abs(getattr(ctrl, which) - plant.z))
    assert errs[0] > 0.5 * bound
    # the observer integrates the same ODE with the velocity held per step, so what is
    # left is the step's discretization error: below 1 % of the bristle bound
    assert max(errs[15000:]) < 0.01 * bound


def test_saturation_freezes_adaptation():
    ctrl = BacksteppingController(ControllerParams(mode=ABFORO, u_max=0.5))
    before = ctrl.state()["state"]
    x = ControllerInputs(q_d=1.0, q_d_dot=0.0, q_d_ddot=0.0, q=0.0, q_dot=0.0)
    out = control_step(ctrl, x, 1e-3)
    assert out.u == 0.5 and out.u_unsat > 0.5
    after = ctrl.state()["state"]
    for k in ("alpha0_hat", "alpha3_hat", "alpha4_hat", "E_hat"):
        assert after[k] == before[k]


def test_projection_keeps_estimates_in_range():
    cp = ControllerParams(mode=ABFORO, gamma_0=1e12, gamma_3=1e14, gamma_4=1e9, rho=1e9)
    ctrl = BacksteppingController(cp)
    # the ranges, from Table 1 (sigma_0 = 86.4, sigma_1 = 4.7, sigma_2 = 0.01) and the factor 5
    expected = {"alpha0_hat": (86.4 / 5, 86.4 * 5), "alpha3_hat": (0.0, 86.4 * 4.7 * 5),
                "alpha4_hat": (0.0, (4.7 + 0.01) * 5), "E_hat": (-1.0, 1.0)}
    bounds = cp.bounds()
    assert bounds.keys() == expected.keys()
    for name, (lo, hi) in expected.items():
        assert bounds[name] == pytest.approx((lo, hi), rel=1e-12), name
    rng = np.random.default_rng(5)
    at_bound = set()
    for _ in range(2000):
        x = ControllerInputs(0.0, 0.0, 0.0, *rng.normal(0, [1e-3, 0.05]))
        control_step(ctrl, x, 1e-3)
        for name, (lo, hi) in expected.items():
            value = getattr(ctrl, name)
            assert lo - 1e-9 <= value <= hi + 1e-9, name
            if value in (bounds[name][0], bounds[name][1]):
                at_bound.add(name)
    assert at_bound == set(expected), at_bound  # the gains are huge: every estimate met a bound


def test_nan_input_is_refused():
    ctrl = BacksteppingController()
    with pytest.raises(InputError, match="q_dot = nan"):
        ctrl.output(0.0, ControllerInputs(0, 0, 0, 0, math.nan))


@pytest.mark.parametrize("mode, name", [(ABFO, "alpha0_hat"), (ABFO, "alpha3_hat"), (ABFO, "alpha4_hat"),
                                        (0, "alpha4_hat")])
def test_leakage_pulls_estimates_back_at_its_rate(mode, name):
    # sigma-modification alone (y_2 = 0, so the laws are silent): alpha_hat' =
    # -leakage (alpha_hat - alpha_hat_0), stepped explicitly: the distance shrinks by
    # (1 - leakage dt) per step (exact to 1e-12)
    cp = ControllerParams(mode=mode, leakage=10.0)
    ctrl = BacksteppingController(cp)
    start = getattr(ctrl, name)
    setattr(ctrl, name, 2.0 * start)
    x = ControllerInputs(0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(300):
        assert control_step(ctrl, x, 1e-3).y_2 == 0.0
    assert getattr(ctrl, name) - start == pytest.approx(start * (1 - 10.0 * 1e-3) ** 300, rel=1e-12)


@pytest.mark.parametrize("mode", [0, ABFO, ABFORO])
def test_one_step_of_every_law_against_a_hand_computation(mode):
    # one update from a chosen state, every quantity written out from the module docstring's
    # equations with Table 1's nominal model: the observers advanced exactly over dt, each
    # adaptive law one explicit step with its regressor at t_n (the estimates before the
    # step), no projection and no saturation active. Tolerance: rounding only.
    J, k_1, T_c, T_s, q_dot_s, sigma_0 = 0.246, 20.0, 0.088, 0.11, 0.056, 86.4
    gamma_0, gamma_3, gamma_4, rho, dt = 2e4, 2e6, 50.0, 5.0, 1e-3
    q_d, q_d_dot, q_d_ddot, q, q_dot, T_d_hat = 0.01, 0.02, 0.1, 0.0105, 0.03, 0.001
    z0, z1, a0, a3, a4, E = 1.0e-3, 2.0e-3, 80.0, 400.0, 4.0, 0.002
    ctrl = BacksteppingController(ControllerParams(mode=mode))
    ctrl.z0_hat, ctrl.z1_hat, ctrl.alpha0_hat, ctrl.alpha3_hat, ctrl.alpha4_hat, ctrl.E_hat = z0, z1, a0, a3, a4, E
    ctrl.update(0.0, ControllerInputs(q_d, q_d_dot, q_d_ddot, q, q_dot, T_d_hat, 0.0, 0.0), dt)

    y_2 = q_dot - (q_d_dot - k_1 * (q - q_d))
    h = abs(q_dot) / (T_c + (T_s - T_c) * math.exp(-(q_dot / q_dot_s) ** 2))
    r = sigma_0 * h
    decay = (1.0 - math.exp(-r * dt)) / r  # the integral of exp(-r s) over the step
    expected = {
        "z0_hat": z0 + (q_dot - y_2 / J - r * z0) * decay,
        "z1_hat": z1 + (q_dot + y_2 * h / J - r * z1) * decay,
        "alpha0_hat": a0 - dt * gamma_0 / J * y_2 * z0,
        "alpha3_hat": a3 + dt * gamma_3 / J * y_2 * h * z1,
        "alpha4_hat": a4 - dt * gamma_4 / J * y_2 * q_dot,
        "E_hat": E - dt * rho * y_2 / J,
    }
    before = dict(zip(expected, (z0, z1, a0, a3, a4, E)))
    adapts = {0: ("alpha4_hat",), ABFO: ("z0_hat", "z1_hat", "alpha0_hat", "alpha3_hat", "alpha4_hat")}.get(
        mode, tuple(expected))
    assert not ctrl.saturated
    for name, value in expected.items():
        got = getattr(ctrl, name)
        if name in adapts:  # the change itself to 1e-9: a regressor from the wrong sample moves it by %
            assert got - before[name] == pytest.approx(value - before[name], rel=1e-9, abs=0), name
        else:
            assert got == before[name], name
