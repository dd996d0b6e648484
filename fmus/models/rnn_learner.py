"""Online learner: the recurrent network of :mod:`.rnn` trained by the DEKF of :mod:`.dekf`.

Two streams run the same (shared) weights:

- the *prediction* stream gives T_d_hat(n) from the current inputs, for the
  controller, and never learns;
- the *training* stream runs on inputs aligned with the target, which may lag
  (the disturbance observer's estimate arrives late: trained on undelayed inputs the
  network learns the lag, docs/models.md), and carries
  the RTRL sensitivities; each of its samples is one DEKF update of the weights.

Each stream has its own hidden state, because they see different input sequences.
Caveat, measured in our tests (delay 20 samples): when learning makes the recurrent
layer bistable (spectral radius of the recurrent weights well above 1), the two
streams can settle in different attractors, |h1_train - h1_predict| ~ 2, and the
prediction error then rises while the training innovation stays small. Monitor the
prediction error (the prediction made at n against the target when it arrives), not
only the innovation. (Bounding the recurrent weights by
projection after each update avoided that but learned worse in our tests.)

Defaults (RnnParams), for a torque residual of 0.01-0.1 N.m at 1 kHz with inputs
scaled to O(1); chosen by sweeps over 6-12 seeds of the learning test in
tests/test_rnn_dekf.py (0.02 tanh(v/0.05) - 0.01 v plus a drifting offset, noise
0.002 N.m, target delayed 20 samples):

- sizes 3 / 6 / 4 (93 weights, 11 groups of at most 10): e.g. q', q and one more
  signal in; 6 recurrent neurons give the hidden dynamics, 4 shape the nonlinearity;
  bench/bench_dekf.py measures one predict + train. 8 / 6 (157 weights)
  did somewhat better in one sweep.
- output_scale 0.05 N.m: the middle of the expected range, so weights stay O(1);
  0.1 and 0.2 learned worse.
- init_scale 0.1: small, as in the paper; recurrent row sums <= 0.6, so the hidden
  layer starts contracting.
- epsilon 0.1 (K(1,0) = 10 I): with 0.01 the first updates threw the weights
  further (|w| up to 7 against 3.6) and the online error late in the run reached 0.8
  of the target RMS in one of 8 seeds (0.08 at most with 0.1); with 1 the learned
  map held worse once the weights were frozen.
- r 1e-4 N.m^2 (0.01 N.m): R stands for everything the network cannot fit (model
  error and observer noise), not only sensor noise; a smaller R makes the filter
  chase single samples (it tracks rather than learns the map: the map held worse with
  frozen weights), a larger one slows learning.
- q 1e-7, annealed from 10 q (Q_decay 0.999, ~2.3 s): Q keeps the filter adaptive
  for drifts over seconds to minutes, and is the floor that keeps K positive
  definite; the early boost speeds up the first seconds.
- decoupled 1, as in the paper. Over seeds 0-11 the global EKF (decoupled = 0)
  learned better (online error 0.026-0.040 of the target RMS against 0.031-0.084;
  with frozen weights 0.05-0.10 against 0.06-0.32; it too had one transient burst)
  and at these sizes costs only about 1.3 x the time: numpy's per-call overhead,
  not arithmetic, dominates a step.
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
    to O(1); the module docstring says why each was chosen. The estimator FMU
    overrides some of them (2 inputs, init_scale 0.02, R 1e-2): see
    :class:`.estimator.EstimatorParams`.
    """

    n_inputs: int = param(3, "1", "network inputs (scaled to O(1) by the caller)", ge=1, le=16, integer=True)
    n_hidden1: int = param(6, "1", "recurrent tanh neurons (hidden layer 1)", ge=1, le=64, integer=True)
    n_hidden2: int = param(4, "1", "feed-forward tanh neurons (hidden layer 2)", ge=1, le=64, integer=True)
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

    def train(self, x_aligned: Sequence[float], target: float, dead_zone: float = 0.0) -> float:
        """Advance the training stream with inputs aligned to ``target`` (N.m), make one
        DEKF update if :attr:`learning` and the innovation exceeds ``dead_zone`` (N.m),
        and return the innovation target - output (N.m) computed before the update.

        The dead zone is the classic robust-adaptation modification: innovations the
        size of the target's noise carry no information and only make the weights
        wander."""
        if not math.isfinite(target):
            raise InputError(f"training target = {target} N.m is not finite; check the disturbance observer")
        phi = target - self.trainer.step(x_aligned)  # phi(n) = d(n) - y(n)  (21)
        if self.learning and abs(phi) > dead_zone:
            ekf = self.ekf
            self.trainer.gradient(ekf.C)  # C(n) = dy(n)/dw, only for the samples that update
            ekf.update(self.w, phi)
            self.predictor.forget_preview()  # the weights changed
        return phi

    def preview(self, x: Sequence[float]) -> float:
        """What :meth:`predict` with inputs x(n) will return, without advancing (N.m)."""
        return self.predictor.preview(x)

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
