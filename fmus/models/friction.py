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
"""
from __future__ import annotations

import dataclasses
import math

from .errors import ParameterError
from .params import Params, param

__all__ = [
    "LuGreParams",
    "phi1",
    "phi2",
    "stribeck",
    "bristle_rate",
    "z_step",
    "friction_torque",
    "steady_state_friction",
]


@dataclasses.dataclass(frozen=True)
class LuGreParams(Params):
    """LuGre friction parameters (paper Table 1; sigma_2 is ours, the paper gives none)."""

    T_c: float = param(0.088, "N.m", "Coulomb friction torque", gt=0.0)
    T_s: float = param(0.11, "N.m", "static (break-away) friction torque", gt=0.0)
    q_dot_s: float = param(0.056, "rad/s", "Stribeck velocity", gt=0.0)
    sigma_0: float = param(86.4, "N.m/rad", "bristle stiffness", gt=0.0)
    sigma_1: float = param(4.7, "N.m.s/rad", "bristle damping", ge=0.0)
    sigma_2: float = param(0.01, "N.m.s/rad", "viscous friction (not in the paper: our value)", ge=0.0)

    def _check_relations(self) -> None:
        if self.T_s < self.T_c:
            raise ParameterError(
                f"LuGreParams.T_s = {self.T_s:g} N.m is below T_c = {self.T_c:g} N.m; "
                "the static friction torque must be at least the Coulomb torque"
            )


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


def stribeck(v: float, T_c: float, T_s: float, q_dot_s: float) -> float:
    """g(v) = T_c + (T_s - T_c) exp(-(v / q_dot_s)^2), in N.m."""
    r = v / q_dot_s
    return T_c + (T_s - T_c) * math.exp(-r * r)


def bristle_rate(v: float, p: LuGreParams) -> float:
    """a(v) = sigma_0 |v| / g(v), the bristle state's decay rate in 1/s."""
    return p.sigma_0 * abs(v) / stribeck(v, p.T_c, p.T_s, p.q_dot_s)


def z_step(z: float, v: float, h: float, p: LuGreParams) -> tuple[float, float]:
    """Advance the bristle state exactly over h seconds at frozen velocity v.

    Returns ``(z_new, z_mean)``: the state after the step and its mean over the step.
    """
    a = bristle_rate(v, p)
    d = (v - a * z) * h  # z' at the start, times h
    x = a * h
    return z + d * phi1(x), z + d * phi2(x)


def friction_torque(z: float, v: float, p: LuGreParams) -> float:
    """T_f = sigma_0 z + sigma_1 z' + sigma_2 v with z' = v - a(v) z, in N.m."""
    z_dot = v - bristle_rate(v, p) * z
    return p.sigma_0 * z + p.sigma_1 * z_dot + p.sigma_2 * v


def steady_state_friction(v: float, p: LuGreParams) -> float:
    """The friction at constant velocity: g(v) sgn(v) + sigma_2 v, in N.m."""
    return math.copysign(stribeck(v, p.T_c, p.T_s, p.q_dot_s), v) * (v != 0.0) + p.sigma_2 * v
