"""sigma_0 and sigma_1 from the pre-sliding torque tests (output-error fit).

Below break-away the axis moves by a few bristle deflections only (T_s / sigma_0,
about 8 encoder counts): there the LuGre model is, to first order, a mass on a spring
and a damper,

    J x'' + (sigma_1 + sigma_2) x' + sigma_0 x = u        (z ~ x while sigma_0 |z| << g)

(natural frequency sqrt(sigma_0 / J), damping ratio (sigma_1 + sigma_2) / (2 sqrt(sigma_0 J)));
the static deflection gives sigma_0, the response around the natural frequency (its
amplitude and phase) gives sigma_1. The tests reach sigma_0 |z| / g ~ 0.4, where the
first-order picture is off by ~25 %, so the fit uses the full model instead: the
position is simulated from the measured torque u_applied with the fitted static
parameters (T_c, T_s, q_dot_s, sigma_2) and the inertia J, and compared with the
measured position,

    r_k = q_meas(t_k) - q_meas(t_0) - c - q_sim(t_k; sigma_0, sigma_1, T_d)

over the whole record (steps and sines, one continuous run from rest), with two
nuisance parameters fitted too: the offset c (where the encoder count sits against the
true position) and a constant torque T_d on the axis (a load, gravity, the ripple at
that position; the rest before the tests then sits at z = -T_d / sigma_0).
:func:`simulate_position` integrates with the plant's own sub-step
(:func:`fmus.models.plant.substep`): a midpoint velocity, the bristle state exactly
over each sub-step with the velocity frozen, the momentum with the exact mean of z.

Uncertainty: the residuals are mostly encoder quantization, correlated over many
samples, so the covariance is the Jacobian sandwich with block sums (blocks of
``block`` samples; robust to that correlation), plus the static parameters'
covariance propagated through the sensitivity of the fit to them.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import numpy as np

from fmus.models.friction import DYNAMIC, STEADY_STATE, LuGre, LuGreParams
from fmus.models.plant import substep

from orchestrator.cosim.errors import UsageError

from .acquisition import ExperimentRecord
from .plan import SINE, TORQUE_STEP

__all__ = ["simulate", "simulate_position", "PreslidingData", "PreslidingFit", "presliding_data", "fit_presliding",
           "MIN_COUNTS"]

MIN_COUNTS = 4  # the tests must move the axis by at least this many encoder counts peak to peak


def simulate(u: np.ndarray, dt: float, J: float, friction: Mapping[str, float], substeps: int = 2,
             T_d: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position (rad), bristle state (rad) and velocity (rad/s) at t_1 .. t_N of an axis at
    rest at t_0 (q = v = 0, and z = -T_d / sigma_0: at rest under the constant load T_d)
    under the torque u[k] held over [t_k, t_(k+1)] (N.m) and the constant torque T_d, with
    LuGre friction (``friction``: the six parameters by name) and inertia J (kg m^2):
    the plant's own sub-step (:func:`fmus.models.plant.substep`), ``substeps`` per sample."""
    f = LuGre(LuGreParams(**friction))
    h = dt / substeps
    q = v = 0.0
    z = -T_d / f.sigma_0
    n = len(u)
    out_q, out_z, out_v = np.empty(n), np.empty(n), np.empty(n)
    for k, uk in enumerate(u.tolist()):
        for _ in range(substeps):
            q, v, z, _ = substep(q, v, z, uk, h, f, J, T_d)
        out_q[k], out_z[k], out_v[k] = q, z, v
    return out_q, out_z, out_v


def simulate_position(u: np.ndarray, dt: float, J: float, friction: Mapping[str, float],
                      substeps: int = 2) -> np.ndarray:
    """The position of :func:`simulate` only."""
    return simulate(u, dt, J, friction, substeps)[0]


@dataclasses.dataclass
class PreslidingData:
    """The pre-sliding record: u[k] over [t_k, t_(k+1)], y[k] = q(t_(k+1)) - q(t_0)."""

    t: np.ndarray          # s, t_1 .. t_N
    u: np.ndarray          # N.m
    y: np.ndarray          # rad
    dt: float
    resolution: float      # rad, the smallest position step seen (one encoder count)
    amplitude: float       # N.m, the test torque A
    tones: list[tuple[float, float, float]]  # (f Hz, t0, t1) of each sine


def presliding_data(record: ExperimentRecord) -> PreslidingData:
    t0, t1 = record.plan.presliding
    k0 = int(np.argmin(np.abs(record.t - t0)))
    k1 = int(np.argmin(np.abs(record.t - t1)))
    q = record.q[k0:k1 + 1]
    steps = np.abs(np.diff(record.q))
    moved = steps[steps > 1e-12]
    resolution = float(moved.min()) if moved.size else 0.0
    tones = [(s.frequency, s.t0, s.t1) for s in record.plan.segments if s.kind == SINE]
    amplitude = record.params.presliding_fraction * record.T_ref
    return PreslidingData(record.t[k0 + 1:k1 + 1], record.u_applied[k0 + 1:k1 + 1], q[1:] - q[0],
                          record.step, resolution, amplitude, tones)


