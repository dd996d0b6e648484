"""On-line least squares of the friction parameters, for the composite adaptation.

The controller's friction compensation is linear in the parameters its adaptive laws
estimate, alpha = (alpha_0, alpha_3, alpha_4) = (sigma_0, sigma_0 sigma_1, sigma_1 +
sigma_2), along w = (z, -h z, q') (h = |q'| / g(q') of the nominal model). The torque
balance J q'' = u - T_f - T_d seen through a low-pass Q(s) = (omega / (s + omega))^3
and a high-pass H(s) = s / (s + omega_l) makes that a linear regression with measured
regressors:

    tau = H Q [u] - J H Q [s^2 q] = alpha^T H Q [w] + beta^T H Q [p] + e

with z replaced by a model bristle state z_m (the nominal LuGre model driven by the
measured motion: in the matched case z_m -> z, the error decays at the rate sigma_0 h),
p = (q / q_ref, (q / q_ref)^3) a position-dependent disturbance (nuisance, beta not
used) and e what no such term explains (what H removes: a constant or a slowly
varying load, a drift). The identifier accumulates the information of that
regression with forgetting factor lambda = exp(-T / memory):

    R(n) = lambda R(n-1) + T phi(n) phi(n)^T        phi = (H Q[w], H Q[p])
    b(n) = lambda b(n-1) + T phi(n) tau(n)

and eliminates beta (the Schur complement over the nuisance block), leaving the normal
equations of alpha alone, R_a alpha = b_a (R_a is positive semi-definite; in the
matched noise-free case b_a = R_a alpha exactly, whatever the excitation).

Why each piece:

- *the velocity*. z_m is driven by the velocity, and the plant's velocity observer
  errs systematically at low speed (+15 % of |q'| around 0.01 rad/s on R1, where the
  friction reverses), which biases the presliding terms (alpha_3 and alpha_4 were
  fitted 40 % low on R1). The identifier does not need its data at once: it runs
  ``half_window`` samples behind and takes the velocity as the least-squares slope of
  the 2 N positions centred on each step (no lag, quantization averaged). Then every
  regressor and the torque are the values over the same step [t_c, t_c + T].
- *p*. On a periodic reference the presliding terms are excited only at the two turning
  points, where a position-dependent torque (a ripple 0.02 sin(4 q)) takes opposite
  values: any odd function of q correlates with the bristle velocity there and is
  fitted as damping (S4 on R3: alpha_3 at 0.52 of the truth). An odd cubic in q
  absorbs it (S4 on R3: within 0.3 %).
- *H*. A load step (S4) or a drift is not a constant over the memory; after H it is a
  transient of 1 / omega_l.

:meth:`composite_rates` is the composite term of the adaptive laws (see the
controller): -kappa (R_a + epsilon Gamma^-1)^-1 (R_a alpha_hat - b_a), the
prediction error of alpha_hat over the memory, weighted so that every direction the
data excites is approached at the rate kappa and the others are left to the tracking
laws.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import operator

from .dob import BinomialLowPass
from .errors import StateError
from .friction import LuGre, LuGreParams, phi1, phi2
from .params import Params, param

__all__ = ["IdentifierParams", "FrictionIdentifier", "solve_spd", "smallest_eigenvalue"]

N_ALPHA = 3       # alpha_0, alpha_3, alpha_4
N_NUISANCE = 2    # q / q_ref, (q / q_ref)^3
_CHANNELS = 2 + N_ALPHA + N_NUISANCE  # u, q, then the regressors


@dataclasses.dataclass(frozen=True)
class IdentifierParams(Params):
    """Settings of the on-line least squares behind the composite adaptation."""

    memory: float = param(20.0, "s", "forgetting time constant of the least-squares information", gt=0.0)
    omega: float = param(20.0, "rad/s", "cutoff of the low-pass Q(s) (order 3) on the torque balance", gt=0.0,
                         le=1e4)
    highpass: float = param(0.5, "rad/s", "corner omega_l of the high-pass s/(s + omega_l) on every channel",
                            gt=0.0)
    half_window: int = param(25, "1", "samples on each side of the centred velocity (the data's delay)",
                             ge=1, le=1000, integer=True)
    q_ref: float = param(0.1, "rad", "position scale of the nuisance regressors q/q_ref, (q/q_ref)^3", gt=0.0)
    delay: float = param(2.0, "s", "no data before this time (start-up transient)", ge=0.0)
    rate: float = param(1.0, "1/s", "composite rate kappa: the excited directions approach the fit at it",
                        ge=0.0, le=100.0, tunable=True)
    engage: float = param(0.05, "1", "the composite term engages when the fit is this far from alpha_hat "
                          "(Euclidean, relative to the nominal alphas)", ge=0.0)
    release: float = param(0.005, "1", "and releases when it is this close", ge=0.0)
    min_information: float = param(1e-4, "N2.m2.s3/rad2", "and acts only while the information of the fit in its "
                                   "weakest direction (the smallest eigenvalue of Gamma^1/2 R_a Gamma^1/2) is "
                                   "at least this", gt=0.0)
    epsilon: float = param(0.02, "N2.m2.s3/rad2", "prior weight: the composite term acts on directions whose "
                           "information (scaled by Gamma) exceeds epsilon", gt=0.0)


def solve_spd(A: list[list[float]], b: list[float]) -> list[float]:
    """x = A^-1 b for a symmetric positive definite 3 x 3 A (Cholesky, unrolled, plain floats)."""
    l00 = math.sqrt(A[0][0])
    l10 = A[1][0] / l00
    l20 = A[2][0] / l00
    l11 = math.sqrt(A[1][1] - l10 * l10)
    l21 = (A[2][1] - l20 * l10) / l11
    l22 = math.sqrt(A[2][2] - l20 * l20 - l21 * l21)
    y0 = b[0] / l00                                  # L y = b
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22                                    # L^T x = y
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return [x0, x1, x2]


def smallest_eigenvalue(A: list[list[float]]) -> float:
    """The smallest eigenvalue of a symmetric 3 x 3 matrix (closed form, plain floats)."""
    p1 = A[0][1] ** 2 + A[0][2] ** 2 + A[1][2] ** 2
    q = (A[0][0] + A[1][1] + A[2][2]) / 3.0
    p2 = (A[0][0] - q) ** 2 + (A[1][1] - q) ** 2 + (A[2][2] - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:
        return q
    p = math.sqrt(p2 / 6.0)
    B = [[(A[i][j] - (q if i == j else 0.0)) / p for j in range(3)] for i in range(3)]
    det = (B[0][0] * (B[1][1] * B[2][2] - B[1][2] * B[2][1]) - B[0][1] * (B[1][0] * B[2][2] - B[1][2] * B[2][0])
           + B[0][2] * (B[1][0] * B[2][1] - B[1][1] * B[2][0]))
    phi = math.acos(min(1.0, max(-1.0, det / 2.0))) / 3.0
    return q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)


class FrictionIdentifier:
    """The regression above, one sample per :meth:`update`; ``R`` and ``b`` are public.

    ``nominal`` is the LuGre model of z_m and h, ``J`` the inertia of the torque
    balance, ``T`` the sample time expected (the centred velocity assumes the samples
    evenly spaced: a constant step).
    """

    def __init__(self, params: IdentifierParams, nominal: LuGreParams, J: float, T: float = 1e-3):
        self.params = params
        self.model = LuGre(nominal)
        self.J = float(J)
        N = params.half_window
        k = [i - N + 0.5 for i in range(2 * N)]
        norm = sum(x * x for x in k)
        self._slope = [x / norm for x in k]  # v(t_c + T/2) = sum slope_i q_i / T
        self.filter = BinomialLowPass(params.omega, 3, _CHANNELS, T)
        self.reset()

    def reset(self) -> None:
        n = N_ALPHA + N_NUISANCE
        self.z_m = 0.0
        self.R = [[0.0] * n for _ in range(n)]
        self.b = [0.0] * n
        self.started = False
        self.engaged = False
        self.excitation = 0.0
        self._low = None  # the high-pass's low-pass states (tau, then phi)
        self._q = collections.deque(maxlen=2 * self.params.half_window)
        self._u = collections.deque(maxlen=self.params.half_window + 1)

    def update(self, t: float, u: float, q: float, T: float) -> None:
        """Take the sample at t: u (N.m, held over the step T to the next sample) and q (rad).

        The regression runs ``half_window`` samples behind: the step [t_c, t_c + T]
        with t_c = t - N T enters once the positions up to t are known.
        """
        N = self.params.half_window
        self._q.append(q)
        self._u.append(u)
        if len(self._q) < 2 * N:
            return
        v = math.fsum(map(operator.mul, self._slope, self._q)) / T   # centred slope: q' over the step
        q_c, u_c = self._q[N - 1], self._u[0]
        h = self.model.h(v)
        a = self.model.sigma_0 * h                               # the model's bristle rate
        x = a * T
        d = (v - a * self.z_m) * T
        z_mean = self.z_m + d * phi2(x)                          # mean of z_m over the step
        s = q_c / self.params.q_ref
        w = (u_c, q_c, z_mean, -h * z_mean, v, s, s * s * s)
        if not self.started:
            self.filter.reset((0.0,) + w[1:])  # at rest: no torque yet
            self.started = True
        if t - N * T >= self.params.delay:
            self._accumulate(T)
        self.filter.update(w, T)
        self.z_m += d * phi1(x)                                  # z_m(t_c + T)

    def _accumulate(self, T: float) -> None:
        """One term of R and b from the filtered channels at the current sample."""
        f, p = self.filter, self.params
        X = f.x
        raw = [X.item(-1, 0) - self.J * f.second_derivative_of(1)] + [X.item(-1, 2 + i) for i in range(_CHANNELS - 2)]
        if self._low is None:
            self._low = list(raw)
        k = -math.expm1(-p.highpass * T)
        hp = [r - lo for r, lo in zip(raw, self._low)]              # H = s/(s + omega_l) = 1 - low-pass
        self._low = [lo + k * (r - lo) for r, lo in zip(raw, self._low)]
        tau, phi = hp[0], hp[1:]
        lam = math.exp(-T / p.memory)
        R, b = self.R, self.b
        for i, pi in enumerate(phi):
            Tpi = T * pi
            row = R[i]
            for j in range(i, len(phi)):
                row[j] = lam * row[j] + Tpi * phi[j]         # R = lambda R + T phi phi^T (upper half)
                R[j][i] = row[j]
            b[i] = lam * b[i] + Tpi * tau                   # b = lambda b + T phi tau

    def normal_equations(self) -> tuple[list[list[float]], list[float]]:
        """(R_a, b_a): the normal equations of alpha with the nuisance eliminated,
        R_a = R_aa - R_an R_nn^-1 R_na, b_a = b_a - R_an R_nn^-1 b_n (R_nn with a ridge
        of 1e-9 of its trace, so that it is invertible from the first sample)."""
        R, b = self.R, self.b
        ridge = 1e-9 * (R[3][3] + R[4][4])
        if ridge <= 0.0:  # no data yet
            return [[0.0] * 3 for _ in range(3)], [0.0] * 3
        p, q, r = R[3][3] + ridge, R[3][4], R[4][4] + ridge
        det = p * r - q * q
        K = [((r * R[3][i] - q * R[4][i]) / det, (p * R[4][i] - q * R[3][i]) / det) for i in range(3)]  # R_nn^-1 R_n,i
        Ra = [[R[i][j] - R[i][3] * K[j][0] - R[i][4] * K[j][1] for j in range(3)] for i in range(3)]
        ba = [b[i] - K[i][0] * b[3] - K[i][1] * b[4] for i in range(3)]
        return Ra, ba

    def correction(self, alpha, gamma) -> list[float]:
        """(R_a + epsilon Gamma^-1)^-1 (b_a - R_a alpha): from alpha to the fit, in the
        directions the data excites (per alpha; gamma: the tracking laws' gains). Keeps
        ``excitation``, the smallest eigenvalue of Gamma^1/2 R_a Gamma^1/2 over min_information."""
        Ra, ba = self.normal_equations()
        eps = self.params.epsilon
        g = [math.sqrt(x) for x in gamma]
        weakest = smallest_eigenvalue([[g[i] * Ra[i][j] * g[j] for j in range(3)] for i in range(3)])
        self.excitation = weakest / self.params.min_information
        e = [ba[i] - Ra[i][0] * alpha[0] - Ra[i][1] * alpha[1] - Ra[i][2] * alpha[2] for i in range(3)]  # -pred. error
        for i in range(3):
            Ra[i][i] += eps / gamma[i]
        return solve_spd(Ra, e)

    def composite_rates(self, alpha, gamma, scale) -> tuple[list[float], list[float]]:
        """The composite term (kappa times :meth:`correction` while engaged, else 0) and the correction."""
        x = self.correction(alpha, gamma)
        r = math.sqrt(sum((xi / si) ** 2 for xi, si in zip(x, scale)))
        p = self.params
        if self.excitation < 1.0 or r < p.release:
            self.engaged = False
        elif r > p.engage:
            self.engaged = True
        k = p.rate if self.engaged else 0.0
        return [k * xi for xi in x], x

    def fit(self, alpha, gamma) -> list[float]:
        """The fit the composite term pulls alpha toward (alpha + :meth:`correction`)."""
        return [a + x for a, x in zip(alpha, self.correction(alpha, gamma))]

    def state(self) -> dict:
        return {"z_m": self.z_m, "R": [list(r) for r in self.R], "b": list(self.b), "started": self.started,
                "engaged": self.engaged, "excitation": self.excitation, "low": None if self._low is None else list(self._low), "q": list(self._q), "u": list(self._u),
                "filter": self.filter.state()}

    def load_state(self, state: dict) -> None:
        n = N_ALPHA + N_NUISANCE
        if len(state["b"]) != n:
            raise StateError(f"saved identifier has {len(state['b'])} regressors; this one has {n}")
        self.z_m = float(state["z_m"])
        self.R = [[float(x) for x in row] for row in state["R"]]
        self.b = [float(x) for x in state["b"]]
        self.started = bool(state["started"])
        self.engaged = bool(state["engaged"])
        self.excitation = float(state["excitation"])
        self._low = None if state["low"] is None else [float(x) for x in state["low"]]
        self._q.clear()
        self._q.extend(float(x) for x in state["q"])
        self._u.clear()
        self._u.extend(float(x) for x in state["u"])
        self.filter.load_state(state["filter"])
