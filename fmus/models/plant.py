"""Ball-screw plant with LuGre friction, DAC actuator, encoder and velocity observer.

    J q'' = u_a - T_f - T_d            (paper eq. 5; u_a is the torque delivered)

T_f is LuGre friction (:mod:`.friction`), T_d lumps what the friction model misses:
here a position ripple (ball-screw pitch) and a load step. Friction parameters can be
scaled (normal force, lubrication) and T_c, T_s can drift (warm-up).

Numerics, per communication step dt (torque u_a held constant, zero-order hold),
split into n sub-steps of length h <= max_substep. Each sub-step (:func:`substep`, a
pure function of the state, so that the look-ahead and the pre-sliding identification
call the same code) is second order:

1. predictor: v_mid = v + h/2 * q''(q, v, z)                 (explicit half step)
2. bristle state exactly over h with the velocity frozen at v_mid; this gives
   z_new and the exact mean z_bar of z over the sub-step (:meth:`.friction.LuGre.z_step`)
3. momentum with the friction impulse integrated consistently and the viscous
   term trapezoidal (semi-implicit in v):
       J (v_new - v) = h (u_a - T_d(t_mid, q_mid)) - sigma_0 h z_bar
                       - sigma_1 (z_new - z) - sigma_2 h (v + v_new) / 2
4. q_new = q + h (v + v_new) / 2

The stiff part (the bristle rate, ~1000 1/s at 1 rad/s) is handled exactly in step 2,
so the scheme is stable at any sub-step; tests/test_plant.py requires the position
error against a tight-tolerance Radau solution to stay below 1e-7 rad with the default
0.1 ms sub-step.

Output T_d_ahead (for the oracle) is T_d averaged over the coming step with the last
torque held: the same integration (:func:`integrate`) run ahead from the current
state, result not kept.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

from .paper import inertia
from .contract import Input, Interface, Model, Output
from .errors import ParameterError
from .friction import LuGre, LuGreParams
from .params import Params, group, param
from .sensors import Actuator, ActuatorParams, CounterUnwrapper, Encoder, EncoderParams
from .velocity import VelocityObserver, VelocityObserverParams

__all__ = ["PlantParams", "VariationParams", "DisturbanceParams", "BallScrewPlant", "Measurement", "PLANT_INTERFACE",
           "substep", "integrate", "substep_count", "MAX_SUBSTEPS"]

MAX_SUBSTEPS = 10_000  # per communication step (about 50 ms of sub-steps here)


@dataclasses.dataclass(frozen=True)
class VariationParams(Params):
    """How the plant's true friction departs from its LuGre parameters."""

    friction_scale: float = param(1.0, "1", "factor on all friction parameters T_c, T_s, sigma_0..2", gt=0.0, le=100.0)
    T_c_scale: float = param(1.0, "1", "factor on T_c", gt=0.0, le=100.0)
    T_s_scale: float = param(1.0, "1", "factor on T_s", gt=0.0, le=100.0)
    sigma_0_scale: float = param(1.0, "1", "factor on sigma_0", gt=0.0, le=100.0)
    sigma_1_scale: float = param(1.0, "1", "factor on sigma_1", ge=0.0, le=100.0)
    sigma_2_scale: float = param(1.0, "1", "factor on sigma_2", ge=0.0, le=100.0)
    drift_amplitude: float = param(0.0, "1", "relative drift of T_c and T_s reached for t >> drift_time_constant",
                                   ge=-0.9, le=10.0)
    drift_time_constant: float = param(60.0, "s", "time constant of the T_c/T_s drift (warm-up)", gt=0.0)

    def apply(self, f: LuGreParams, t: float = 0.0) -> LuGreParams:
        """The friction parameters f with the scales and the drift at time t applied."""
        k = self.friction_scale
        drift = 1.0 + self.drift_amplitude * -math.expm1(-t / self.drift_time_constant)
        try:
            return LuGreParams(
                T_c=f.T_c * k * self.T_c_scale * drift,
                T_s=f.T_s * k * self.T_s_scale * drift,
                q_dot_s=f.q_dot_s,
                sigma_0=f.sigma_0 * k * self.sigma_0_scale,
                sigma_1=f.sigma_1 * k * self.sigma_1_scale,
                sigma_2=f.sigma_2 * k * self.sigma_2_scale,
            )
        except ParameterError as exc:
            raise ParameterError(f"PlantParams: with the scale factors applied, {exc}") from None


