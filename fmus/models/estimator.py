"""The lumped-uncertainty estimator: DEKF-trained recurrent network with a disturbance
observer (paper section 3, Fig. 4; docs/models.md, the estimator).

Each sample n, with measured q(n), q_dot(n):

1. T_d_hat(n) = RNN(x(n)) on the prediction stream, x = [q_dot / q_dot_scale,
   q / q_scale] (scaled to O(1)). This is the output the controller uses; it depends
   on the current inputs only through the network (direct feedthrough from q, q_dot).
2. the DOB estimate T_d_dob(n) = Q[u - T_f_hat] - Q[J s^2 q] lags the true lumped
   torque by Q(s); the training stream therefore runs on Q[x](n), the inputs passed
   through the same Q(s), so that target and inputs are aligned and the network does
   not learn the lag; one DEKF update per sample.
3. the target is what no combination of the friction regressors explains:

       d(n) = T_d_dob(n) - theta(n-1)^T Q[phi](n),
       phi = (alpha0_hat z0_hat, -alpha3_hat h z1_hat, alpha4_hat q')   (the terms of T_f_hat)

   with theta the recursive least-squares fit of T_d_dob on Q[phi] (forgetting memory
   ``projection_memory``; :mod:`.projection`), the regressors passed through the same
   Q(s) so that they are aligned with T_d_dob.
4. the DOB and the input filter take in u(n), T_f_hat(n), q(n), x(n), phi(n), held until
   n+1.

Why 3 (orthogonalize = 1): the adaptive laws move T_f_hat along phi (alpha0_hat,
alpha3_hat, alpha4_hat multiply its three terms) and the observers' injection acts
through z0_hat and h z1_hat, i.e. along the same terms; T_d_dob sees the friction
mismatch T_f - T_f_hat, which depends on where those estimators are. Trained on T_d_dob
itself the network and the dual observer integrate the same error, every split of the
friction between them is an equilibrium, and the split drifts (measured: T_d_hat 25-30
mN m RMS in S3 on R1 against a 5 mN m mismatch, ABFORO / ABFO = 1.18). At the
least-squares fit the residual d is uncorrelated with every (aligned) regressor over
the fit's memory, so the network is never trained toward a component that a change of
the alphas or the injection would produce, and its error signal d - y contains the
network's own component along phi with a minus sign: that component is unlearned. The
split is fixed: the alphas and the injection own span(phi), the network the rest
(ripple, load, what a nominal h cannot express), and the two no longer trade.

What the network misses, E = T_d - T_d_hat, is the controller's E_hat's job.
"""
from __future__ import annotations

import dataclasses
import math

from .contract import Input, Model, Output
from .dob import DisturbanceObserver, DobParams
from .nominal import NominalParams
from .errors import InputError, ParameterError
from .params import Params, group, param
from .projection import ForgettingRls
from .rnn_learner import RnnDekfLearner, RnnParams

__all__ = ["EstimatorParams", "DekfRnnEstimator"]


@dataclasses.dataclass(frozen=True)
class EstimatorParams(Params):
    """Estimator settings. Defaults tuned in the closed loop (R1, 40000 counts/rev,
    12-bit DAC; tests/test_estimator.py and docs/models.md give the numbers):

    - the DOB cutoff is 20 rad/s, below the ~50 rad/s a third-order Q(s) allows at
      40000 counts/rev: J s^2 Q(s) amplifies encoder quantization by omega^3, and the
      network only needs the slow, systematic part;
    - the target is the DOB estimate with its least-squares fit on the friction
      regressors taken out (orthogonalize = 1, module docstring), fitted over a memory
      of 100 s (longer than the benchmark: a fixed combination of the regressors; with
      5 s, one R1 cycle, the fit follows the cycle and takes useful residual away:
      ABFORO / ABFO on R1 1.003 in S3 and 0.72 in S4, against 0.959 and 0.523);
    - no weight update while |innovation| <= dead_zone = 1 mN m and none in the first
      2 s (start-up). Of the DOB's 3.5 mN m RMS in S1 on R1, all but 0.7 lie along the
      regressors (the injection and the velocity estimate's share of the friction
      estimate): the dead zone sits above what is left. The former 10 mN m was needed
      while the target still held the regressors' part; with it the network never
      learned the S3 residual (2 mN m RMS). 0, 1, 2 and 3 mN m give the same picture
      within 1-2 % (seeds 0-2); 1 mN m had the widest margins on every claim;
    - the network takes 2 inputs (q_dot and q, scaled); R = 1e-2 N.m^2 acts as an
      inverse learning rate (the target's noise variance is ~1e-5), initial weights in
      +-0.02 so that the untrained output is ~0.4 mN m.
    """

    network: RnnParams = group(RnnParams, default=RnnParams(n_inputs=2, R=1e-2, init_scale=0.02),
                               ranges={"n_inputs": {"ge": 2, "le": 2}})
    nominal: NominalParams = group(NominalParams, only=("J",), describe="{} (in the disturbance observer)")
    dob: DobParams = group(DobParams, prefix="dob_", default=DobParams(omega=20.0))
    q_dot_scale: float = param(0.1, "rad/s", "network input q_dot / q_dot_scale", gt=0.0)
    q_scale: float = param(0.1, "rad", "network input q / q_scale", gt=0.0)
    learning: int = param(1, "1", "1 = learn online, 0 = frozen weights", ge=0, le=1, integer=True, tunable=True)
    dead_zone: float = param(0.001, "N.m", "no weight update while |innovation| <= dead_zone", ge=0.0)
    learning_delay: float = param(2.0, "s", "no weight update before this time (start-up transient)", ge=0.0)
    T_d_hat_max: float = param(1.0, "N.m", "T_d_hat is clipped to +-T_d_hat_max", gt=0.0)
    align_inputs: int = param(1, "1", "1 = train on inputs through Q(s) like the target; 0 = on raw inputs (ablation)",
                              ge=0, le=1, integer=True)
    orthogonalize: int = param(1, "1", "1 = train on T_d_dob minus its least-squares fit on the friction regressors "
                               "T_f_z0_hat, T_f_z1_hat, T_f_v_hat; 0 = on T_d_dob (ablation)", ge=0, le=1, integer=True)
    projection_memory: float = param(100.0, "s", "memory (forgetting time constant) of that least-squares fit", gt=0.0)
    projection_p0: float = param(1e4, "1/N2.m2", "initial covariance of the fit (its regressors are in N.m)", gt=0.0)
    enabled: int = param(1, "1", "0 = off: T_d_hat, T_d_dob and innovation stay 0 and nothing is computed "
                         "(for the modes that do not use the network)", ge=0, le=1, integer=True)

    def _check_relations(self) -> None:
        if self.network.n_inputs != 2:
            raise ParameterError(f"EstimatorParams.n_inputs = {self.network.n_inputs}: the estimator's network "
                                 "takes exactly 2 inputs (q_dot and q, scaled)")


