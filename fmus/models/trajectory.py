"""Reference trajectories with their first two derivatives.

Shapes: 0 sine, 1 multisine (Schroeder phases, low crest factor), 2 smooth
point-to-point (minimum-jerk moves back and forth with dwell). The benchmark's
references R1-R3 (docs/benchmark.md) are parameter sets of the study
(:mod:`orchestrator.study.experiment`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

from .contract import Model, Output
from .params import Params, param

__all__ = ["TrajectoryParams", "Trajectory", "Reference", "SINE", "MULTISINE", "POINT_TO_POINT"]

SINE, MULTISINE, POINT_TO_POINT = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class TrajectoryParams(Params):
    shape: int = param(SINE, "1", "0 sine, 1 multisine, 2 smooth point-to-point", ge=0, le=2, integer=True)
    amplitude: float = param(0.05, "rad", "sine/multisine amplitude; point-to-point stroke", ge=0.0, le=1e4)
    frequency: float = param(0.2, "Hz", "sine frequency; multisine base; point-to-point cycles per second", gt=0.0, le=1e3)
    offset: float = param(0.0, "rad", "constant added to q_d")
    phase: float = param(0.0, "rad", "sine phase")
    n_tones: int = param(3, "1", "multisine: number of tones at k * frequency", ge=1, le=100, integer=True)
    move_fraction: float = param(0.4, "1", "point-to-point: share of each half period spent moving", gt=0.0, le=1.0)


class Reference(NamedTuple):
    q_d: float       # rad
    q_d_dot: float   # rad/s
    q_d_ddot: float  # rad/s^2


class Trajectory(Model):
    """q_d(t) and its derivatives; stateless, so any time can be evaluated
    (:meth:`reference`), and the outputs at the model's time are those at t."""

    identifier = "Trajectory"
    description = "Reference position q_d(t) with its first two derivatives (sine, multisine, point-to-point)"
    Params = TrajectoryParams
    outputs = (
        Output("q_d", "rad", "reference position"),
        Output("q_d_dot", "rad/s", "reference velocity"),
        Output("q_d_ddot", "rad/s2", "reference acceleration"),
    )

    def _reset(self) -> None:
        pass

    def _output(self, t, u):
        return self.Outputs(*self.reference(t))

    def _update(self, t, u, dt) -> None:
        pass

    def reference(self, t: float) -> Reference:
        """q_d, q_d_dot, q_d_ddot at time t (s)."""
        p = self.params
        if p.shape == SINE:
            w = 2 * math.pi * p.frequency
            s, c = math.sin(w * t + p.phase), math.cos(w * t + p.phase)
            return Reference(p.offset + p.amplitude * s, p.amplitude * w * c, -p.amplitude * w * w * s)
        if p.shape == MULTISINE:
            return self._multisine(t)
        return self._point_to_point(t)

    def _multisine(self, t: float) -> Reference:
        p = self.params
        n = p.n_tones
        a = p.amplitude / n
        q = qd = qdd = 0.0
        for k in range(1, n + 1):
            w = 2 * math.pi * p.frequency * k
            ph = -math.pi * k * (k - 1) / n  # Schroeder phases
            s, c = math.sin(w * t + ph), math.cos(w * t + ph)
            q += a * s
            qd += a * w * c
            qdd -= a * w * w * s
        return Reference(p.offset + q, qd, qdd)

    def _point_to_point(self, t: float) -> Reference:
        # period 1/frequency: move up by `amplitude`, dwell, move back, dwell
        p = self.params
        half = 0.5 / p.frequency
        T = p.move_fraction * half
        tau = t % (2 * half)
        sign, start = 1.0, 0.0
        if tau >= half:
            tau -= half
            sign, start = -1.0, p.amplitude
        if tau >= T:
            return Reference(p.offset + start + sign * p.amplitude, 0.0, 0.0)
        s = tau / T  # minimum jerk: 10 s^3 - 15 s^4 + 6 s^5
        pos = s**3 * (10 - 15 * s + 6 * s * s)
        vel = 30 * s * s * (1 - s) ** 2 / T
        acc = 60 * s * (1 - s) * (1 - 2 * s) / (T * T)
        A = sign * p.amplitude
        return Reference(p.offset + start + A * pos, A * vel, A * acc)