@dataclasses.dataclass(frozen=True)
class DisturbanceParams(Params):
    """T_d: what the friction model misses (a position ripple and a load step)."""

    ripple_amplitude: float = param(0.0, "N.m", "position ripple torque amplitude", ge=0.0, le=10.0)
    ripple_wavenumber: float = param(4.0, "1/rad", "ripple: T_d = A sin(k q + phase)", ge=0.0)
    ripple_phase: float = param(0.0, "rad", "ripple phase")
    load_torque: float = param(0.0, "N.m", "load torque step added to T_d", ge=-100.0, le=100.0)
    load_time: float = param(0.0, "s", "time of the load step", ge=0.0)

    @property
    def active(self) -> bool:
        return self.ripple_amplitude != 0.0 or self.load_torque != 0.0

    def torque(self, t: float, q: float) -> float:
        """T_d (N.m) at time t and position q: ripple plus load step."""
        T_d = self.ripple_amplitude * math.sin(self.ripple_wavenumber * q + self.ripple_phase) \
            if self.ripple_amplitude else 0.0
        if self.load_torque and t >= self.load_time:
            T_d += self.load_torque
        return T_d


@dataclasses.dataclass(frozen=True)
class PlantParams(Params):
    """Everything that defines a plant run. Defaults: the paper's rig, nominal friction."""

    J: float = inertia("inertia of motor and ball-screw")
    friction: LuGreParams = group(LuGreParams)
    actuator: ActuatorParams = group(ActuatorParams)
    encoder: EncoderParams = group(EncoderParams)
    velocity: VelocityObserverParams = group(VelocityObserverParams, names={"omega": "velocity_bandwidth"})
    variation: VariationParams = group(VariationParams)
    disturbance: DisturbanceParams = group(DisturbanceParams)
    J_load: float = param(0.0, "kg.m2", "extra inertia the controller does not know", ge=0.0)
    q0: float = param(0.0, "rad", "initial position")
    q_dot0: float = param(0.0, "rad/s", "initial velocity")
    z0: float = param(0.0, "rad", "initial bristle deflection")
    max_substep: float = param(1e-4, "s", "longest internal integration step", ge=1e-6, le=1.0)

    def check_step(self, dt: float) -> None:
        substep_count(dt, self.max_substep)

    def _check_relations(self) -> None:
        f = self.true_friction(0.0)  # T_s >= T_c after scaling
        if abs(self.z0) > f.T_s / f.sigma_0 * (1 + 1e-12):
            raise ParameterError(
                f"PlantParams.z0 = {self.z0:g} rad is outside the bristle bound "
                f"T_s / sigma_0 = {f.T_s / f.sigma_0:g} rad (scale factors applied)"
            )

    def true_friction(self, t: float = 0.0) -> LuGreParams:
        """The plant's true LuGre parameters at time t (scales and drift applied)."""
        return self.variation.apply(self.friction, t)


#: what stands in the plant's place must offer (the plant model, the hardware adapter), and
#: all that a component driving a plant may use (the identification reads nothing else)
PLANT_INTERFACE = Interface(
    "plant",
    inputs=(Input("u", "N.m", "torque command (before DAC quantization and saturation)"),),
    outputs=(
        Output("q", "rad", "measured position (encoder count times 2 pi / counts_per_rev)"),
        Output("q_dot", "rad/s", "velocity estimate (observer on encoder and applied torque)"),
        Output("u_applied", "N.m", "torque delivered by the actuator during the last step"),
    ),
)


