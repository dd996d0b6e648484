"""Online learner: the recurrent network of :mod:`.rnn` trained by the DEKF of :mod:`.dekf`.

Two streams run the same (shared) weights:

- the *prediction* stream gives T_d_hat(n) from the current inputs, for the
  controller, and never learns;
- the *training* stream runs on inputs aligned with the target, which may lag
  (the disturbance observer's estimate arrives late: DESIGN.md section 3 says to
  train on inputs delayed the same way, or the network learns the lag), and carries
  the RTRL sensitivities; each of its samples is one DEKF update of the weights.

Each stream has its own hidden state, because they see different input sequences.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from .dekf import DecoupledEKF, DekfParams
from .errors import InputError, StateError
from .params import param
from .rnn import RecurrentMLP, RnnStream

__all__ = ["RnnParams", "RnnDekfLearner"]


@dataclasses.dataclass(frozen=True)
class RnnParams(DekfParams):
    """Network and training settings (the DEKF fields come from :class:`DekfParams`).

    Defaults suit a torque residual of 0.01-0.1 N.m sampled at 1 kHz, inputs scaled
    to O(1); see the module docstring of :mod:`.rnn_learner` and the tests.
    """

    n_inputs: int = param(3, "1", "network inputs (scaled to O(1) by the caller)", ge=1, integer=True)
    n_hidden1: int = param(6, "1", "recurrent tanh neurons (hidden layer 1)", ge=1, integer=True)
    n_hidden2: int = param(4, "1", "feed-forward tanh neurons (hidden layer 2)", ge=1, integer=True)
    output_scale: float = param(0.05, "N.m", "output = output_scale x linear output neuron", gt=0.0)
    init_scale: float = param(0.1, "1", "initial weights uniform in [-init_scale, init_scale)", gt=0.0, le=10.0)
    seed: int = param(0, "1", "seed of the initial weights", ge=0, le=2**31 - 1, integer=True)
    decoupled: int = param(1, "1", "1 = node-decoupled EKF (one group per neuron), 0 = global EKF",
                           ge=0, le=1, integer=True)


class RnnDekfLearner:
    """A recurrent network that predicts a torque and learns it online by DEKF.

    Parameters
    ----------
    params : RnnParams, optional
        Sizes, initial weights and DEKF settings; the defaults if omitted.

    Attributes
    ----------
    net : RecurrentMLP
        Structure and layout (see :mod:`.rnn` for the flat weight layout and groups).
    w : ndarray, shape (N,)
        The weights, shared by both streams; updated in place.
    predictor, trainer : RnnStream
        The prediction stream and the training stream (with RTRL sensitivities).
    ekf : DecoupledEKF
        Covariances, R and Q.
    learning : bool
        When False, :meth:`train` advances the training stream (hidden state and
        sensitivities, so that learning can resume consistently) and returns the
        innovation, but changes no weight or covariance.
    """

    def __init__(self, params: RnnParams | None = None):
        self.params = p = RnnParams() if params is None else params
        self.net = RecurrentMLP(p.n_inputs, p.n_hidden1, p.n_hidden2, p.output_scale)
        self.w = self.net.initial_weights(p.init_scale, p.seed)
        groups = self.net.groups if p.decoupled else [slice(0, self.net.n_weights)]
        self.ekf = DecoupledEKF(groups, p)
        self.predictor = RnnStream(self.net, self.w, sensitivities=False)
        self.trainer = RnnStream(self.net, self.w, sensitivities=True)
        self.learning = True

    def predict(self, x: Sequence[float]) -> float:
        """Advance the prediction stream with inputs x(n); returns T_d_hat(n) in N.m."""
        return self.predictor.step(x)

    def train(self, x_aligned: Sequence[float], target: float) -> float:
        """Advance the training stream with inputs aligned to ``target`` (N.m), make one
        DEKF update if :attr:`learning`, and return the innovation target - output
        (N.m) computed before the update."""
        if not math.isfinite(target):
            raise InputError(f"training target = {target} N.m is not finite; check the disturbance observer")
        if not self.learning:
            return target - self.trainer.step(x_aligned)
        ekf = self.ekf
        phi = target - self.trainer.step_with_gradient(x_aligned, ekf.C)  # phi(n) = d(n) - y(n)  (21)
        ekf.update(self.w, phi)
        return phi

    # -- state ------------------------------------------------------------------
    def _layout(self) -> list[int]:
        p = self.params
        return [p.n_inputs, p.n_hidden1, p.n_hidden2, p.decoupled]

    def state(self) -> dict:
        """ALL internal state as plain lists, floats, ints and a bool (JSON-safe; Python's
        float repr round-trips every float exactly)."""
        return {
            "layout": self._layout(),
            "weights": self.w.tolist(),
            "predictor": self.predictor.state(),
            "trainer": self.trainer.state(),
            "ekf": self.ekf.state(),
            "learning": bool(self.learning),
        }

    def load_state(self, state: dict) -> None:
        """Restore a :meth:`state` (bit-identically). Raises StateError if it does not fit."""
        layout = [int(v) for v in state["layout"]]
        if layout != self._layout():
            raise StateError(
                f"saved learner has layout [n_inputs, n_hidden1, n_hidden2, decoupled] = {layout}; "
                f"this one has {self._layout()}; build the learner with the same RnnParams")
        w = np.asarray(state["weights"], dtype=float)
        if w.shape != self.w.shape:
            raise StateError(f"saved weights have {w.size} values; this network has {self.w.size}")
        self.ekf.load_state(state["ekf"])
        self.predictor.load_state(state["predictor"])
        self.trainer.load_state(state["trainer"])
        self.w[:] = w  # in place: the streams hold views of w
        self.learning = bool(state["learning"])
