"""The lumped-uncertainty estimator: DEKF-trained recurrent network with a disturbance
observer (paper section 3, Fig. 4; DESIGN.md section 3).

Each sample n, with measured q(n), q_dot(n):

1. T_d_hat(n) = RNN(x(n)) on the prediction stream, x = [q_dot / q_dot_scale,
   q / q_scale] (scaled to O(1)). This is the output the controller uses; it depends
   on the current inputs only through the network (direct feedthrough from q, q_dot).
2. the target d(n) = T_d_dob(n) = Q[u - T_f_hat] - Q[J s^2 q] lags the true lumped
   torque by Q(s); the training stream therefore runs on Q[x](n), the inputs passed
   through the same Q(s), so that target and inputs are aligned and the network does
   not learn the lag; one DEKF update per sample.
3. the DOB and the input filter take in u(n), T_f_hat(n), q(n), x(n), held until n+1.

What the network misses, E = T_d - T_d_hat, is the controller's E_hat's job.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .dob import BinomialLowPass, DisturbanceObserver, DobParams
from .errors import InputError
from .params import param
from .rnn_learner import RnnDekfLearner, RnnParams

__all__ = ["EstimatorParams", "DekfRnnEstimator"]


@dataclasses.dataclass(frozen=True)
class EstimatorParams(RnnParams):
    """Estimator settings. Defaults tuned in the closed loop (R1, 40000 counts/rev,
    12-bit DAC; tests/test_estimator.py and the README give the numbers):

    - the DOB cutoff is 20 rad/s, below DESIGN.md's 50: J s^2 Q(s) amplifies encoder
      quantization by omega^3, and the network only needs the slow, systematic part;
    - no weight update while |innovation| <= dead_zone = 10 mN m (above the DOB's
      noise: std 2-3 mN m, peaks near 10) and none in the first 2 s (start-up): in S1
      there is nothing systematic to learn, and without these the network and the
      friction observer traded the friction between them (T_d_hat grew to 0.09 N m,
      alpha3_hat drifted +44 % in 40 s, the error rose 35 %);
    - R = 1e-2 N.m^2 acts as an inverse learning rate (the target's noise variance is
      ~1e-5), initial weights in +-0.02 so that the untrained output is ~0.4 mN m.
    """

    n_inputs: int = param(2, "1", "network inputs: q_dot and q, scaled (fixed at 2)", ge=2, le=2, integer=True)
    R: float = param(1e-2, "N.m2", "measurement noise R of the target (after annealing); an inverse learning rate", gt=0.0)
    init_scale: float = param(0.02, "1", "initial weights uniform in [-init_scale, init_scale)", gt=0.0, le=10.0)
    J: float = param(0.246, "kg.m2", "inertia in the disturbance observer", gt=0.0)
    dob_omega: float = param(20.0, "rad/s", "cutoff of the DOB low-pass Q(s)", gt=0.0, le=1e4)
    dob_order: int = param(3, "1", "order of Q(s), >= 3", ge=3, le=8, integer=True)
    q_dot_scale: float = param(0.1, "rad/s", "network input q_dot / q_dot_scale", gt=0.0)
    q_scale: float = param(0.1, "rad", "network input q / q_scale", gt=0.0)
    learning: int = param(1, "1", "1 = learn online, 0 = frozen weights", ge=0, le=1, integer=True)
    dead_zone: float = param(0.01, "N.m", "no weight update while |innovation| <= dead_zone", ge=0.0)
    learning_delay: float = param(2.0, "s", "no weight update before this time (start-up transient)", ge=0.0)
    T_d_hat_max: float = param(1.0, "N.m", "T_d_hat is clipped to +-T_d_hat_max", gt=0.0)
    align_inputs: int = param(1, "1", "1 = train on inputs through Q(s) like the target; 0 = on raw inputs (ablation)",
                              ge=0, le=1, integer=True)

    def rnn(self) -> RnnParams:
        names = {f.name for f in dataclasses.fields(RnnParams)}
        return RnnParams(**{k: v for k, v in self.as_dict().items() if k in names})

    def dob(self) -> DobParams:
        return DobParams(J=self.J, omega=self.dob_omega, order=self.dob_order)


class DekfRnnEstimator:
    """T_d_hat for the controller, T_d_dob as the target, the innovation as a health signal."""

    def __init__(self, params: EstimatorParams = EstimatorParams(), T: float = 1e-3):
        self.params = params
        self.learner = RnnDekfLearner(params.rnn())
        self.learner.learning = bool(params.learning)
        self.dob = DisturbanceObserver(params.dob(), T)
        self.inputs = BinomialLowPass(params.dob_omega, params.dob_order, 2, T)
        self.started = False
        self.innovation = 0.0
        self.time = 0.0

    def features(self, q: float, q_dot: float) -> tuple[float, float]:
        if not (math.isfinite(q) and math.isfinite(q_dot)):
            raise InputError(f"estimator inputs q = {q}, q_dot = {q_dot} must be finite")
        p = self.params
        return (q_dot / p.q_dot_scale, q / p.q_scale)

    def output(self, q: float, q_dot: float) -> float:
        """T_d_hat (N.m) for the current measurement; changes no state."""
        y, _ = self.learner.net.output(self.learner.w, self.features(q, q_dot), self.learner.predictor.h1)
        m = self.params.T_d_hat_max
        return min(max(y, -m), m)

    @property
    def T_d_dob(self) -> float:
        return self.dob.T_d_dob

    def update(self, q: float, q_dot: float, u: float, T_f_hat: float, dt: float) -> None:
        """Advance one sample: prediction stream, one DEKF update, DOB and input filter."""
        for name, value in (("u", u), ("T_f_hat", T_f_hat)):
            if not math.isfinite(value):
                raise InputError(f"estimator input {name} = {value} is not finite")
        x = self.features(q, q_dot)
        if not self.started:  # filters start at rest at the first sample
            self.dob.filter.reset([0.0, q])
            self.inputs.reset(x)
            self.started = True
        self.learner.predict(x)
        self.learner.learning = bool(self.params.learning) and self.time >= self.params.learning_delay
        x_train = self.inputs.output if self.params.align_inputs else x
        self.innovation = self.learner.train(x_train, self.dob.T_d_dob, self.params.dead_zone)
        self.time += dt
        self.dob.update(u, T_f_hat, q, dt)
        self.inputs.update(x, dt)

    def state(self) -> dict:
        return {"learner": self.learner.state(), "dob": self.dob.state(), "inputs": self.inputs.state(),
                "started": self.started, "innovation": self.innovation, "time": self.time}

    def load_state(self, state: dict) -> None:
        self.learner.load_state(state["learner"])
        self.dob.load_state(state["dob"])
        self.inputs.load_state(state["inputs"])
        self.started = bool(state["started"])
        self.innovation = float(state["innovation"])
        self.time = float(state["time"])