def substep(q: float, q_dot: float, z: float, u_a: float, h: float, f: LuGre, J: float,
            T_d: float | Callable[[float, float], float] = 0.0, t: float = 0.0) -> tuple[float, float, float, float]:
    """One sub-step of J q'' = u_a - T_f - T_d over h seconds with the torque u_a held.

    Parameters
    ----------
    q, q_dot, z : float
        The state at the start (rad, rad/s, rad).
    u_a : float
        Torque delivered (N.m).
    h : float
        Sub-step (s).
    f : LuGre
        The friction law.
    J : float
        Inertia (kg m^2).
    T_d : float or callable
        The disturbance torque (N.m): a constant, or a function ``T_d(t, q)``.
    t : float
        Time at the start (s), for a ``T_d`` function.

    Returns (q, q_dot, z) after the sub-step and the T_d that its momentum balance used
    (at the midpoint); changes nothing (the scheme: the module docstring).
    """
    dynamic = callable(T_d)
    T_0 = T_d(t, q) if dynamic else T_d
    v_mid = q_dot + 0.5 * h * ((u_a - f.torque(z, q_dot) - T_0) / J)   # 1. predictor half step
    z_new, z_bar = f.z_step(z, v_mid, h)                               # 2. z exactly, v frozen at v_mid
    T_mid = T_d(t + 0.5 * h, q + 0.5 * h * v_mid) if dynamic else T_d
    s2 = f.sigma_2                                                     # 3. momentum, viscous trapezoidal
    rhs = q_dot + (h * (u_a - T_mid - f.sigma_0 * z_bar - 0.5 * s2 * q_dot) - f.sigma_1 * (z_new - z)) / J
    v_new = rhs / (1.0 + 0.5 * h * s2 / J)
    return q + 0.5 * h * (q_dot + v_new), v_new, z_new, T_mid           # 4. position


def substep_count(dt: float, max_substep: float) -> int:
    """Sub-steps of one step of ``dt`` s, each at most ``max_substep`` s: at most
    MAX_SUBSTEPS (a step then takes milliseconds, never minutes), else ParameterError."""
    n = max(1, math.ceil(dt / max_substep - 1e-9))
    if n > MAX_SUBSTEPS:
        raise ParameterError(f"PlantParams: a step of {dt:g} s with max_substep = {max_substep:g} s is {n} "
                             f"sub-steps, more than {MAX_SUBSTEPS}; give a shorter step or a longer max_substep")
    return n


def integrate(q: float, q_dot: float, z: float, u_a: float, dt: float, f: LuGre, J: float,
              T_d: float | Callable[[float, float], float] = 0.0, t: float = 0.0,
              max_substep: float = 1e-4) -> tuple[float, float, float, float]:
    """The state (q, q_dot, z) after dt from the given one with u_a held, in sub-steps of
    at most ``max_substep`` (:func:`substep`), and the disturbance impulse over the step
    (N.m.s, the integral of T_d). Arguments as for :func:`substep`; changes nothing."""
    n = substep_count(dt, max_substep)
    h = dt / n
    impulse = 0.0
    for i in range(n):
        q, q_dot, z, T_mid = substep(q, q_dot, z, u_a, h, f, J, T_d, t + i * h)
        impulse += h * T_mid  # the midpoint value the momentum balance used
    return q, q_dot, z, impulse


class Measurement(NamedTuple):
    q: float      # rad, encoder position (or true q with an ideal encoder)
    q_dot: float  # rad/s, velocity estimate (or true q' with an ideal encoder)


