"""T_c, T_s, q_dot_s and sigma_2 from the velocity sweep (the static friction map).

At a constant speed v the LuGre friction settles to (docs/models.md, the plant)

    T_f(v) = g(v) sgn(v) + sigma_2 v,     g(v) = T_c + (T_s - T_c) exp(-(v / q_dot_s)^2)

and, the acceleration averaging to zero over a settled window, the mean torque
delivered equals the mean friction plus whatever else loads the axis. Each hold of the
sweep gives one point: the mean of u_applied over its window, the speed
(q(t_b) - q(t_a)) / (t_b - t_a) from the encoder, and the standard error of the mean
from batch means (the window cut in ``n_batches`` pieces).

The holds come in pairs at +v_k and -v_k over nearly the same stretch of the axis. The
odd part of a pair, (T(+v_k) - T(-v_k)) / 2, is the friction; the even part,
(T(+v_k) + T(-v_k)) / 2, is what does not change sign with the speed (a load, gravity,
an actuator offset, a position ripple averaged over the stretch) and is reported as
T_off (its median). The fit minimizes, over the pairs,

    sum_k rho(((T_odd,k - (T_f(v_k+) - T_f(v_k-)) / 2) / se_k)^2)

with scipy.optimize.least_squares in (T_c, T_s - T_c, q_dot_s, sigma_2), bounds
T_c > 0, T_s - T_c >= 0, q_dot_s within the swept speeds (x0.2 .. x5), sigma_2 >= 0,
and a robust soft-L1 loss (scale 3 standard errors) so that one disturbed pair cannot
pull the fit.

The start comes from the data: T_c and sigma_2 from a line through the highest
speeds, T_s from the lowest, q_dot_s where the drop has fallen to 1/e.

Confidence intervals: a seeded parametric bootstrap (each hold's mean drawn again
from N(fitted, (s se_i)^2), s^2 = max(1, reduced chi-square), and refitted; percentile
95 % intervals, which keep the model's nonlinearity in q_dot_s), and the Jacobian
covariance (s^2 (J^T J)^-1) for comparison.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from fmus.models.friction import STEADY_STATE

from orchestrator.cosim.errors import UsageError

from .acquisition import ExperimentRecord

__all__ = ["HoldPoints", "StaticFit", "hold_points", "fit_static", "static_map", "NAMES"]

NAMES = STEADY_STATE + ("T_off",)  # what the fit gives: T_c, T_s, q_dot_s, sigma_2 and the offset T_off
V_LOW_FACTOR = 0.5   # the lowest speed must be below this share of q_dot_s
V_HIGH_FACTOR = 3.0  # the highest speed must be above this multiple of q_dot_s
FOLLOW = 0.25        # a hold whose speed is off its reference by more than this share did not settle


def static_map(v: np.ndarray, T_c: float, T_s: float, q_dot_s: float, sigma_2: float, T_off: float = 0.0):
    """T_off + g(v) sgn(v) + sigma_2 v, in N.m."""
    v = np.asarray(v, dtype=float)
    return T_off + np.sign(v) * (T_c + (T_s - T_c) * np.exp(-(v / q_dot_s) ** 2)) + sigma_2 * v


@dataclasses.dataclass
class HoldPoints:
    v_ref: np.ndarray   # rad/s
    v: np.ndarray       # rad/s, measured mean speed over the window
    T: np.ndarray       # N.m, mean torque over the window
    se: np.ndarray      # N.m, standard error of T


def hold_points(record: ExperimentRecord, n_batches: int = 10) -> HoldPoints:
    t, out = record.t, []
    for seg in record.plan.holds:
        t_a, t_b = seg.window
        sel = (t > t_a + 1e-9) & (t <= t_b + 1e-9)
        u = record.u_applied[sel]
        ia, ib = int(np.argmin(np.abs(t - t_a))), int(np.argmin(np.abs(t - t_b)))
        v = (record.q[ib] - record.q[ia]) / (t[ib] - t[ia])
        means = [b.mean() for b in np.array_split(u, n_batches)]
        se = float(np.std(means, ddof=1) / math.sqrt(n_batches))
        out.append((seg.v, v, float(u.mean()), se))
    v_ref, v, T, se = (np.array(c) for c in zip(*out))
    floor = max(1e-4 * float(np.max(np.abs(T))), 1e-9)  # a window of one DAC code has se = 0
    return HoldPoints(v_ref, v, T, np.maximum(se, floor))


@dataclasses.dataclass
class StaticFit:
    values: dict[str, float]          # T_c, T_s, q_dot_s, sigma_2; T_off (the even parts' median)
    guess: dict[str, float]
    ci95: dict[str, tuple[float, float]]   # bootstrap percentile intervals
    std_jacobian: dict[str, float]
    std_bootstrap: dict[str, float]
    cov: np.ndarray                   # bootstrap covariance of the parameters of ORDER
    chi2_reduced: float
    residuals: np.ndarray             # (odd part - model) / se, per pair
    bootstrap: int
    seed: int
    pairs: "Pairs"
    drop_std: float                   # bootstrap std of T_s - T_c


def check_motion(points: HoldPoints) -> None:
    bad = np.abs(points.v - points.v_ref) > FOLLOW * np.abs(points.v_ref)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise UsageError(
            f"the axis did not follow the sweep at {points.v_ref[i]:+.3g} rad/s (it moved at {points.v[i]:+.3g} "
            "rad/s over the averaging window): the friction cannot be read there; check the axis, or raise "
            "experiment.loop_bandwidth or experiment.settle_time")


@dataclasses.dataclass
class Pairs:
    """The holds at +v_k and -v_k together: their odd part (T(+v) - T(-v)) / 2 is the
    friction, their even part (T(+v) + T(-v)) / 2 what does not change sign with v."""

    v_pos: np.ndarray
    v_neg: np.ndarray
    T_odd: np.ndarray
    se_odd: np.ndarray
    T_even: np.ndarray

    @property
    def speed(self) -> np.ndarray:
        return 0.5 * (self.v_pos - self.v_neg)


def pairs(points: HoldPoints) -> Pairs:
    pos, neg = points.v_ref > 0, points.v_ref < 0                # the plan's order: +v_k, then -v_k
    return Pairs(points.v[pos], points.v[neg], 0.5 * (points.T[pos] - points.T[neg]),
                 0.5 * np.hypot(points.se[pos], points.se[neg]), 0.5 * (points.T[pos] + points.T[neg]))


def odd_map(p: Pairs, T_c: float, T_s: float, q_dot_s: float, sigma_2: float) -> np.ndarray:
    """The model's odd part at each pair's two measured speeds."""
    return 0.5 * (static_map(p.v_pos, T_c, T_s, q_dot_s, sigma_2) - static_map(p.v_neg, T_c, T_s, q_dot_s, sigma_2))


def initial_guess(p: Pairs) -> dict[str, float]:
    """A start from the data alone (see the module docstring)."""
    speed, T_abs = p.speed, p.T_odd
    top = np.argsort(speed)[-3:]
    slope, intercept = np.polyfit(speed[top], T_abs[top], 1)
    sigma_2 = max(float(slope), 0.0)
    T_c = float(intercept) if intercept > 0 else float(T_abs.min())
    low = int(np.argmin(speed))
    T_s = max(float(T_abs[low] - sigma_2 * speed[low]), T_c * 1.001)
    drop = (T_abs - T_c - sigma_2 * speed) / (T_s - T_c)         # exp(-(v/q_dot_s)^2): 1 -> 0
    order = np.argsort(speed)
    below = np.nonzero(drop[order] < math.exp(-1.0))[0]
    if below.size and below[0] > 0:
        i = below[0]
        v0, v1, d0, d1 = speed[order][i - 1], speed[order][i], drop[order][i - 1], drop[order][i]
        w = (d0 - math.exp(-1.0)) / (d0 - d1) if d0 != d1 else 0.5
        q_dot_s = math.exp((1 - w) * math.log(v0) + w * math.log(v1))
    else:
        q_dot_s = math.sqrt(speed.min() * speed.max())
    return {"T_c": T_c, "T_s": T_s, "q_dot_s": q_dot_s, "sigma_2": sigma_2}


def _solve(p: Pairs, T_odd, x0, lo, hi):
    def residual(x):
        T_c, dT, q_dot_s, sigma_2 = x
        return (T_odd - odd_map(p, T_c, T_c + dT, q_dot_s, sigma_2)) / p.se_odd

    from scipy.optimize import least_squares  # here: every command line starts 0.45 s sooner

    return least_squares(residual, x0, bounds=(lo, hi), method="trf", loss="soft_l1", f_scale=3.0,
                         x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12)


def _values(x) -> dict[str, float]:
    """The fit's variables x = (T_c, T_s - T_c, q_dot_s, sigma_2) as the parameters, in that order."""
    T_c, dT, q_dot_s, sigma_2 = (float(a) for a in x)
    return {"T_c": T_c, "T_s": T_c + dT, "q_dot_s": q_dot_s, "sigma_2": sigma_2}


