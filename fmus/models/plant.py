"""Ball-screw plant with LuGre friction, DAC actuator, encoder and velocity observer.

    J q'' = u_a - T_f - T_d            (paper eq. 5; u_a is the torque delivered)

T_f is LuGre friction (:mod:`.friction`), T_d lumps what the friction model misses:
here a position ripple (ball-screw pitch) and a load step. Friction parameters can be
scaled (normal force, lubrication) and T_c, T_s can drift (warm-up).

Numerics, per communication step dt (torque u_a held constant, zero-order hold),
split into n sub-steps of length h <= max_substep. Each sub-step is second order:

1. predictor: v_mid = v + h/2 * q''(q, v, z)                 (explicit half step)
2. bristle state exactly over h with the velocity frozen at v_mid; this gives
   z_new and the exact mean z_bar of z over the sub-step (:func:`.friction.z_step`)
3. momentum with the friction impulse integrated consistently and the viscous
   term trapezoidal (semi-implicit in v):
       J (v_new - v) = h (u_a - T_d(t_mid, q_mid)) - sigma_0 h z_bar
                       - sigma_1 (z_new - z) - sigma_2 h (v + v_new) / 2
4. q_new = q + h (v + v_new) / 2

The stiff part (the bristle rate, ~1000 1/s at 1 rad/s) is handled exactly in step 2,
so the scheme is stable at any sub-step; the default 0.1 ms keeps the position error
against a tight-tolerance Radau solution below 1e-6 rad (tests/test_plant.py).
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

from .errors import InputError, ParameterError
from .friction import LuGreParams, friction_torque, phi1, phi2
from .params import Params, param
from .sensors import Actuator, ActuatorParams, CounterUnwrapper, Encoder, EncoderParams
from .velocity import VelocityObserver, VelocityObserverParams

__all__ = ["PlantParams", "BallScrewPlant", "Measurement"]


@dataclasses.dataclass(frozen=True)
class PlantParams(Params):
    """Everything that defines a plant run. Defaults: the paper's rig, nominal friction."""

    # mechanics and friction (paper Table 1; sigma_2 is ours)
    J: float = param(0.246, "kg.m2", "inertia of motor and ball-screw", gt=0.0)
    T_c: float = param(0.088, "N.m", "Coulomb friction torque", gt=0.0)
    T_s: float = param(0.11, "N.m", "static friction torque", gt=0.0)
    q_dot_s: float = param(0.056, "rad/s", "Stribeck velocity", gt=0.0)
    sigma_0: float = param(86.4, "N.m/rad", "bristle stiffness", gt=0.0)
    sigma_1: float = param(4.7, "N.m.s/rad", "bristle damping", ge=0.0)
    sigma_2: float = param(0.01, "N.m.s/rad", "viscous friction (the paper gives none; ours)", ge=0.0)
    # actuator and sensing
    k_t: float = param(0.3, "N.m/A", "torque constant", gt=0.0)
    k_amp: float = param(2.72, "A/V", "amplifier gain", gt=0.0)
    v_max: float = param(10.0, "V", "DAC range +-v_max", gt=0.0)
    dac_bits: int = param(12, "1", "DAC bits; 0 = ideal actuator (clamp only)", ge=0, le=32, integer=True)
    counts_per_rev: int = param(40000, "1", "encoder counts/rev (x4); 0 = ideal q and q_dot", ge=0, le=2**31, integer=True)
    counter_bits: int = param(32, "1", "encoder counter register width", ge=8, le=64, integer=True)
    velocity_bandwidth: float = param(60.0, "rad/s", "velocity observer bandwidth", gt=0.0, le=1e4)
    # variation and uncertainty (defaults: nominal plant)
    friction_scale: float = param(1.0, "1", "factor on all friction parameters T_c, T_s, sigma_0..2", gt=0.0, le=100.0)
    T_c_scale: float = param(1.0, "1", "factor on T_c", gt=0.0, le=100.0)
    T_s_scale: float = param(1.0, "1", "factor on T_s", gt=0.0, le=100.0)
    sigma_0_scale: float = param(1.0, "1", "factor on sigma_0", gt=0.0, le=100.0)
    sigma_1_scale: float = param(1.0, "1", "factor on sigma_1", ge=0.0, le=100.0)
    sigma_2_scale: float = param(1.0, "1", "factor on sigma_2", ge=0.0, le=100.0)
    drift_amplitude: float = param(0.0, "1", "relative drift of T_c and T_s reached for t >> drift_time_constant", ge=-0.9, le=10.0)
    drift_time_constant: float = param(60.0, "s", "time constant of the T_c/T_s drift (warm-up)", gt=0.0)
    ripple_amplitude: float = param(0.0, "N.m", "position ripple torque amplitude", ge=0.0, le=10.0)
    ripple_wavenumber: float = param(4.0, "1/rad", "ripple: T_d = A sin(k q + phase)", ge=0.0)
    ripple_phase: float = param(0.0, "rad", "ripple phase")
    load_torque: float = param(0.0, "N.m", "load torque step added to T_d", ge=-100.0, le=100.0)
    load_time: float = param(0.0, "s", "time of the load step", ge=0.0)
    J_load: float = param(0.0, "kg.m2", "extra inertia the controller does not know", ge=0.0)
    # initial state
    q0: float = param(0.0, "rad", "initial position")
    q_dot0: float = param(0.0, "rad/s", "initial velocity")
    z0: float = param(0.0, "rad", "initial bristle deflection")
    # numerics
    max_substep: float = param(1e-4, "s", "longest internal integration step", gt=0.0, le=1.0)

    def _check_relations(self) -> None:
        f = self.friction()  # T_s >= T_c after scaling
        self.encoder()       # counter wide enough
        if abs(self.z0) > f.T_s / f.sigma_0 * (1 + 1e-12):
            raise ParameterError(
                f"PlantParams.z0 = {self.z0:g} rad is outside the bristle bound "
                f"T_s / sigma_0 = {f.T_s / f.sigma_0:g} rad (scale factors applied)"
            )

    def friction(self, t: float = 0.0) -> LuGreParams:
        """The plant's true LuGre parameters at time t (scales and drift applied)."""
        k = self.friction_scale
        drift = 1.0 + self.drift_amplitude * -math.expm1(-t / self.drift_time_constant)
        try:
            return LuGreParams(
                T_c=self.T_c * k * self.T_c_scale * drift,
                T_s=self.T_s * k * self.T_s_scale * drift,
                q_dot_s=self.q_dot_s,
                sigma_0=self.sigma_0 * k * self.sigma_0_scale,
                sigma_1=self.sigma_1 * k * self.sigma_1_scale,
                sigma_2=self.sigma_2 * k * self.sigma_2_scale,
            )
        except ParameterError as exc:
            raise ParameterError(f"PlantParams: with the scale factors applied, {exc}") from None

    def actuator(self) -> ActuatorParams:
        return ActuatorParams(k_t=self.k_t, k_amp=self.k_amp, v_max=self.v_max, dac_bits=self.dac_bits)

    def encoder(self) -> EncoderParams:
        return EncoderParams(counts_per_rev=self.counts_per_rev, counter_bits=self.counter_bits)

    def velocity_observer(self) -> VelocityObserverParams:
        return VelocityObserverParams(J=self.J, omega=self.velocity_bandwidth)


