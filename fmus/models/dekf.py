"""Decoupled extended Kalman filter for training network weights (paper eqs. 19-24).

Puskorius and Feldkamp's DEKF treats the weights as the state of a random walk
observed through the network, and keeps a covariance only inside each group of
weights (node-decoupled: one group per neuron's incoming weights). With one output
(p = 1) and, for group k, C_k = dy/dw_k (a 1 x W_k row), at every sample n:

    Gamma(n)   = [sum_k C_k K_k C_k^T + R(n)]^-1               (19)  a scalar here
    G_k(n)     = K_k C_k^T Gamma(n)                              (20)  W_k x 1
    phi(n)     = d(n) - y(n)                                     (21)  the innovation
    w_k       += G_k phi(n)                                      (22)
    K_k        = K_k - G_k C_k K_k + Q_k(n)                      (23)

with K_k(1, 0) = I / epsilon and Q_k(n) = q(n) I. (Eq. 24 of the paper, the
linearized prediction C w, is not needed: the innovation uses the network's actual
output y(n), as in every EKF.) One group holding all weights is the global EKF.

Annealing (optional): R and Q may start above their nominal values r and q and
decay geometrically to them, one factor per update,

    R(1) = R_anneal r,   R(n+1) = max(r, R_decay R(n)),
    Q(1) = Q_anneal q,   Q(n+1) = max(q, Q_decay Q(n)),

so r and q are always the long-run values and R_anneal = Q_anneal = 1 turns
annealing off. A large early R makes the first updates cautious (K is still
I/epsilon); a large early Q speeds up the first learning. Q never falls below q,
which keeps the filter able to follow a slowly drifting target (and is the floor
below). The defaults anneal Q only (Q_anneal = 10, down to q within about 2300
updates, 2.3 s at 1 kHz): in our tests an annealed R slowed early learning.

Keeping K_k symmetric positive definite. With u_k = K_k C_k^T, eq. 23 is the
rank-one downdate K_k - Gamma u_k u_k^T (since C_k K_k = u_k^T for a symmetric K_k).
It is evaluated as the outer product of v_k = sqrt(Gamma) u_k with itself; floating
point multiplication commutes, so entries (i, j) and (j, i) receive bit-identical
updates and K_k stays *exactly* symmetric with no symmetrization step. In exact
arithmetic the downdate keeps K_k positive definite (by Cauchy-Schwarz, x^T K_k x
keeps at least the fraction R / (sum_k C_k K_k C_k^T + R) of its value), but with a
small R an eigenvalue can shrink to about R / |C_k|^2, within reach of rounding,
whose error is of order 1e-16 ||K_k||. The + Q_k term then lifts every eigenvalue by
Q(n) >= q. That is the floor: DekfParams requires q >= 1e-12 / epsilon (1e-12 times
the initial covariance), so the floor stays thousands of times above the rounding
and lambda_min(K_k) > 0 after every update (tests/test_rnn_dekf.py checks this over
10^5 updates, also with a tiny R that drives K_k toward singularity). We chose this
over the Joseph form, whose product form costs two W_k x W_k matrix products per
group per sample, and over symmetrizing (K + K^T) / 2, which is not needed when the
update is symmetric by construction.

Implementation: the groups' K_k live in one zero-padded stack of shape
(g, W_max, W_max), so each equation is one numpy call over all groups; the padding
rows and columns stay exactly zero because the padded entries of C are zero.
:attr:`DecoupledEKF.K` holds per-group views (W_k x W_k) of that stack.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from .errors import InputError, ParameterError, StateError
from .params import Params, param

__all__ = ["DekfParams", "DecoupledEKF"]

_matmul, _mul, _sub, _add = np.matmul, np.multiply, np.subtract, np.add


@dataclasses.dataclass(frozen=True)
class DekfParams(Params):
    """Settings of the decoupled EKF. Weights are dimensionless (the network's output
    scale carries the unit), so K and Q are in 1 (weight^2) and R in N.m^2."""

    epsilon: float = param(0.1, "1", "initial covariance K(1,0) = I/epsilon", gt=0.0)
    Q: float = param(1e-7, "1", "process noise per weight and sample (Q_k = Q I after annealing)", gt=0.0)
    Q_anneal: float = param(10.0, "1", "Q starts at Q_anneal * Q and decays to Q; 1 = no annealing", ge=1.0)
    Q_decay: float = param(0.999, "1", "annealing factor per update: Q(n+1) = max(Q, Q_decay Q(n))", gt=0.0, le=1.0)
    R: float = param(1e-4, "N.m2", "measurement noise R of the target (after annealing)", gt=0.0)
    R_anneal: float = param(1.0, "1", "R starts at R_anneal * R and decays to R; 1 = no annealing", ge=1.0)
    R_decay: float = param(0.999, "1", "annealing factor per update: R(n+1) = max(R, R_decay R(n))", gt=0.0, le=1.0)

    def _check_relations(self) -> None:
        if self.Q * self.epsilon < 1e-12:
            raise ParameterError(
                f"{type(self).__name__}.Q = {self.Q:g} is below 1e-12/epsilon = {1e-12 / self.epsilon:g}; "
                "the process noise is the floor that keeps K positive definite and must dominate "
                "rounding in K = I/epsilon: raise q or epsilon")


class DecoupledEKF:
    """Node-decoupled EKF on a flat weight vector (eqs. 19-23), one output.

    Parameters
    ----------
    groups : sequence of slice
        Disjoint, contiguous slices of the weight vector covering all of it; one
        group ``[slice(0, N)]`` gives the global EKF.
    params : DekfParams
        epsilon, Q and R settings (any subclass, e.g. the learner's RnnParams).

    Attributes
    ----------
    K : list of ndarray
        K_k(n+1, n) per group, W_k x W_k views of the internal stack (state).
    C : ndarray, shape (N,)
        Buffer for C(n) = dy/dw; fill it, then call :meth:`update`.
    r, q : float
        R(n) (N.m^2) and q(n) for the next update (state; annealed).
    n_updates : int
        Number of updates made (state).
    """

    def __init__(self, groups: Sequence[slice], params: DekfParams):
        self.params = params
        self.groups = [slice(int(g.start), int(g.stop)) for g in groups]
        sizes = [g.stop - g.start for g in self.groups]
        stop = 0
        for g in self.groups:
            if g.start != stop or g.stop <= g.start:
                raise ParameterError(
                    f"DEKF groups must be non-empty consecutive slices from 0; got {self.groups}")
            stop = g.stop
        n, n_groups, w_max = stop, len(sizes), max(sizes)
        self.n_weights = n
        self.sizes = sizes
        # K stack and per-group views
        self._K = np.zeros((n_groups, w_max, w_max))
        self.K = [self._K[k, :m, :m] for k, m in enumerate(sizes)]
        self._eye = np.zeros((n_groups, w_max, w_max))  # I_k in each group's block, 0 in the padding
        for k, m in enumerate(sizes):
            self._eye[k, :m, :m] = np.eye(m)
        # gather: padded position -> flat index (n for padding: a zero); scatter: flat -> padded
        gather = np.full((n_groups, w_max), n, dtype=np.intp)
        scatter = np.empty(n, dtype=np.intp)
        for k, g in enumerate(self.groups):
            gather[k, :sizes[k]] = np.arange(g.start, g.stop)
            scatter[g.start:g.stop] = k * w_max + np.arange(sizes[k])
        self._gather = gather.ravel()
        self._scatter = scatter
        # buffers
        self._C_ext = np.zeros(n + 1)  # [C; 0]
        self.C = self._C_ext[:n]
        self._C_pad = np.zeros((n_groups, w_max))
        self._C_pad_flat = self._C_pad.ravel()
        self._C_pad_col = self._C_pad[:, :, None]
        self._U = np.zeros((n_groups, w_max))
        self._U_flat = self._U.ravel()
        self._U_col = self._U[:, :, None]
        self._V = np.zeros((n_groups, w_max))
        self._V_col = self._V[:, :, None]
        self._V_row = self._V[:, None, :]
        self._VV = np.zeros((n_groups, w_max, w_max))
        self._Q = np.zeros((n_groups, w_max, w_max))  # Q_k = q I_k, padded
        self._dw = np.zeros(n)
        self.reset()

    def reset(self) -> None:
        """K_k = I/epsilon, R and Q back to their initial values, no updates made."""
        p = self.params
        np.divide(self._eye, p.epsilon, out=self._K)  # K_k(1, 0) = I / epsilon
        self.r = float(p.R_anneal * p.R)
        self.q = float(p.Q_anneal * p.Q)
        self.n_updates = 0
        self._set_Q()

    def _set_Q(self) -> None:
        np.multiply(self._eye, self.q, out=self._Q)  # Q_k = q I
        self._q_of_Q = self.q

    def update(self, w: np.ndarray, innovation: float) -> None:
        """One DEKF update of ``w`` (in place) and of K, with C from :attr:`C`.

        ``innovation`` is phi(n) = d(n) - y(n) in N.m (eq. 21), from the same forward
        pass that produced C.
        """
        if not math.isfinite(innovation):
            raise InputError(f"DEKF innovation = {innovation} is not finite; check the target signal")
        # (numpy's ufuncs and ndarray methods with the output as a positional argument: the
        # update is ten calls on arrays of at most 11 x 10 x 10, and each call's overhead,
        # not the arithmetic, is its cost)
        self._C_ext.take(self._gather, None, self._C_pad_flat)  # C_k per group, zero-padded
        _matmul(self._K, self._C_pad_col, self._U_col)  # u_k = K_k C_k^T
        a = float(self._C_pad_flat.dot(self._U_flat))  # sum_k C_k K_k C_k^T
        gamma = 1.0 / (a + self.r)  # Gamma = [sum_k C_k K_k C_k^T + R]^-1       (19)
        # G_k = u_k Gamma (20); w_k = w_k + G_k phi (22)
        dw, VV = self._dw, self._VV
        self._U_flat.take(self._scatter, None, dw)
        _mul(dw, gamma * innovation, dw)
        _add(w, dw, w)
        _mul(self._U, math.sqrt(gamma), self._V)  # v_k = sqrt(Gamma) u_k
        _mul(self._V_col, self._V_row, VV)  # G_k C_k K_k = v_k v_k^T (exactly symmetric)
        if self.q != self._q_of_Q:
            self._set_Q()
        _sub(self._Q, VV, VV)  # Q_k - G_k C_k K_k
        _add(self._K, VV, self._K)  # K_k = K_k - G_k C_k K_k + Q_k                 (23)
        self.n_updates += 1
        p = self.params
        if self.r > p.R:
            self.r = max(p.R, p.R_decay * self.r)  # R(n+1) = max(r, R_decay R(n))
        if self.q > p.Q:
            self.q = max(p.Q, p.Q_decay * self.q)  # Q(n+1) = max(q, Q_decay Q(n))

    # -- state ------------------------------------------------------------------
    def state(self) -> dict:
        """Covariances (row-major per group), R, Q and the update count, as plain values."""
        return {
            "K": [K.ravel().tolist() for K in self.K],
            "r": self.r, "q": self.q, "n_updates": self.n_updates,
        }

    def load_state(self, state: dict) -> None:
        Ks = state["K"]
        if len(Ks) != len(self.K):
            raise StateError(f"saved DEKF has {len(Ks)} groups; this one has {len(self.K)}")
        arrays = []
        for k, (saved, K) in enumerate(zip(Ks, self.K)):
            a = np.asarray(saved, dtype=float)
            if a.size != K.size:
                raise StateError(f"saved covariance of group {k} has {a.size} values; this one needs {K.size}")
            arrays.append(a.reshape(K.shape))
        self._K[:] = 0.0
        for a, K in zip(arrays, self.K):
            K[:] = a
        self.r = float(state["r"])
        self.q = float(state["q"])
        self.n_updates = int(state["n_updates"])
        self._set_Q()