ORDER = tuple(_values((1.0, 0.0, 1.0, 0.0)))  # the parameters in the fit's order (those of STEADY_STATE)


def fit_static(points: HoldPoints, seed: int = 0, bootstrap: int = 200) -> StaticFit:
    """The fit, its bootstrap and its checks (UsageError when the sweep cannot tell)."""
    check_motion(points)
    p = pairs(points)
    guess = initial_guess(p)
    speed = p.speed
    x0 = [guess["T_c"], guess["T_s"] - guess["T_c"], guess["q_dot_s"], guess["sigma_2"]]
    lo, hi = [1e-9, 0.0, 0.2 * speed.min(), 0.0], [np.inf, np.inf, 5.0 * speed.max(), np.inf]
    x0 = np.clip(x0, np.array(lo) + 1e-12, np.array(hi) - 1e-12)
    res = _solve(p, p.T_odd, x0, lo, hi)
    m, n = len(speed), len(x0)
    chi2 = float(np.sum(((p.T_odd - odd_map(p, **_values(res.x))) / p.se_odd) ** 2) / max(m - n, 1))
    to_values = np.eye(n)
    to_values[1, 0] = 1.0                                          # T_s = T_c + dT
    cov_v = to_values @ np.linalg.pinv(res.jac.T @ res.jac) @ to_values.T * max(chi2, 1.0)
    fitted = odd_map(p, **_values(res.x))
    rng = np.random.default_rng(seed)
    spread = p.se_odd * math.sqrt(max(chi2, 1.0))
    samples = np.array([list(_values(_solve(p, fitted + spread * rng.standard_normal(m), res.x, lo, hi).x).values())
                        for _ in range(bootstrap)])                # parametric bootstrap
    values = _values(res.x)
    values["T_off"] = float(np.median(p.T_even))
    fit = StaticFit(
        values=values, guess=guess,
        ci95={k: (float(np.percentile(samples[:, i], 2.5)), float(np.percentile(samples[:, i], 97.5)))
              for i, k in enumerate(ORDER)},
        std_jacobian={k: float(math.sqrt(cov_v[i, i])) for i, k in enumerate(ORDER)},
        std_bootstrap={k: float(np.std(samples[:, i], ddof=1)) for i, k in enumerate(ORDER)},
        cov=np.cov(samples.T), chi2_reduced=chi2, residuals=(p.T_odd - fitted) / p.se_odd,
        bootstrap=bootstrap, seed=seed, pairs=p,
        drop_std=float(np.std(samples[:, 1] - samples[:, 0], ddof=1)))
    check_excitation(fit, speed)
    return fit