class BallScrewPlant(Model):
    """The ball-screw rig as a discrete-time system with a fixed communication step.

    State (public): q, q_dot, z (true), u_applied, the encoder counter and the velocity
    observer; ``measured`` is what the sensors read now.
    """

    identifier = "BallScrewPlant"
    description = "Ball-screw with LuGre friction, DAC actuator, encoder and velocity observer"
    Params = PlantParams
    interface = PLANT_INTERFACE
    inputs = PLANT_INTERFACE.inputs
    outputs = (
        PLANT_INTERFACE.output("q"),
        PLANT_INTERFACE.output("q_dot"),
        Output("q_true", "rad", "true position"),
        Output("q_dot_true", "rad/s", "true velocity"),
        Output("z", "rad", "true bristle deflection"),
        Output("T_f", "N.m", "true friction torque"),
        Output("T_d", "N.m", "true disturbance torque (ripple + load)"),
        PLANT_INTERFACE.output("u_applied"),
        Output("T_d_ahead", "N.m", "true disturbance averaged over the coming step with the last torque held "
               "(for the oracle)"),
    )

    # -- state ---------------------------------------------------------------------
    def _reset(self) -> None:
        p = self.params
        self.actuator = Actuator(p.actuator)
        self.encoder = Encoder(p.encoder)
        self._fixed_friction = LuGre(p.true_friction(0.0)) if p.variation.drift_amplitude == 0.0 else None
        self.q, self.q_dot, self.z = p.q0, p.q_dot0, p.z0
        self.u_applied = 0.0
        self.unwrapper = CounterUnwrapper(p.encoder.counter_bits)
        if p.encoder.counts_per_rev:
            self.unwrapper = CounterUnwrapper(
                p.encoder.counter_bits, self.encoder.register(p.q0), self.encoder.count(p.q0))
        self.observer = VelocityObserver(p.velocity, self.nominal_step, J=p.J, q0=self._sample_position(), v0=p.q_dot0)
        self.measured = self._measure()
        self._last_dt = self.nominal_step
        self._ahead = None

    def _get_state(self) -> dict:
        return {"q": self.q, "q_dot": self.q_dot, "z": self.z, "u_applied": self.u_applied,
                "unwrapper": self.unwrapper.state(), "observer": self.observer.state(),
                "measured": list(self.measured), "last_dt": self._last_dt}

    def _set_state(self, state: dict) -> None:
        self.q, self.q_dot, self.z = (float(state[k]) for k in ("q", "q_dot", "z"))
        self.u_applied = float(state["u_applied"])
        self.unwrapper.load_state(state["unwrapper"])
        self.observer.load_state(state["observer"])
        self.measured = Measurement(*map(float, state["measured"]))
        self._last_dt = float(state["last_dt"])
        self._ahead = None

    # -- signals -------------------------------------------------------------------
    def friction_at(self, t: float) -> LuGre:
        """The true friction law at time t."""
        if self._fixed_friction is not None:
            return self._fixed_friction
        return LuGre(self.params.true_friction(t))

    @property
    def T_f(self) -> float:
        """Friction torque now (N.m)."""
        return self.friction_at(self.t).torque(self.z, self.q_dot)

    @property
    def T_d(self) -> float:
        """Disturbance torque now (N.m)."""
        return self.params.disturbance.torque(self.t, self.q)

    def _output(self, t, u):
        m = self.measured
        return self.Outputs(m.q, m.q_dot, self.q, self.q_dot, self.z, self.T_f, self.T_d, self.u_applied,
                            self.T_d_ahead())

    # -- stepping ------------------------------------------------------------------
    def _update(self, t, u, dt):
        u_a = self.actuator.apply(u[0])
        self.u_applied = u_a
        if self.params.encoder.counts_per_rev:  # with an ideal encoder q_dot is the true one
            self.observer.predict(u_a, dt)
        self.q, self.q_dot, self.z, _ = self._integrate(t, u_a, dt, self.friction_at(t + 0.5 * dt))
        self.measured = self._measure()
        self._last_dt = dt
        self._ahead = None

    def T_d_ahead(self) -> float:
        """T_d (N.m) averaged over the coming step (as long as the last one) with the torque
        of the last step held: the disturbance the coming step will meet, which only a
        simulation knows (the oracle's feed-forward). Integrated once per step, when first
        asked, and only when there is a disturbance."""
        if self._ahead is None:
            self._ahead = 0.0
            if self.params.disturbance.active:
                dt = self._last_dt
                *_, impulse = self._integrate(self.t, self.u_applied, dt, self.friction_at(self.t + 0.5 * dt))
                self._ahead = impulse / dt
        return self._ahead

    def _integrate(self, t: float, u_a: float, dt: float, f: LuGre) -> tuple[float, float, float, float]:
        """:func:`integrate` from the current state with this plant's parameters."""
        p = self.params
        T_d = p.disturbance.torque if p.disturbance.active else 0.0
        return integrate(self.q, self.q_dot, self.z, u_a, dt, f, p.J + p.J_load, T_d, t, p.max_substep)

    def _sample_position(self) -> float:
        if not self.params.encoder.counts_per_rev:
            return self.q
        return self.unwrapper.update(self.encoder.register(self.q)) * self.encoder.params.resolution

    def _measure(self) -> Measurement:
        if not self.params.encoder.counts_per_rev:
            return Measurement(self.q, self.q_dot)
        q_meas = self._sample_position()
        return Measurement(q_meas, self.observer.correct(q_meas))
