"""The identification experiment, defined once: its settings and its schedule.

:class:`ExperimentParams` holds every setting (flat names, as ``--set experiment.NAME=``
on the command line), with units, ranges and validation like the models' records.
:func:`build_plan` turns them into a list of :class:`Segment`: the driver
(:mod:`.driver`) runs it and the analysis (:mod:`.static`, :mod:`.presliding`) reads
the windows from it, so the schedule is written nowhere else.

The schedule, for n_speeds speeds v_k log-spaced in [v_min, v_max]:

1. **Sweep** (velocity loop): for each v_k a pair of holds, at +v_k then -v_k (k even)
   or -v_k then +v_k (k odd, so that the pairs' net travel alternates in sign and the
   axis stays near where it started). A hold ramps the speed reference from the
   previous one at a_max, lets it settle (settle_time + settle_travel / v_k: the loop,
   then the bristles re-forming over a few of their deflections), then averages over a
   window (max(window_time, window_travel / v_k)). The first hold of a pair runs on for
   one settling time after its window, so that (the reversal ramp travelling forth and
   back by the same amount) the second window retraces the first over the same stretch
   of the axis: a torque that depends on the position (a pitch ripple) is then the
   same in both and drops out of their difference.
2. **Stop**: ramp to 0 and hold 0 for 0.5 s.
3. **Pre-sliding** (open loop, torque below break-away): a rest at u = 0 (the bristles
   relax to z = 0), torque steps +A, 0, -A, 0 of step_time each, then sines
   A sin(2 pi f t) at n_tones frequencies log-spaced in [f_min, f_max], a whole number
   of periods of about tone_time each; A = presliding_fraction x T_ref, where T_ref is
   the smallest mean |torque| the sweep measured (about T_c, from above).
4. **End**: u = 0 for 0.5 s (the safe state).

Checks made before anything runs (a :class:`fmus.models.errors.ParameterError` whose
message names the setting and what to do): the settling time against the velocity
loop's (7 / loop_bandwidth), the travel the plan needs against q_limit,
the top speed against v_limit, the acceleration torque against u_max, the duration
against t_budget.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from fmus.models.errors import ParameterError
from fmus.models.paper import inertia
from fmus.models.params import Params, param

__all__ = ["ExperimentParams", "Segment", "Plan", "build_plan", "HOLD", "STOP", "REST", "TORQUE_STEP", "SINE"]

#: the kinds of segment (a torque step is a level of the pre-sliding tests, not a time step)
HOLD, STOP, REST, TORQUE_STEP, SINE = "hold", "stop", "rest", "torque step", "sine"
STOP_HOLD = 0.5  # s at zero speed under the loop before the torque tests
END_REST = 0.5   # s at u = 0 at the end
TRAVEL_MARGIN = 1.2  # q_limit must exceed the planned travel by this factor
SPEED_MARGIN = 1.2   # v_limit must exceed v_max by this factor
LOOP_SETTLING = 7.0  # the loop's double pole at omega settles (to ~1 % of a ramp's transient) in 7 / omega


@dataclasses.dataclass(frozen=True)
class ExperimentParams(Params):
    """Settings of the identification experiment (component ``experiment``)."""

    # safety: the safe state is u = 0
    q_limit: float = param(5.0, "rad", "soft position limit: |q - q(0)| above it stops the experiment", gt=0.0)
    v_limit: float = param(2.0, "rad/s", "soft velocity limit: |q_dot| above it stops the experiment", gt=0.0)
    u_max: float = param(1.0, "N.m", "torque limit: the command is clamped to +-u_max", gt=0.0)
    t_budget: float = param(200.0, "s", "total time budget of the experiment", gt=0.0, le=3600.0)
    stop_duration: float = param(0.5, "s", "time at u = 0 after a stop before the run ends", ge=0.0, le=10.0)
    stall_time: float = param(1.0, "s", "saturated this long without following the speed: stop", gt=0.0)
    # the velocity loop
    J: float = inertia("inertia assumed by the velocity loop and the pre-sliding model")
    loop_bandwidth: float = param(15.0, "rad/s", "velocity loop bandwidth (PI, double pole)", gt=0.0, le=500.0)
    a_max: float = param(2.0, "rad/s2", "acceleration of the speed reference ramps", gt=0.0)
    # the sweep
    v_min: float = param(0.005, "rad/s", "lowest sweep speed", gt=0.0)
    v_max: float = param(1.0, "rad/s", "highest sweep speed", gt=0.0)
    n_speeds: int = param(14, "1", "number of sweep speeds (log-spaced, each in both directions)",
                          ge=2, le=200, integer=True)
    settle_time: float = param(0.5, "s", "settling time of a hold after its ramp", ge=0.0)
    settle_travel: float = param(0.01, "rad", "travel added to the settling (bristles re-forming)", ge=0.0)
    window_time: float = param(1.0, "s", "shortest averaging window of a hold", ge=0.1)
    window_travel: float = param(0.01, "rad", "shortest travel in an averaging window", ge=0.0)
    # the pre-sliding tests
    presliding_fraction: float = param(0.5, "1", "torque amplitude of the tests, as a share of T_ref "
                                       "(the smallest mean torque of the sweep, about T_c)", gt=0.0, le=2.0)
    presliding_rest: float = param(1.0, "s", "rest at u = 0 before the tests", gt=0.0)
    step_time: float = param(1.0, "s", "duration of each torque step level (+A, 0, -A, 0)", gt=0.0)
    f_min: float = param(0.5, "Hz", "lowest sine frequency", gt=0.0)
    f_max: float = param(6.0, "Hz", "highest sine frequency", gt=0.0)
    n_tones: int = param(5, "1", "number of sine frequencies (log-spaced)", ge=1, le=50, integer=True)
    tone_time: float = param(2.0, "s", "about this long per frequency (whole periods)", gt=0.0)

    @property
    def gains(self) -> tuple[float, float]:
        """PI gains (Kp in N.m.s/rad, Ki in N.m/rad): J s^2 + Kp s + Ki = J (s + omega)^2."""
        w = self.loop_bandwidth
        return 2.0 * w * self.J, w * w * self.J

    def _check_relations(self) -> None:
        if self.v_max <= self.v_min:
            raise ParameterError(f"experiment.v_max = {self.v_max:g} rad/s must be above experiment.v_min = "
                                 f"{self.v_min:g} rad/s")
        if self.f_max < self.f_min:
            raise ParameterError(f"experiment.f_max = {self.f_max:g} Hz is below experiment.f_min = {self.f_min:g} Hz")
        build_plan(self).check(self)


@dataclasses.dataclass(frozen=True)
class Segment:
    """One piece of the schedule, from t0 to t1 (s).

    hold/stop: the speed reference ramps from v_from to v at a_max, then stays at v;
    ``window`` is the averaging window of a hold. rest/step/sine: open-loop torque
    ``level`` x A (step) or A sin(2 pi frequency (t - t0)) (sine), 0 for a rest.
    """

    kind: str
    t0: float
    t1: float
    v_from: float = 0.0
    v: float = 0.0
    window: tuple[float, float] | None = None
    level: float = 0.0
    frequency: float = 0.0

    def v_ref(self, t: float, a_max: float) -> float:
        """The speed reference at time t (rad/s)."""
        dv = self.v - self.v_from
        ramp = a_max * max(0.0, t - self.t0)
        return self.v if ramp >= abs(dv) else self.v_from + math.copysign(ramp, dv)

    def describe(self) -> str:
        if self.kind in (HOLD, STOP):
            return f"the sweep at {self.v:+.3g} rad/s" if self.kind == HOLD else "the stop after the sweep"
        if self.kind == SINE:
            return f"the pre-sliding sine at {self.frequency:.3g} Hz"
        if self.kind == TORQUE_STEP:
            return "the pre-sliding torque steps"
        return "a rest at u = 0"


@dataclasses.dataclass(frozen=True)
class Plan:
    segments: tuple[Segment, ...]

    @property
    def duration(self) -> float:
        return self.segments[-1].t1

    @property
    def holds(self) -> list[Segment]:
        return [s for s in self.segments if s.kind == HOLD]

    @property
    def presliding(self) -> tuple[float, float]:
        """The pre-sliding record: from the end of the rest before the steps to the end."""
        first = next(i for i, s in enumerate(self.segments) if s.kind == TORQUE_STEP)
        return self.segments[first].t0, self.segments[-1].t1

    @property
    def sweep_end(self) -> float:
        return next(s.t1 for s in self.segments if s.kind == STOP)

    def planned_travel(self, a_max: float, dt: float = 5e-3) -> tuple[float, float]:
        """Largest |q - q(0)| (rad) if the loop followed the speed reference, and where (s)."""
        t = np.arange(0.0, self.sweep_end, dt)
        v = np.empty_like(t)
        k = 0
        for i, ti in enumerate(t):
            while ti >= self.segments[k].t1:
                k += 1
            v[i] = self.segments[k].v_ref(ti, a_max)
        q = np.cumsum(v) * dt
        i = int(np.argmax(np.abs(q)))
        return float(abs(q[i])), float(t[i])

    def check(self, p: ExperimentParams) -> None:
        """The settings against the plan; a ParameterError says what to change."""
        loop_settling = LOOP_SETTLING / p.loop_bandwidth
        if p.settle_time < loop_settling:
            raise ParameterError(
                f"experiment.settle_time = {p.settle_time:g} s is shorter than the velocity loop needs to settle "
                f"({LOOP_SETTLING:g} / loop_bandwidth = {loop_settling:.3g} s): the holds' means would carry its "
                "transient; raise experiment.settle_time or experiment.loop_bandwidth")
        if p.v_limit < SPEED_MARGIN * p.v_max:
            raise ParameterError(
                f"experiment.v_limit = {p.v_limit:g} rad/s leaves no margin over the sweep's top speed "
                f"v_max = {p.v_max:g} rad/s; raise experiment.v_limit to at least {SPEED_MARGIN * p.v_max:.3g} "
                "rad/s or lower experiment.v_max")
        need = p.J * p.a_max
        if need > 0.5 * p.u_max:
            raise ParameterError(
                f"experiment.u_max = {p.u_max:g} N.m leaves too little for the ramps' acceleration torque "
                f"J a_max = {need:.3g} N.m (at most half of u_max); raise experiment.u_max or lower experiment.a_max")
        travel, when = self.planned_travel(p.a_max)
        if p.q_limit < TRAVEL_MARGIN * travel:
            raise ParameterError(
                f"experiment.q_limit = {p.q_limit:g} rad is below the travel the sweep needs ({travel:.3g} rad "
                f"at t = {when:.3g} s, with a {TRAVEL_MARGIN:g}x margin: {TRAVEL_MARGIN * travel:.3g} rad); raise "
                "experiment.q_limit, or lower experiment.v_max or experiment.window_time")
        if self.duration > p.t_budget:
            raise ParameterError(
                f"the experiment takes {self.duration:.4g} s, over its time budget experiment.t_budget = "
                f"{p.t_budget:g} s; raise experiment.t_budget, or use fewer speeds (experiment.n_speeds) or "
                "shorter windows (experiment.window_time)")


def sweep_speeds(p: ExperimentParams) -> np.ndarray:
    """The sweep's speeds (rad/s), log-spaced from v_min to v_max."""
    return np.geomspace(p.v_min, p.v_max, p.n_speeds)