class DekfRnnEstimator(Model):
    """T_d_hat for the controller, T_d_dob as the target, the innovation as a health signal."""

    identifier = "DekfRnnEstimator"
    description = ("DEKF-trained recurrent network estimating the lumped uncertainty T_d, "
                   "with a disturbance observer as its target")
    Params = EstimatorParams
    inputs = (
        Input("q", "rad", "measured position"),
        Input("q_dot", "rad/s", "measured (estimated) velocity"),
        Input("u", "N.m", "torque command applied until the next sample"),
        Input("T_f_hat", "N.m", "the controller's model-based compensation (its friction estimate)"),
        Input("T_f_z0_hat", "N.m", "friction regressor: the term alpha0_hat z0_hat of T_f_hat"),
        Input("T_f_z1_hat", "N.m", "friction regressor: the term -alpha3_hat h z1_hat of T_f_hat"),
        Input("T_f_v_hat", "N.m", "friction regressor: the term alpha4_hat q_dot of T_f_hat"),
    )
    outputs = (
        Output("T_d_hat", "N.m", "estimate of the lumped uncertainty T_d (network output)", ("q", "q_dot")),
        Output("T_d_dob", "N.m", "disturbance-observer estimate (lagged by Q(s)); the target before the projection"),
        Output("innovation", "N.m", "target minus network output at the last update"),
        Output("T_d_target", "N.m", "the network's training target at the last update: T_d_dob minus its fit on the "
               "friction regressors"),
    )

    def _reset(self) -> None:
        p = self.params
        T = self.nominal_step
        self.learner = RnnDekfLearner(p.network)
        self.learner.learning = bool(p.learning)
        self.dob = DisturbanceObserver(p.dob, T, J=p.nominal.J, extra=2 + 3)  # + the network's inputs and the regressors
        self.projection = ForgettingRls(3, math.exp(-T / p.projection_memory), p.projection_p0)
        self.started = False
        self.innovation = 0.0
        self.target = 0.0

    def _get_state(self) -> dict:
        return {"learner": self.learner.state(), "dob": self.dob.state(), "projection": self.projection.state(),
                "started": self.started, "innovation": self.innovation, "target": self.target}

    def _set_state(self, state: dict) -> None:
        self.learner.load_state(state["learner"])
        self.dob.load_state(state["dob"])
        self.started = bool(state["started"])
        self.innovation = float(state["innovation"])
        self.projection.load_state(state["projection"])
        self.target = float(state["target"])

    def features(self, q: float, q_dot: float) -> tuple[float, float]:
        """The network's inputs: q_dot and q scaled to O(1)."""
        if not (math.isfinite(q) and math.isfinite(q_dot)):
            raise InputError(f"estimator inputs q = {q}, q_dot = {q_dot} must be finite")
        p = self.params
        return (q_dot / p.q_dot_scale, q / p.q_scale)

    def T_d_hat(self, q: float, q_dot: float) -> float:
        """T_d_hat (N.m) for the current measurement; changes no state (the network's
        forward pass is kept for the update of this sample, so it runs once)."""
        y = self.learner.preview(self.features(q, q_dot))
        m = self.params.T_d_hat_max
        return min(max(y, -m), m)

    @property
    def T_d_dob(self) -> float:
        return self.dob.T_d_dob

    def _output(self, t, u):
        if not self.params.enabled:
            return self.Outputs(0.0, 0.0, 0.0, 0.0)
        return self.Outputs(self.T_d_hat(u[0], u[1]), self.dob.T_d_dob, self.innovation, self.target)

    def _update(self, t, u, dt) -> None:
        """Advance one sample: prediction stream, the target, one DEKF update, DOB and filters."""
        p = self.params
        if not p.enabled:
            return
        q, q_dot, torque, T_f_hat, *phi = u
        x = self.features(q, q_dot)
        if not self.started:  # filters start at rest at the first sample
            self.dob.reset(q, (*x, *phi))
            self.started = True
        self.learner.predict(x)
        self.learner.learning = bool(p.learning) and t >= p.learning_delay
        filtered = self.dob.filtered()  # Q[x](n), Q[phi](n): aligned with T_d_dob(n)
        x_train = filtered[:2] if p.align_inputs else x
        d = self.dob.T_d_dob
        if p.orthogonalize:
            d = self.projection.update(filtered[2:], d)  # d - theta^T Q[phi], then theta updated
        self.target = d
        self.innovation = self.learner.train(x_train, d, p.dead_zone)
        self.dob.update(torque, T_f_hat, q, dt, (*x, *phi))