def check_excitation(fit: StaticFit, speed: np.ndarray) -> None:
    """The sweep must straddle the Stribeck velocity and show the drop from T_s to T_c."""
    v = fit.values
    drop = v["T_s"] - v["T_c"]
    if drop < 3.0 * fit.drop_std:
        raise UsageError(
            f"the sweep shows no Stribeck drop it can resolve (T_s - T_c = {drop:.3g} +- {fit.drop_std:.2g} N.m, "
            f"lowest speed {speed.min():.3g} rad/s): T_s and q_dot_s are not determined; lower experiment.v_min "
            "(the sweep must start well below the Stribeck velocity)")
    if speed.min() > V_LOW_FACTOR * v["q_dot_s"]:
        raise UsageError(
            f"the sweep's lowest speed {speed.min():.3g} rad/s is not well below the Stribeck velocity (fitted "
            f"{v['q_dot_s']:.3g} rad/s): T_s and q_dot_s would be extrapolated, not measured; lower "
            f"experiment.v_min to at most {0.5 * V_LOW_FACTOR * v['q_dot_s']:.2g} rad/s")
    if speed.max() < V_HIGH_FACTOR * v["q_dot_s"]:
        raise UsageError(
            f"the sweep's top speed {speed.max():.3g} rad/s is not well above the Stribeck velocity (fitted "
            f"{v['q_dot_s']:.3g} rad/s): T_c cannot be told from T_s; raise experiment.v_max to at least "
            f"{V_HIGH_FACTOR * v['q_dot_s']:.3g} rad/s (and experiment.v_limit, experiment.q_limit with it)")
