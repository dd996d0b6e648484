"""LuGre friction: the bristle model of Canudas de Wit et al. (paper eqs. 1-4).

    z'  = v - sigma_0 h(v) z,        h(v) = |v| / g(v)
    g(v) = T_c + (T_s - T_c) exp(-(v / q_dot_s)^2)
    T_f = sigma_0 z + sigma_1 z' + sigma_2 v

The bristle equation is stiff at speed (rate a = sigma_0 |v| / g(v), about 1000 1/s
at 1 rad/s), so it is never stepped with forward Euler here: with the velocity
frozen over a step of length h it is linear in z and has the exact solution

    z(h) = z + (v - a z) h phi1(a h),          phi1(x) = (1 - e^-x) / x

and the mean of z over the step is z + (v - a z) h phi2(a h), with
phi2(x) = (x - 1 + e^-x) / x^2. Both forms stay finite at v = 0 (a = 0), and z(h)
lies between z and the steady state z_ss = g(v) sgn(v) / sigma_0, which is what
keeps |z| <= T_s / sigma_0.

:class:`LuGre` is the law for one parameter set; the plant integrates with it, the
controller's h(v) and the oracle use it too, so the closed-form tests check the code
that runs.
"""
from __future__ import annotations

import dataclasses
import math

from .paper import Q_DOT_S, SIGMA_0, SIGMA_1, SIGMA_2, T_C, T_S
from .errors import ParameterError
from .params import Params, param

__all__ = ["LuGreParams", "LuGre", "phi1", "phi2", "STEADY_STATE", "DYNAMIC"]


@dataclasses.dataclass(frozen=True)
class LuGreParams(Params):
    """LuGre friction parameters (paper Table 1; sigma_2 is ours, the paper gives none)."""

    T_c: float = param(T_C, "N.m", "Coulomb friction torque", gt=0.0)
    T_s: float = param(T_S, "N.m", "static (break-away) friction torque", gt=0.0)
    q_dot_s: float = param(Q_DOT_S, "rad/s", "Stribeck velocity", gt=0.0)
    sigma_0: float = param(SIGMA_0, "N.m/rad", "bristle stiffness", gt=0.0)
    sigma_1: float = param(SIGMA_1, "N.m.s/rad", "bristle damping", ge=0.0)
    sigma_2: float = param(SIGMA_2, "N.m.s/rad", "viscous friction (not in the paper: our value)", ge=0.0)

    def _check_relations(self) -> None:
        if self.T_s < self.T_c:
            raise ParameterError(
                f"LuGreParams.T_s = {self.T_s:g} N.m is below T_c = {self.T_c:g} N.m; "
                "the static friction torque must be at least the Coulomb torque"
            )

    def scaled(self, **factors: float) -> "LuGreParams":
        """The parameters with some of them multiplied, e.g. ``scaled(T_c=1.3)``."""
        return dataclasses.replace(self, **{k: getattr(self, k) * f for k, f in factors.items()})


#: the parameters of the steady-state map g(v) sgn(v) + sigma_2 v (a velocity sweep shows them) ...
STEADY_STATE = ("T_c", "T_s", "q_dot_s", "sigma_2")
#: ... and those that only the bristle dynamics show (pre-sliding)
DYNAMIC = tuple(name for name in LuGreParams.flat_params() if name not in STEADY_STATE)


def phi1(x: float) -> float:
    """(1 - exp(-x)) / x, accurate for all x >= 0 (1 at x = 0)."""
    if x < 1e-4:
        return 1.0 - x * (0.5 - x / 6.0)
    return -math.expm1(-x) / x


def phi2(x: float) -> float:
    """(x - 1 + exp(-x)) / x^2, accurate for all x >= 0 (1/2 at x = 0)."""
    if x < 1e-2:
        return 0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0 - x / 720.0)))
    return (x + math.expm1(-x)) / (x * x)


class LuGre:
    """The LuGre law for one parameter set (its constants unpacked for the hot loop).

    :meth:`z_step` and :meth:`torque` are what the plant calls ten times per
    millisecond: they evaluate g(v) inline (the same expression as :meth:`g`) rather
    than through further calls.
    """

    __slots__ = ("params", "T_c", "T_s", "q_dot_s", "sigma_0", "sigma_1", "sigma_2", "_dT")

    def __init__(self, params: LuGreParams = LuGreParams()):
        self.params = params
        self.T_c, self.T_s, self.q_dot_s = params.T_c, params.T_s, params.q_dot_s
        self.sigma_0, self.sigma_1, self.sigma_2 = params.sigma_0, params.sigma_1, params.sigma_2
        self._dT = params.T_s - params.T_c

    def g(self, v: float) -> float:
        """The Stribeck curve g(v) = T_c + (T_s - T_c) exp(-(v / q_dot_s)^2), in N.m."""
        r = v / self.q_dot_s
        return self.T_c + self._dT * math.exp(-r * r)

    def h(self, v: float) -> float:
        """h(v) = |v| / g(v), in 1/(N.m) * rad/s (paper eq. 3)."""
        return abs(v) / self.g(v)

    def rate(self, v: float) -> float:
        """a(v) = sigma_0 |v| / g(v), the bristle state's decay rate in 1/s."""
        return self.sigma_0 * abs(v) / self.g(v)

    def z_step(self, z: float, v: float, h: float) -> tuple[float, float]:
        """Advance the bristle state exactly over h seconds at frozen velocity v.

        Returns ``(z_new, z_mean)``: the state after the step and its mean over the step,
        z + (v - a z) h phi1(a h) and z + (v - a z) h phi2(a h).
        """
        r = v / self.q_dot_s
        a = self.sigma_0 * abs(v) / (self.T_c + self._dT * math.exp(-r * r))  # rate(v)
        d = (v - a * z) * h  # z' at the start, times h
        x = a * h
        if x < 1e-2:  # the series of phi1 (below 1e-4) and phi2, as in phi1() and phi2()
            p1 = 1.0 - x * (0.5 - x / 6.0) if x < 1e-4 else -math.expm1(-x) / x
            p2 = 0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0 - x / 720.0)))
        else:
            em = math.expm1(-x)
            p1, p2 = -em / x, (x + em) / (x * x)
        return z + d * p1, z + d * p2

    def torque(self, z: float, v: float) -> float:
        """T_f = sigma_0 z + sigma_1 z' + sigma_2 v with z' = v - a(v) z, in N.m."""
        r = v / self.q_dot_s
        a = self.sigma_0 * abs(v) / (self.T_c + self._dT * math.exp(-r * r))  # rate(v)
        return self.sigma_0 * z + self.sigma_1 * (v - a * z) + self.sigma_2 * v

    def steady_state(self, v: float) -> float:
        """The friction at constant velocity: g(v) sgn(v) + sigma_2 v, in N.m."""
        return math.copysign(self.g(v), v) * (v != 0.0) + self.sigma_2 * v
