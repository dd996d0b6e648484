"""Adaptive back-stepping controller with dual friction observer (paper eqs. 7-40).

With h(v) = |v| / g(v) (nominal g), alpha_3 = sigma_0 alpha_1, alpha_4 = alpha_1 + alpha_2
(docs/models.md, "How the paper's equations are read": the OCR's garbled hats and dots
read consistently with the Lyapunov derivation, which tests/test_controller.py checks
numerically):

    y_1 = q - q_d              a_1 = q_d' - k_1 y_1          y_2 = q' - a_1
    a_1' = q_d'' - k_1 (q' - q_d')
    z0_hat' = q' - sigma_0 h z0_hat + eta_0          eta_0 = -y_2 / J
    z1_hat' = q' - sigma_0 h z1_hat + eta_1          eta_1 =  y_2 h / J
    u = J (-y_1 - k_2 y_2 + a_1') + alpha0_hat z0_hat - alpha3_hat h z1_hat
          + alpha4_hat q' + T_d_hat + E_hat
    alpha0_hat' = -(gamma_0/J) y_2 z0_hat
    alpha3_hat' =  (gamma_3/J) y_2 h z1_hat
    alpha4_hat' = -(gamma_4/J) y_2 q'
    E_hat'      = -rho y_2 / J

Modes: AB (0) keeps only the adaptive viscous term alpha4_hat q'; ABFO (1) adds the
dual observer and its laws; ABFORO (2) adds T_d_hat (from the RNN) and E_hat. ORACLE
(3) is the combined ABFORO law told everything its estimators estimate: the nominal
model is the plant's true friction (the caller sets it: h exact, the alphas start at
the truth) and the plant's true disturbance, averaged over the coming step (input
T_d_ff), is fed forward; the observers, the adaptive laws, E_hat and the network keep
running, on the same sensing, and the network then learns only what perfect knowledge
of friction and disturbance still leaves. ``oracle_form = 1`` is the former oracle,
kept for comparison: the plant's bristle state (input z_ff) in place of both z_hat,
no injection, no adaptation, T_d_ff in place of T_d_hat + E_hat; it is no floor (it
lacks the injection's feedback, and its true z does not share the encoder's error as
the observers' z_hat does: docs/benchmark.md, "The oracle", gives the numbers).

The three terms of T_f_hat, alpha0_hat z0_hat, -alpha3_hat h z1_hat and alpha4_hat q'
(outputs T_f_z0_hat, T_f_z1_hat, T_f_v_hat), are the regressors of the adaptive laws
(and the directions in which the observers' injection acts); the estimator takes them
out of the network's training target, so that the network learns only what no
combination of them explains (:mod:`.estimator`).

Discretization for a fixed control step T (inputs sampled at t_n, held over the step):
the observers are advanced exactly over the coming step first (they are linear in z_hat
with rate r = sigma_0 h, up to ~1000 1/s, so no forward Euler: z_hat(T) = z_hat +
(q' + eta - r z_hat) T phi1(r T)), and u_n uses these end-of-step values. This is the
semi-implicit (symplectic-Euler) ordering of the exchange between y_2 and the observer
errors that the Lyapunov design cancels in continuous time: with the plain explicit
ordering (u_n from z_hat(t_n)) the pair (y_2, z1_hat) is a sampled oscillation of
frequency ~ h sqrt(alpha_3)/J that grows when h is large (at 1.6 rad/s, R3, the
command chattered between the saturation limits 45 % of the time; the loop's
determinant was 1.29). The slow adaptive laws take one explicit step with the values
at t_n, then projection onto their ranges. While the command saturates, the adaptive
laws and E_hat are frozen (conditional integration), so they do not wind up.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

from .paper import K_AMP, K_T, STEP, V_MAX
from .contract import Input, Model, Output
from .friction import LuGre, phi1
from .identifier import FrictionIdentifier, IdentifierParams
from .nominal import NominalParams
from .params import Params, group, param

__all__ = ["ControllerParams", "BacksteppingController", "LawTerms", "AB", "ABFO", "ABFORO", "ORACLE", "COMPOSITE"]

AB, ABFO, ABFORO, ORACLE, COMPOSITE = 0, 1, 2, 3, 4
COMBINED, STATE_FEED_FORWARD = 0, 1  # oracle forms


@dataclasses.dataclass(frozen=True)
class ControllerParams(Params):
    mode: int = param(ABFO, "1", "0 AB, 1 ABFO, 2 ABFORO, 3 oracle (ABFORO told the true friction model and T_d), "
                      "4 composite (ABFORO with composite adaptation)", ge=0, le=4, integer=True)
    oracle_form: int = param(COMBINED, "1", "oracle: 0 = the ABFORO law with the true model and T_d_ff; "
                             "1 = z_ff in place of the observers, no injection, no adaptation (former oracle)",
                             ge=0, le=1, integer=True)
    # the nominal model: what the controller is told (flat names J, T_c, ..., sigma_2)
    nominal: NominalParams = group(NominalParams)
    # gains
    k_1: float = param(20.0, "1/s", "back-stepping gain of step 1", gt=0.0, tunable=True)
    k_2: float = param(40.0, "1/s", "back-stepping gain of step 2", gt=0.0, tunable=True)
    gamma_0: float = param(2e4, "N.m.kg.m2/(rad2.s)", "adaptation gain of alpha0_hat", ge=0.0, tunable=True)
    gamma_3: float = param(2e6, "N.m.kg.m2.s/(rad2)", "adaptation gain of alpha3_hat", ge=0.0, tunable=True)
    gamma_4: float = param(50.0, "N.m.kg.m2/rad2", "adaptation gain of alpha4_hat", ge=0.0, tunable=True)
    rho: float = param(5.0, "N.m.kg.m2/rad", "adaptation gain of E_hat", ge=0.0, tunable=True)
    # initial estimates: NaN-free defaults derived from the nominal model when negative
    alpha0_hat_0: float = param(-1.0, "N.m/rad", "initial alpha0_hat; < 0 means sigma_0")
    alpha3_hat_0: float = param(-1.0, "N.m.s/rad2", "initial alpha3_hat; < 0 means sigma_0 sigma_1")
    alpha4_hat_0: float = param(-1.0, "N.m.s/rad", "initial alpha4_hat; < 0 means sigma_1 + sigma_2 (AB: sigma_2)")
    E_hat_0: float = param(0.0, "N.m", "initial E_hat")
    z0_hat_0: float = param(0.0, "rad", "initial z0_hat")
    z1_hat_0: float = param(0.0, "rad", "initial z1_hat")
    # projection ranges, relative to the nominal values (stiffness stays positive)
    alpha0_range: float = param(5.0, "1", "alpha0_hat kept in [nominal/r, nominal*r]", ge=1.0)
    alpha3_range: float = param(5.0, "1", "alpha3_hat kept in [0, nominal*r]", ge=1.0)
    alpha4_range: float = param(5.0, "1", "alpha4_hat kept in [0, nominal*r] (AB: [0, (sigma_1+sigma_2) r])", ge=1.0)
    E_max: float = param(1.0, "N.m", "E_hat kept in [-E_max, E_max]", ge=0.0)
    leakage: float = param(0.0, "1/s", "sigma-modification: alpha_hat' = law - leakage (alpha_hat - alpha_hat_0)", ge=0.0)
    # actuator
    u_max: float = param(V_MAX * K_AMP * K_T, "N.m", "torque command saturation (actuator full scale)",
                         gt=0.0)
    sample_time: float = param(STEP, "s", "control step assumed for the first sample (then: the last step size)", gt=0.0)
    friction_id: IdentifierParams = group(IdentifierParams, prefix="id_", describe="composite mode: {}")

    # derived nominal values -------------------------------------------------
    @property
    def alpha0_nominal(self) -> float:
        return self.nominal.friction.sigma_0

    @property
    def alpha3_nominal(self) -> float:
        return self.nominal.friction.sigma_0 * self.nominal.friction.sigma_1

    @property
    def alpha4_nominal(self) -> float:
        return self.nominal.friction.sigma_1 + self.nominal.friction.sigma_2

    def initial_estimates(self) -> tuple[float, float, float]:
        a0 = self.alpha0_hat_0 if self.alpha0_hat_0 >= 0 else self.alpha0_nominal
        a3 = self.alpha3_hat_0 if self.alpha3_hat_0 >= 0 else self.alpha3_nominal
        if self.alpha4_hat_0 >= 0:
            a4 = self.alpha4_hat_0
        else:
            a4 = self.nominal.friction.sigma_2 if self.mode == AB else self.alpha4_nominal
        return a0, a3, a4

    def bounds(self) -> dict[str, tuple[float, float]]:
        return {
            "alpha0_hat": (self.alpha0_nominal / self.alpha0_range, self.alpha0_nominal * self.alpha0_range),
            "alpha3_hat": (0.0, self.alpha3_nominal * self.alpha3_range),
            "alpha4_hat": (0.0, self.alpha4_nominal * self.alpha4_range),
            "E_hat": (-self.E_max, self.E_max),
        }


class LawTerms(NamedTuple):
    """The control law at one sample (what the adaptive laws need besides the inputs)."""

    u: float            # N.m, saturated torque command
    u_unsat: float      # N.m, before saturation
    y_1: float          # rad
    y_2: float          # rad/s
    h: float            # (rad/s)/N.m, |q'| / g(q')
    T_f_hat: float      # N.m, the friction compensation the controller applies
    z0_next: float      # rad, z0_hat at the end of the coming step (used in u)
    z1_next: float      # rad, z1_hat at the end of the coming step (used in u)
    T_f_terms: tuple[float, float, float]  # N.m, alpha0_hat z0_hat, -alpha3_hat h z1_hat, alpha4_hat q' (sum T_f_hat)


_ESTIMATES = ("z0_hat", "z1_hat", "alpha0_hat", "alpha3_hat", "alpha4_hat", "E_hat")


class BacksteppingController(Model):
    """The control law and its estimators as a discrete-time system.

    State (public): z0_hat, z1_hat, alpha0_hat, alpha3_hat, alpha4_hat, E_hat.
    """

    identifier = "BacksteppingController"
    description = "Adaptive back-stepping control with dual friction observer and reconstructed-error estimator"
    Params = ControllerParams
    inputs = (
        Input("q_d", "rad", "reference position"),
        Input("q_d_dot", "rad/s", "reference velocity"),
        Input("q_d_ddot", "rad/s2", "reference acceleration"),
        Input("q", "rad", "measured position"),
        Input("q_dot", "rad/s", "measured (estimated) velocity"),
        Input("T_d_hat", "N.m", "lumped-uncertainty estimate from the RNN (ABFORO)"),
        Input("z_ff", "rad", "oracle_form 1 only: the plant's true bristle state"),
        Input("T_d_ff", "N.m", "oracle only: the plant's true disturbance torque (over the coming step)"),
    )
    outputs = (
        Output("u", "N.m", "torque command (saturated at u_max)", tuple(v.name for v in inputs)),
        Output("y_1", "rad", "position error q - q_d", ("q", "q_d")),
        Output("y_2", "rad/s", "back-stepping error q_dot - a_1", ("q_d", "q_d_dot", "q", "q_dot")),
        # T_f_hat uses the observers advanced over the coming step, which take y_2
        Output("T_f_hat", "N.m", "model-based compensation applied: the friction estimate (oracle: + T_d_ff)",
               ("q_d", "q_d_dot", "q", "q_dot", "z_ff", "T_d_ff")),
        Output("z0_hat", "rad", "observer state z0_hat"),
        Output("z1_hat", "rad", "observer state z1_hat"),
        Output("alpha0_hat", "N.m/rad", "estimate of alpha_0 = sigma_0"),
        Output("alpha3_hat", "N.m.s/rad2", "estimate of alpha_3 = sigma_0 sigma_1"),
        Output("alpha4_hat", "N.m.s/rad", "estimate of alpha_4 = sigma_1 + sigma_2"),
        Output("E_hat", "N.m", "reconstructed-error estimate"),
        Output("T_f_z0_hat", "N.m", "term alpha0_hat z0_hat of T_f_hat (regressor of alpha0_hat)",
               ("q_d", "q_d_dot", "q", "q_dot", "z_ff")),
        Output("T_f_z1_hat", "N.m", "term -alpha3_hat h z1_hat of T_f_hat (regressor of alpha3_hat)",
               ("q_d", "q_d_dot", "q", "q_dot", "z_ff")),
        Output("T_f_v_hat", "N.m", "term alpha4_hat q_dot of T_f_hat (regressor of alpha4_hat)", ("q_dot",)),
        Output("alpha0_fit", "N.m/rad", "composite mode: the on-line least-squares fit of alpha_0 (0 in other modes)"),
        Output("alpha3_fit", "N.m.s/rad2", "composite mode: the on-line least-squares fit of alpha_3 (0 in other modes)"),
        Output("alpha4_fit", "N.m.s/rad", "composite mode: the on-line least-squares fit of alpha_4 (0 in other modes)"),
        Output("composite_on", "1", "composite mode: 1 while the prediction-error term acts, else 0"),
        Output("excitation", "1", "composite mode: the least-squares information in its weakest direction over "
               "the prior's (>= 1: every parameter excited)"),
    )

    def _reset(self) -> None:
        p = self.params
        self._nominal = LuGre(p.nominal.friction)
        self._bounds = p.bounds()
        self._alpha_0 = p.initial_estimates()
        self.z0_hat, self.z1_hat = p.z0_hat_0, p.z1_hat_0
        self.alpha0_hat, self.alpha3_hat, self.alpha4_hat = self._alpha_0
        self.E_hat = p.E_hat_0
        self.saturated = False
        self.dt = p.sample_time
        self._memo_key = self._memo = None
        self._gamma = (p.gamma_0, p.gamma_3, p.gamma_4)
        self.alpha_fit = self._alpha_0 if p.mode == COMPOSITE else (0.0, 0.0, 0.0)
        self.friction_id = FrictionIdentifier(p.friction_id, p.nominal.friction, p.nominal.J, p.sample_time) if p.mode == COMPOSITE else None

    def _get_state(self) -> dict:
        state = {**{k: getattr(self, k) for k in _ESTIMATES}, "saturated": self.saturated, "dt": self.dt}
        if self.friction_id is not None:
            state["friction_id"] = self.friction_id.state()
            state["alpha_fit"] = list(self.alpha_fit)
        return state

    def _set_state(self, state: dict) -> None:
        for k in _ESTIMATES + ("dt",):
            setattr(self, k, float(state[k]))
        self.saturated = bool(state["saturated"])
        if self.friction_id is not None:
            self.friction_id.load_state(state["friction_id"])
            self.alpha_fit = tuple(float(a) for a in state["alpha_fit"])
        self._memo_key = None

    def h(self, v: float) -> float:
        """h(v) = |v| / g(v) with the nominal g, in 1/(N.m) * rad/s."""
        return self._nominal.h(v)

    def law(self, x) -> LawTerms:
        """The law at the current sample from the current state and inputs x (no state change).

        What does not depend on T_d_hat and T_d_ff is kept for the same inputs, so a
        master that sets T_d_hat after reading T_f_hat does not pay for the law twice.
        """
        key = (x[0], x[1], x[2], x[3], x[4], x[6])
        if key != self._memo_key:
            self._memo = self._law_without_lumped_terms(*key)
            self._memo_key = key
        y_1, y_2, h, T_f_hat, z0n, z1n, partial, terms = self._memo
        p = self.params
        if p.mode == ORACLE:
            T_f_hat += x[7]                     # + T_d_ff: known, so modelled
            if p.oracle_form == STATE_FEED_FORWARD:
                u_unsat = partial + x[7]
            else:
                u_unsat = partial + x[7] + (x[5] + self.E_hat)  # + T_d_ff + T_d_hat + E_hat
        elif p.mode in (ABFORO, COMPOSITE):
            u_unsat = partial + (x[5] + self.E_hat)  # + T_d_hat + E_hat
        else:
            u_unsat = partial + 0.0
        u = min(max(u_unsat, -p.u_max), p.u_max)
        return LawTerms(u, u_unsat, y_1, y_2, h, T_f_hat, z0n, z1n, terms)

    def _law_without_lumped_terms(self, q_d, q_d_dot, q_d_ddot, q, q_dot, z_ff):
        p = self.params
        y_1 = q - q_d
        a_1 = q_d_dot - p.k_1 * y_1
        y_2 = q_dot - a_1
        a_1_dot = q_d_ddot - p.k_1 * (q_dot - q_d_dot)
        h = self.h(q_dot)
        u_bs = p.nominal.J * (-y_1 - p.k_2 * y_2 + a_1_dot)
        z0n, z1n = self.z0_hat, self.z1_hat
        if p.mode == ORACLE and p.oracle_form == STATE_FEED_FORWARD:
            terms = (p.alpha0_nominal * z_ff, -p.alpha3_nominal * h * z_ff, p.alpha4_nominal * q_dot)
        elif p.mode == AB:
            terms = (0.0, 0.0, self.alpha4_hat * q_dot)
        else:
            z0n, z1n = self._observers(q_dot, y_2, h, self.dt)
            terms = (self.alpha0_hat * z0n, -self.alpha3_hat * h * z1n, self.alpha4_hat * q_dot)
        T_f_hat = terms[0] + terms[1] + terms[2]
        return y_1, y_2, h, T_f_hat, z0n, z1n, u_bs + T_f_hat, terms

    def _observers(self, q_dot: float, y_2: float, h: float, dt: float) -> tuple[float, float]:
        """Both observers advanced exactly over dt with q', y_2 and h held (eqs. 13, 14, 37, 38)."""
        p = self.params
        r = p.nominal.friction.sigma_0 * h  # decay rate sigma_0 h, 1/s
        f = dt * phi1(r * dt)               # integral of exp(-r s) over the step
        eta_0, eta_1 = self.eta(y_2, h)
        z0 = self.z0_hat + (q_dot + eta_0 - r * self.z0_hat) * f
        z1 = self.z1_hat + (q_dot + eta_1 - r * self.z1_hat) * f
        return z0, z1

    def eta(self, y_2: float, h: float) -> tuple[float, float]:
        """The observers' injection terms (eta_0, eta_1), eqs. 37-38."""
        J = self.params.nominal.J
        return -y_2 / J, y_2 * h / J        # eta_0 = -y_2 / J, eta_1 = y_2 h / J

    def rates(self, x, law: LawTerms) -> dict[str, float]:
        """Right-hand sides of the adaptive laws at the current sample (eqs. 34-36, 39)."""
        p = self.params
        J, y_2, h = p.nominal.J, law.y_2, law.h
        return {
            "alpha0_hat": -(p.gamma_0 / J) * y_2 * self.z0_hat,       # eq. 34
            "alpha3_hat": (p.gamma_3 / J) * y_2 * h * self.z1_hat,    # eq. 35
            "alpha4_hat": -(p.gamma_4 / J) * y_2 * x[4],              # eq. 36 (x[4] = q_dot)
            "E_hat": -p.rho * y_2 / J,                                # eq. 39
        }

    def composite_rates(self) -> dict[str, float]:
        """The composite term of the adaptive laws (mode 4): the prediction-error part.
        Keeps the fit it pulls toward (outputs alpha0_fit, alpha3_fit, alpha4_fit)."""
        p = self.params
        alpha = (self.alpha0_hat, self.alpha3_hat, self.alpha4_hat)
        c, x = self.friction_id.composite_rates(alpha, self._gamma,
                                                (p.alpha0_nominal, p.alpha3_nominal, p.alpha4_nominal))
        self.alpha_fit = tuple(a + xi for a, xi in zip(alpha, x))
        return dict(zip(("alpha0_hat", "alpha3_hat", "alpha4_hat"), c))

    def _output(self, t, x):
        law = self.law(x)
        fid = self.friction_id
        on, excitation = (float(fid.engaged), fid.excitation) if fid is not None else (0.0, 0.0)
        return self.Outputs(law.u, law.y_1, law.y_2, law.T_f_hat, self.z0_hat, self.z1_hat,
                            self.alpha0_hat, self.alpha3_hat, self.alpha4_hat, self.E_hat, *law.T_f_terms,
                            *self.alpha_fit, on, excitation)

    def _update(self, t, x, dt) -> None:
        """Advance the estimators over dt with the inputs held (zero-order hold)."""
        p = self.params
        mode = p.mode
        if mode == ORACLE and p.oracle_form == STATE_FEED_FORWARD:
            return
        law = self.law(x)
        self._memo_key = None  # the state changes below
        r = self.rates(x, law)
        self.saturated = law.u != law.u_unsat
        if mode == COMPOSITE:
            for k, v in self.composite_rates().items():
                r[k] += v
            self.friction_id.update(t, law.u, x[3], dt)
        if mode != AB:
            if dt == self.dt:
                z0n, z1n = law.z0_next, law.z1_next
            else:
                z0n, z1n = self._observers(x[4], law.y_2, law.h, dt)
            self.z0_hat, self.z1_hat = z0n, z1n
        self.dt = dt
        if self.saturated:  # conditional integration: no wind-up while the command saturates
            return
        b = self._bounds
        lk = p.leakage
        a0, a3, a4 = self._alpha_0
        if mode != AB:
            self.alpha0_hat = _clip(self.alpha0_hat + dt * (r["alpha0_hat"] - lk * (self.alpha0_hat - a0)), b["alpha0_hat"])
            self.alpha3_hat = _clip(self.alpha3_hat + dt * (r["alpha3_hat"] - lk * (self.alpha3_hat - a3)), b["alpha3_hat"])
        self.alpha4_hat = _clip(self.alpha4_hat + dt * (r["alpha4_hat"] - lk * (self.alpha4_hat - a4)), b["alpha4_hat"])
        if mode in (ABFORO, ORACLE, COMPOSITE):
            self.E_hat = _clip(self.E_hat + dt * r["E_hat"], b["E_hat"])


def _clip(value: float, bounds: tuple[float, float]) -> float:
    lo, hi = bounds
    return lo if value < lo else hi if value > hi else value
