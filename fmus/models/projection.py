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

from .errors import InputError, StateError

__all__ = ["ForgettingRls"]


class ForgettingRls:
    """:meth:`update` is one step of the equations above and returns the a-priori
    residual e(n); ``theta`` and ``P`` read as arrays (copies), lambda is ``forgetting``.

    The state is kept in plain Python floats (lists): with m = 3 regressors a step is a
    few dozen multiply-adds, and numpy's per-call cost was most of the time
    (docs/benchmark.md, "Performance", has the figures).
    """

    def __init__(self, n: int, forgetting: float, p0: float, p_max: float | None = None):
        if not 0.0 < forgetting <= 1.0:
            raise InputError(f"RLS forgetting factor {forgetting} must be in (0, 1]")
        self.n = int(n)
        self.forgetting = float(forgetting)
        self.p0 = float(p0)
        self.p_max = float(p_max) if p_max is not None else 1e3 * self.p0
        self.reset()

    def reset(self) -> None:
        n = self.n
        self._theta = [0.0] * n
        self._P = [[self.p0 if i == j else 0.0 for j in range(n)] for i in range(n)]

    @property
    def theta(self) -> np.ndarray:
        """theta(n), a copy (shape (m,))."""
        return np.array(self._theta, dtype=float)

    @property
    def P(self) -> np.ndarray:
        """P(n), a copy (shape (m, m))."""
        return np.array(self._P, dtype=float).reshape(self.n, self.n)

    def update(self, phi, d: float) -> float:
        """One RLS step with regressors phi(n) (m floats) and target d(n); returns the
        a-priori residual."""
        if not math.isfinite(d):
            raise InputError(f"RLS target {d} is not finite")
        phi = phi.tolist() if isinstance(phi, np.ndarray) else [float(x) for x in phi]
        if len(phi) != self.n:
            raise InputError(f"RLS regressor has {len(phi)} values; this fit has {self.n}")
        return self._update3(phi, d) if self.n == 3 else self._update_loops(phi, d)

    def _update_loops(self, phi: list, d: float) -> float:
        """:meth:`update` for any m, after its checks."""
        lam, P, theta, m = self.forgetting, self._P, self._theta, self.n
        e = d                                                       # e(n) = d(n) - theta^T phi(n)
        for t, x in zip(theta, phi):
            e -= t * x
        Pphi = []                                                   # P(n-1) phi(n)
        denom = lam                                                 # lambda + phi^T P phi
        for row, x in zip(P, phi):
            y = 0.0
            for p, f in zip(row, phi):
                y += p * f
            Pphi.append(y)
            denom += x * y
        k = [y / denom for y in Pphi]                               # k(n)
        self._theta = [t + ki * e for t, ki in zip(theta, k)]       # theta(n)
        # (P - k phi^T P) / lambda, with phi^T P = (P phi)^T for the symmetric P
        P = [[(p - ki * y) / lam for p, y in zip(row, Pphi)] for row, ki in zip(P, k)]
        tr = 0.0
        for i in range(m):
            tr += P[i][i]
        if tr > m * self.p_max:                                     # no covariance wind-up
            c = m * self.p_max / tr
            P = [[p * c for p in row] for row in P]
        self._P = P
        return e

    def _update3(self, phi: list, d: float) -> float:
        """:meth:`update` written out for m = 3 (the estimator's three friction regressors):
        the same operations in the same order, so the same bits (tests/test_projection.py
        holds it to the loops), at a third of the time of the loops."""
        lam = self.forgetting
        f0, f1, f2 = phi
        t0, t1, t2 = self._theta
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self._P
        e = d - t0 * f0 - t1 * f1 - t2 * f2
        y0 = 0.0 + a00 * f0 + a01 * f1 + a02 * f2
        y1 = 0.0 + a10 * f0 + a11 * f1 + a12 * f2
        y2 = 0.0 + a20 * f0 + a21 * f1 + a22 * f2
        denom = lam + f0 * y0 + f1 * y1 + f2 * y2
        k0, k1, k2 = y0 / denom, y1 / denom, y2 / denom
        self._theta = [t0 + k0 * e, t1 + k1 * e, t2 + k2 * e]
        P = [[(a00 - k0 * y0) / lam, (a01 - k0 * y1) / lam, (a02 - k0 * y2) / lam],
             [(a10 - k1 * y0) / lam, (a11 - k1 * y1) / lam, (a12 - k1 * y2) / lam],
             [(a20 - k2 * y0) / lam, (a21 - k2 * y1) / lam, (a22 - k2 * y2) / lam]]
        tr = 0.0 + P[0][0] + P[1][1] + P[2][2]
        if tr > 3 * self.p_max:                                     # no covariance wind-up
            c = 3 * self.p_max / tr
            P = [[p * c for p in row] for row in P]
        self._P = P
        return e

    def state(self) -> dict:
        return {"theta": list(self._theta), "P": [list(row) for row in self._P]}

    def load_state(self, state: dict) -> None:
        """Restore a :meth:`state` (theta: m values, P: m rows of m values)."""
        theta = [float(x) for x in state["theta"]]
        P = [[float(x) for x in row] for row in state["P"]]
        if len(theta) != self.n or len(P) != self.n or any(len(row) != self.n for row in P):
            raise StateError(f"saved RLS fit has {len(theta)} parameters and a {len(P)}-row covariance; "
                             f"this one has {self.n} and {self.n} x {self.n}")
        self._theta, self._P = theta, P
