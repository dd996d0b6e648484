"""Disturbance observer: the training target of the recurrent network.

    T_d_dob = Q(s) [u - T_f_hat] - Q(s) J s^2 q,        Q(s) = (omega / (s + omega))^n

(J q'' = u - T_f - T_d solved for T_d, seen through the low-pass Q.) Q is a chain of n
identical first-order lags, x_1' = omega (w - x_1), x_k' = omega (x_(k-1) - x_k), so
x_n = Q w and s^2 x_n = omega^2 (x_(n-2) - 2 x_(n-1) + x_n): for n >= 3 the double
derivative is a combination of states, with no feedthrough of the quantized position
(n = 2 would pass encoder noise through J s^2). The chain is discretized exactly for
zero-order-hold inputs: with A = omega (S - I) (S the shift), exp(A T) =
exp(-omega T) sum_k (omega T)^k S^k / k! is a finite sum (S is nilpotent), and
Gamma = A^-1 (exp(A T) - I) B.

:class:`BinomialLowPass` is the same filter on any number of channels; the estimator
also passes the network's inputs through it, so that they lag exactly as the target.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .paper import J as J_PAPER, STEP
from .params import Params, param

__all__ = ["DobParams", "BinomialLowPass", "DisturbanceObserver", "chain_zoh"]


@dataclasses.dataclass(frozen=True)
class DobParams(Params):
    omega: float = param(50.0, "rad/s", "cutoff of the low-pass Q(s)", gt=0.0, le=1e4)
    order: int = param(3, "1", "order of Q(s) (>= 3 keeps encoder noise out of J s^2)", ge=3, le=8, integer=True)


def chain_zoh(omega: float, order: int, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization (Phi, Gamma) of the n-lag chain."""
    n = order
    S = np.eye(n, k=-1)
    x = omega * T
    Phi = np.zeros((n, n))
    Sk = np.eye(n)
    for k in range(n):
        Phi += (x**k / math.factorial(k)) * Sk
        Sk = Sk @ S
    Phi *= math.exp(-x)
    A = omega * (S - np.eye(n))
    B = np.zeros(n)
    B[0] = omega
    Gamma = np.linalg.solve(A, (Phi - np.eye(n)) @ B)
    return Phi, Gamma


class BinomialLowPass:
    """Q(s) = (omega/(s+omega))^n on m channels, stepped exactly for ZOH inputs.

    State ``x`` has shape (n, m); ``x[-1]`` is Q w per channel.
    """

    def __init__(self, omega: float, order: int, channels: int, T: float = 1e-3):
        self.omega, self.order, self.channels = float(omega), int(order), int(channels)
        self.T = None
        self._set_sample_time(T)
        self.x = np.zeros((self.order, self.channels))
        self._Phi_x = np.zeros((self.order, self.channels))  # scratch of update()
        self._Gamma_w = np.zeros((self.order, self.channels))

    def _set_sample_time(self, T: float) -> None:
        if T != self.T:
            self.Phi, self.Gamma = chain_zoh(self.omega, self.order, T)
            self._Gamma_col = self.Gamma[:, None]
            self.T = T

    def reset(self, w) -> None:
        """Steady state for constant input w (one value per channel)."""
        self.x[:] = np.asarray(w, dtype=float)

    def update(self, w, T: float | None = None) -> None:
        """Advance over one sample with input w held (zero-order hold)."""
        if T is not None and T != self.T:
            self._set_sample_time(T)
        self.Phi.dot(self.x, self._Phi_x)  # (ndarray.dot and positional outputs: the cheapest calls)
        np.multiply(self._Gamma_col, w, self._Gamma_w)
        np.add(self._Phi_x, self._Gamma_w, self.x)  # x+ = Phi x + Gamma w

    @property
    def output(self) -> np.ndarray:
        """Q w, per channel."""
        return self.x[-1]

    def second_derivative(self) -> np.ndarray:
        """Q s^2 w = omega^2 (x_(n-2) - 2 x_(n-1) + x_n), per channel."""
        x = self.x
        return self.omega**2 * (x[-3] - 2.0 * x[-2] + x[-1])

    def second_derivative_of(self, channel: int) -> float:
        """The same for one channel, as a float (the hot path)."""
        x = self.x
        return self.omega**2 * (x.item(-3, channel) - 2.0 * x.item(-2, channel) + x.item(-1, channel))

    def state(self) -> dict:
        return {"T": self.T, "x": self.x.tolist()}

    def load_state(self, state: dict) -> None:
        self._set_sample_time(float(state["T"]))
        self.x = np.array(state["x"], dtype=float).reshape(self.order, self.channels)


class DisturbanceObserver:
    """T_d_dob from the applied torque, the friction estimate and the measured position;
    ``J`` (kg m^2) is the inertia of the observer's model.

    ``extra`` more channels pass other signals through the same Q(s), in the same filter
    (the estimator's network inputs, so that they lag exactly as the target):
    :meth:`update` takes them after q, :meth:`filtered` gives Q of them.
    """

    def __init__(self, params: DobParams = DobParams(), T: float = STEP, q0: float = 0.0, J: float = J_PAPER,
                 extra: int = 0):
        self.params = params
        self.J = float(J)
        self.extra = int(extra)
        self.filter = BinomialLowPass(params.omega, params.order, 2 + self.extra, T)
        self.reset(q0)

    def reset(self, q: float, extra=()) -> None:
        """At rest: no torque, the position q, the extra channels constant."""
        self.filter.reset([0.0, q, *extra] if extra else [0.0, q] + [0.0] * self.extra)

    @property
    def T_d_dob(self) -> float:
        """The estimate at the current sample (depends on past inputs only), N.m."""
        f = self.filter
        return f.x.item(-1, 0) - self.J * f.second_derivative_of(1)

    def filtered(self) -> np.ndarray:
        """Q(s) of the extra channels at the current sample."""
        return self.filter.output[2:]

    def update(self, u: float, T_f_hat: float, q: float, T: float | None = None, extra=()) -> None:
        """Feed the torque u (N.m) applied until the next sample, the friction estimate
        T_f_hat (N.m) and the position q (rad) sampled now (and the extra channels)."""
        self.filter.update((u - T_f_hat, q, *extra), T)

    def state(self) -> dict:
        return self.filter.state()

    def load_state(self, state: dict) -> None:
        self.filter.load_state(state)