class Measurement(NamedTuple):
    q: float      # rad, encoder position (or true q with an ideal encoder)
    q_dot: float  # rad/s, velocity estimate (or true q' with an ideal encoder)


class BallScrewPlant:
    """The ball-screw rig as a discrete-time system with a fixed communication step.

    State (all public): t, q, q_dot, z (true), the encoder counter and the velocity
    observer. :meth:`step` applies a torque command for dt seconds and returns what
    the sensors read at the end of it.
    """

    def __init__(self, params: PlantParams = PlantParams(), dt: float = 1e-3):
        self.params = params
        self.actuator = Actuator(params.actuator())
        self.encoder = Encoder(params.encoder())
        self._static_friction = params.friction(0.0) if params.drift_amplitude == 0.0 else None
        self.reset(dt)

    # -- state ---------------------------------------------------------------
    def reset(self, dt: float = 1e-3) -> None:
        p = self.params
        self.t = 0.0
        self.q, self.q_dot, self.z = p.q0, p.q_dot0, p.z0
        self.u_applied = 0.0
        self.unwrapper = CounterUnwrapper(p.counter_bits)
        if p.counts_per_rev:
            self.unwrapper = CounterUnwrapper(
                p.counter_bits, self.encoder.register(p.q0), self.encoder.count(p.q0)
            )
        self.observer = VelocityObserver(p.velocity_observer(), dt, q0=self._sample_position(), v0=p.q_dot0)
        self.measured = self._measure()

    def state(self) -> dict:
        """Every piece of internal state, as plain floats and ints."""
        return {
            "t": self.t, "q": self.q, "q_dot": self.q_dot, "z": self.z, "u_applied": self.u_applied,
            "unwrapper": self.unwrapper.state(), "observer": self.observer.state(),
            "measured": list(self.measured),
        }

    def load_state(self, state: dict) -> None:
        self.t, self.q, self.q_dot, self.z = (float(state[k]) for k in ("t", "q", "q_dot", "z"))
        self.u_applied = float(state["u_applied"])
        self.unwrapper.load_state(state["unwrapper"])
        self.observer.load_state(state["observer"])
        self.measured = Measurement(*map(float, state["measured"]))

    # -- signals -------------------------------------------------------------
    def friction_params(self, t: float | None = None) -> LuGreParams:
        if self._static_friction is not None:
            return self._static_friction
        return self.params.friction(self.t if t is None else t)

    def disturbance(self, t: float, q: float) -> float:
        """T_d (N.m): ripple plus load step."""
        p = self.params
        T_d = p.ripple_amplitude * math.sin(p.ripple_wavenumber * q + p.ripple_phase) if p.ripple_amplitude else 0.0
        if p.load_torque and t >= p.load_time:
            T_d += p.load_torque
        return T_d

    @property
    def T_f(self) -> float:
        """Friction torque now (N.m)."""
        return friction_torque(self.z, self.q_dot, self.friction_params())

    @property
    def T_d(self) -> float:
        return self.disturbance(self.t, self.q)

    # -- stepping ------------------------------------------------------------
    def step(self, u: float, dt: float) -> Measurement:
        """Apply torque command u (N.m) for dt seconds; returns the measurement at t + dt."""
        if not math.isfinite(u):
            raise InputError(f"plant input u = {u} is not finite; the controller produced an invalid torque")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ParameterError(f"communication step dt = {dt} must be positive and finite")
        p = self.params
        u_a = self.actuator.apply(u)
        self.u_applied = u_a
        self.observer.predict(u_a, dt)
        f = self.friction_params(self.t + 0.5 * dt)
        self._integrate(u_a, dt, f)
        self.measured = self._measure()
        return self.measured

    def _integrate(self, u_a: float, dt: float, f: LuGreParams) -> None:
        p = self.params
        n = max(1, math.ceil(dt / p.max_substep - 1e-9))
        h = dt / n
        J = p.J + p.J_load
        T_c, T_s, vs = f.T_c, f.T_s, f.q_dot_s
        s0, s1, s2 = f.sigma_0, f.sigma_1, f.sigma_2
        dT = T_s - T_c
        ripple = p.ripple_amplitude != 0.0 or p.load_torque != 0.0
        t, q, v, z = self.t, self.q, self.q_dot, self.z
        T_d = 0.0
        for i in range(n):
            # 1. predictor half step for the velocity
            r = v / vs
            a = s0 * abs(v) / (T_c + dT * math.exp(-r * r))
            if ripple:
                T_d = self.disturbance(t, q)
            acc = (u_a - s0 * z - s1 * (v - a * z) - s2 * v - T_d) / J
            v_mid = v + 0.5 * h * acc
            # 2. bristle state exactly, velocity frozen at v_mid
            r = v_mid / vs
            a = s0 * abs(v_mid) / (T_c + dT * math.exp(-r * r))
            x = a * h
            dz = (v_mid - a * z) * h
            z_new = z + dz * phi1(x)
            z_bar = z + dz * phi2(x)
            # 3. momentum, viscous term trapezoidal
            if ripple:
                T_d = self.disturbance(t + 0.5 * h, q + 0.5 * h * v_mid)
            rhs = v + (h * (u_a - T_d - s0 * z_bar - 0.5 * s2 * v) - s1 * (z_new - z)) / J
            v_new = rhs / (1.0 + 0.5 * h * s2 / J)
            # 4. position
            q += 0.5 * h * (v + v_new)
            v, z = v_new, z_new
            t = self.t + (i + 1) * h
        self.t, self.q, self.q_dot, self.z = self.t + dt, q, v, z

    def _sample_position(self) -> float:
        if not self.params.counts_per_rev:
            return self.q
        return self.unwrapper.update(self.encoder.register(self.q)) * self.encoder.params.resolution

    def _measure(self) -> Measurement:
        if not self.params.counts_per_rev:
            return Measurement(self.q, self.q_dot)
        q_meas = self._sample_position()
        return Measurement(q_meas, self.observer.correct(q_meas))