def tone_frequencies(p: ExperimentParams) -> np.ndarray:
    """The pre-sliding sine frequencies (Hz), log-spaced from f_min to f_max."""
    return np.geomspace(p.f_min, p.f_max, p.n_tones)


def build_plan(p: ExperimentParams) -> Plan:
    """The schedule of the settings p (see the module docstring)."""
    segs: list[Segment] = []
    t, v_prev = 0.0, 0.0
    for k, speed in enumerate(sweep_speeds(p)):
        settle = p.settle_time + p.settle_travel / speed
        window = max(p.window_time, p.window_travel / speed)
        first = speed if k % 2 == 0 else -speed
        for v in (first, -first):
            ramp = abs(v - v_prev) / p.a_max
            t_a = t + ramp + settle
            run_on = settle if v == first else 0.0  # so that the second window retraces the first
            segs.append(Segment(HOLD, t, t_a + window + run_on, v_prev, float(v), window=(t_a, t_a + window)))
            t, v_prev = t_a + window + run_on, float(v)
    end = t + abs(v_prev) / p.a_max + STOP_HOLD
    segs.append(Segment(STOP, t, end, v_prev, 0.0))
    t = end
    segs.append(Segment(REST, t, t + p.presliding_rest))
    t += p.presliding_rest
    for level in (1.0, 0.0, -1.0, 0.0):
        segs.append(Segment(TORQUE_STEP, t, t + p.step_time, level=level))
        t += p.step_time
    for f in tone_frequencies(p):
        periods = max(1, round(f * p.tone_time))
        segs.append(Segment(SINE, t, t + periods / f, level=1.0, frequency=float(f)))
        t += periods / f
    segs.append(Segment(REST, t, t + END_REST))
    return Plan(tuple(segs))
