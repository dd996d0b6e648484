"""Recursive least squares with exponential forgetting, used to take the friction
regressors out of the network's training target.

For a scalar target d(n) and a regressor vector phi(n) (m values), with forgetting
factor lambda in (0, 1]:

    e(n)     = d(n) - theta(n-1)^T phi(n)                     a-priori residual
    k(n)     = P(n-1) phi(n) / (lambda + phi(n)^T P(n-1) phi(n))
    theta(n) = theta(n-1) + k(n) e(n)
    P(n)     = (P(n-1) - k(n) phi(n)^T P(n-1)) / lambda

theta(n) minimizes sum_k lambda^(n-k) (d(k) - theta^T phi(k))^2 + (theta regularized by
P(0) = p0 I, forgotten at the same rate), so e(n) is the part of d(n) that no fixed
combination of the regressors over the last ~1 / (1 - lambda) samples explains. The
downdate is written with the symmetric product k (P phi)^T, and P is kept below
p_max I (a forgetting RLS whose regressors stop moving lets P grow as lambda^-n: the
"wind-up" of covariance; the clamp on its trace bounds it).
"""
from __future__ import annotations

import math

import numpy as np

from .errors import InputError

__all__ = ["ForgettingRls"]


class ForgettingRls:
    """theta, P and lambda as public attributes; :meth:`update` is one step of the
    equations above and returns the a-priori residual e(n)."""

    def __init__(self, n: int, forgetting: float, p0: float, p_max: float | None = None):
        if not 0.0 < forgetting <= 1.0:
            raise InputError(f"RLS forgetting factor {forgetting} must be in (0, 1]")
        self.n = int(n)
        self.forgetting = float(forgetting)
        self.p0 = float(p0)
        self.p_max = float(p_max) if p_max is not None else 1e3 * self.p0
        self.reset()

    def reset(self) -> None:
        self.theta = np.zeros(self.n)
        self.P = np.eye(self.n) * self.p0

    def residual(self, phi: np.ndarray, d: float) -> float:
        """e = d - theta^T phi with the current theta (no state change)."""
        return d - float(self.theta @ phi)

    def update(self, phi: np.ndarray, d: float) -> float:
        """One RLS step with regressors phi(n) and target d(n); returns the a-priori residual."""
        if not math.isfinite(d):
            raise InputError(f"RLS target {d} is not finite")
        e = self.residual(phi, d)                         # e(n) = d(n) - theta^T phi(n)
        Pphi = self.P @ phi
        denom = self.forgetting + float(phi @ Pphi)
        k = Pphi / denom                                  # k(n)
        self.theta += k * e                               # theta(n)
        self.P -= np.outer(k, Pphi)                       # P - k phi^T P (symmetric: k is P phi / denom)
        self.P /= self.forgetting                         # / lambda
        tr = float(np.trace(self.P))
        if tr > self.n * self.p_max:                      # no covariance wind-up
            self.P *= self.n * self.p_max / tr
        return e

    def state(self) -> dict:
        return {"theta": self.theta.tolist(), "P": self.P.tolist()}

    def load_state(self, state: dict) -> None:
        self.theta = np.array(state["theta"], dtype=float).reshape(self.n)
        self.P = np.array(state["P"], dtype=float).reshape(self.n, self.n)