@dataclasses.dataclass
class PreslidingFit:
    values: dict[str, float]  # sigma_0 (N.m/rad), sigma_1 (N.m.s/rad): the names of DYNAMIC
    offset: float            # rad
    load: float              # N.m, the constant torque T_d on the axis during the tests
    std: dict[str, float]    # by name: total (fit + propagated static)
    std_fit: dict[str, float]
    std_parts: dict[str, dict[str, float]]  # "residuals", "encoder grid", "static parameters": each part alone
    guess: dict[str, float]
    y_fit: np.ndarray        # rad, the fitted model's position
    residual_rms: float      # rad
    sensitivity_J: dict[str, float]  # d ln(sigma) / d ln(J)
    max_load: float          # max sigma_0 |z| / g reached in the fit (1 = break-away)
    nfev: int


def _tone_response(data: PreslidingData, f: float, t0: float, t1: float) -> tuple[float, float]:
    """Amplitudes (torque N.m, position rad) at frequency f over a whole number of periods."""
    sel = (data.t > t0 + 1e-9) & (data.t <= t1 + 1e-9)
    t = data.t[sel]
    basis = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    cu = np.linalg.lstsq(basis, data.u[sel], rcond=None)[0]
    cy = np.linalg.lstsq(basis, data.y[sel], rcond=None)[0]
    return math.hypot(cu[0], cu[1]), math.hypot(cy[0], cy[1])


def initial_guess(data: PreslidingData, static: dict[str, float], J: float,
                  segments) -> tuple[float, float]:
    """sigma_0 from the deflection between the +A and -A steps (LuGre's loading curve at
    rest, x = -(T_s / sigma_0) ln(1 - A / T_s)); sigma_1 from the sine closest to the
    natural frequency this gives (there |x| ~ A / ((sigma_1 + sigma_2) omega))."""
    plateau = {}
    for s in segments:
        if s.kind == TORQUE_STEP and s.level != 0.0:
            sel = (data.t > 0.5 * (s.t0 + s.t1)) & (data.t <= s.t1 + 1e-9)
            plateau[s.level] = float(np.mean(data.y[sel]))
    x = 0.5 * (plateau[1.0] - plateau[-1.0])
    A, T_s = data.amplitude, static["T_s"]
    if x <= 0.0 or A >= T_s:
        raise UsageError("the pre-sliding torque steps gave no deflection (the axis did not move under "
                         f"+-{A:.3g} N.m); raise experiment.presliding_fraction")
    sigma_0 = -T_s / x * math.log(1.0 - A / T_s)
    w_n = math.sqrt(sigma_0 / J)
    f, t0, t1 = min(data.tones, key=lambda tone: abs(math.log(2 * math.pi * tone[0] / w_n)))
    a_u, a_y = _tone_response(data, f, t0, t1)
    sigma_1 = a_u / (a_y * 2 * math.pi * f) - static["sigma_2"] if a_y > 0 else 0.0
    if not sigma_1 > 0.0:
        sigma_1 = math.sqrt(sigma_0 * J)  # damping ratio 0.5
    return sigma_0, sigma_1


def check_excitation(data: PreslidingData, fraction: float) -> None:
    span = float(data.y.max() - data.y.min())
    if data.resolution > 0.0 and span < MIN_COUNTS * data.resolution:
        raise UsageError(
            f"the pre-sliding tests moved the axis by {span / data.resolution:.0f} encoder counts peak to peak, "
            f"too few to resolve sigma_0 and sigma_1 (at least {MIN_COUNTS} are needed); raise "
            f"experiment.presliding_fraction (now {fraction:g}) towards 0.8, or use a finer encoder")


class _Model:
    """The output-error model of one record: x = (ln sigma_0, ln sigma_1, offset c, load T_d)."""

    def __init__(self, data: PreslidingData, static: dict[str, float], J: float):
        self.data, self.static, self.J = data, dict(static), J
        self.scale = data.resolution or 1e-6

    def position(self, x, static=None, J=None) -> np.ndarray:
        friction = {**(static or self.static), **dict(zip(DYNAMIC, np.exp(x[:2]).tolist()))}
        return x[2] + simulate(self.data.u, self.data.dt, J or self.J, friction, substeps=1, T_d=x[3])[0]

    def residual(self, x, y=None, static=None, J=None) -> np.ndarray:
        """In encoder counts."""
        return ((self.data.y if y is None else y) - self.position(x, static, J)) / self.scale

    def solve(self, x0, y=None):
        s = self.scale
        T_d_max = 0.9 * self.static["T_c"]
        lo = [x0[0] - math.log(20.0), x0[1] - math.log(20.0), -2.0 * s, -T_d_max]
        hi = [x0[0] + math.log(20.0), x0[1] + math.log(20.0), 2.0 * s, T_d_max]
        from scipy.optimize import least_squares  # here: every command line starts 0.45 s sooner

        return least_squares(self.residual, x0, bounds=(lo, hi), method="trf",
                             x_scale=[0.05, 0.05, 0.2 * s, 1e-3 * self.static["T_c"]],
                             diff_step=[1e-4, 1e-4, 1e-4, 1e-3], xtol=1e-10, ftol=1e-10, kwargs={"y": y})


def fit_presliding(data: PreslidingData, static: dict[str, float], static_cov: np.ndarray, J: float,
                   segments, *, block: int = 100, grid_bootstrap: int = 200, seed: int = 0) -> PreslidingFit:
    """Fit sigma_0, sigma_1 (and the offset c, the load T_d) by least squares on the whole record.

    ``static``: the steady-state parameters (:data:`fmus.models.friction.STEADY_STATE`,
    fitted from the sweep); ``static_cov`` their covariance in that order. The fit runs
    in log sigma (both positive), residuals in encoder counts. The standard deviations combine, in quadrature, the block sandwich,
    the static parameters' covariance propagated, and a seeded bootstrap over the
    encoder grid (``grid_bootstrap`` refits, linearized, of the fitted model's position
    quantized with a random sub-count offset: how much the estimates depend on where
    the counts fall, which the residuals alone do not show).
    """
    model = _Model(data, static, J)
    s0, s1 = initial_guess(data, static, J, segments)
    res = model.solve(np.array([math.log(s0), math.log(s1), 0.0, 0.0]))
    jac, r = res.jac, res.fun
    bread = np.linalg.inv(jac.T @ jac)
    scores = [jac[i:i + block].T @ r[i:i + block] for i in range(0, len(r), block)]
    cov_fit = bread @ sum(np.outer(sc, sc) for sc in scores) @ bread     # block sandwich
    r0 = model.residual(res.x)
    sens = []                                                            # d residual / d static
    for name in STEADY_STATE:
        h = 1e-3 * static[name]
        if name == "T_c" and static["T_c"] + h > static["T_s"]:
            h = -h  # keep T_s >= T_c
        sens.append((model.residual(res.x, static={**static, name: static[name] + h}) - r0) / h)
    dx_dstatic = -bread @ jac.T @ np.column_stack(sens)
    dx_dlnJ = -bread @ jac.T @ ((model.residual(res.x, J=J * (1 + 1e-3)) - r0) / 1e-3)
    cov_grid = _grid_bootstrap(model, res.x, jac, grid_bootstrap, seed)
    cov_static = dx_dstatic @ static_cov @ dx_dstatic.T
    cov = cov_fit + cov_static + cov_grid
    sigma = np.exp(res.x[:2])
    y_fit = model.position(res.x)
    values = dict(zip(DYNAMIC, sigma.tolist()))

    def std_of(c):
        return {k: float(sigma[i] * math.sqrt(c[i, i])) for i, k in enumerate(DYNAMIC)}

    return PreslidingFit(
        values, float(res.x[2]), float(res.x[3]), std=std_of(cov), std_fit=std_of(cov_fit),
        std_parts={part: std_of(c) for part, c in (("residuals", cov_fit), ("encoder grid", cov_grid),
                                                   ("static parameters", cov_static))},
        guess=dict(zip(DYNAMIC, (s0, s1))), y_fit=y_fit,
        residual_rms=float(np.sqrt(np.mean((data.y - y_fit) ** 2))),
        sensitivity_J=dict(zip(DYNAMIC, dx_dlnJ[:2].tolist())),
        max_load=max_load(data.u, data.dt, J, {**static, **values}, float(res.x[3])),
        nfev=int(res.nfev))


def _grid_bootstrap(model: _Model, x: np.ndarray, jac: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Covariance of x over the fitted position quantized on ``n`` randomly shifted grids.

    Each realization is refitted by one Gauss-Newton step from x with the Jacobian at
    the solution (the quantization errors are small: the step is the refit to first order).
    """
    if n < 2 or not model.data.resolution:
        return np.zeros((4, 4))
    rng = np.random.default_rng(seed)
    d = model.data.resolution
    clean = model.position(x)
    solve = np.linalg.pinv(jac)                                          # (J^T J)^-1 J^T
    steps = []
    for phase in rng.uniform(-0.5 * d, 0.5 * d, size=n):
        y = d * np.floor((clean + phase) / d + 0.5) - d * math.floor(phase / d + 0.5)
        steps.append(-solve @ ((y - clean) / model.scale))                # delta x = -(J^T J)^-1 J^T r
    return np.cov(np.array(steps).T)


def max_load(u: np.ndarray, dt: float, J: float, f: dict[str, float], T_d: float = 0.0) -> float:
    """The largest sigma_0 |z| / g(v) the model reaches under u (1 is break-away)."""
    _, z, v = simulate(u, dt, J, f, T_d=T_d)
    g = np.fromiter(map(LuGre(LuGreParams(**f)).g, v.tolist()), float, len(v))
    return float(np.max(f["sigma_0"] * np.abs(z) / g))
