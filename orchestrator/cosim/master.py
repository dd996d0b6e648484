"""The fixed-step co-simulation master.

One loop for every kind of component (FMUs through fmpy, in-process models, the
hardware adapter). Each communication step n, at t_n:

1. **exchange** outputs to inputs.
   *gauss-seidel* (default): outputs are read in an order derived from the components'
   declared output dependencies, each after the inputs it depends on were set, so a
   direct-feedthrough output (the controller's u) is computed from inputs at t_n and no
   connection adds delay. Outputs that do not depend on any connected input form stage
   0, those depending only on stage-0 values stage 1, and so on; a cycle is an
   algebraic loop and is reported with the variables that form it.
   *jacobi*: standard fixed-step Jacobi: every connected output is sampled first (with
   the inputs still holding the values of t_{n-1}), then every input is set.
2. **record** the time and the selected variables (as exchanged).
3. **do_step(t_n, h)** on every component, in the system's order.

The final point t_N is exchanged and recorded without a step.

A component that owns the clock (``owns_clock``: a rig whose device samples on its own
clock, :class:`.components.Component`) paces the loop and says what time it is: the
loop starts its clock, then each cycle is ros2_control's read / update / write::

    t = device.start_clock(t_0)                  # the first sample
    loop: exchange and record at t               # the sample's outputs in, the controller's u out
          device.write()                         # the command for this sample goes out
          do_step(t, h) on every component
          t = device.read()                      # waits for the next sample: its time
          (samples lost: the others catch up with one more step to t)

so the run's time is the device's sample number times h, lost samples included, and it
ends with the first sample at or after the stop time.
"""
from __future__ import annotations

import logging
import math
import signal
import time as _time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import numpy as np

from . import signals
from .components import Component
from .errors import CosimError, UsageError
from .recording import Recorder
from .schedule import Schedule, build_schedule

ALGORITHMS = ("gauss-seidel", "jacobi")
MIN_STEP = 1e-6  # s
DEFAULT_MAX_STEPS = 10**9  # about a day of the shipped closed loop
TYPICAL_STEP_S = 1e-4  # wall time of one step of the shipped closed loop (for estimates)
log = logging.getLogger("cosim")


@dataclass(frozen=True)
class Connection:
    src: str
    src_var: str
    dst: str
    dst_var: str

    @classmethod
    def parse(cls, text: str) -> "Connection":
        """``"plant.q -> controller.q"``."""
        try:
            a, b = (s.strip() for s in text.split("->"))
            (s, sv), (d, dv) = a.split(".", 1), b.split(".", 1)
        except ValueError:
            raise UsageError(f"connection {text!r} is not 'comp.var -> comp.var'") from None
        return cls(s, sv, d, dv)

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


class AlgebraicLoopError(UsageError):
    """Connected direct-feedthrough outputs form a cycle."""


@dataclass
class _Stage:
    """The connected outputs of one dependency level, per component."""

    gets: list[tuple[Component, object, list[tuple[str, str]]]] = field(default_factory=list)


@dataclass
class RunStats:
    steps: int = 0
    rows: int = 0  # recorded (the steps' starts, and the last point of a completed run)
    wall_time: float = 0.0
    interrupted: bool = False
    signal: int | None = None  # the signal that interrupted the run (SIGINT, SIGTERM)
    error: str | None = None
    realtime: dict | None = None
    time: float | None = None  # the time the run reached (the last recorded point)


class Master:
    def __init__(self, components: Sequence[Component], connections: Iterable[Connection],
                 step: float, algorithm: str = "gauss-seidel", max_steps: int = DEFAULT_MAX_STEPS):
        if algorithm not in ALGORITHMS:
            raise UsageError(f"unknown algorithm {algorithm!r}; use one of {', '.join(ALGORITHMS)}")
        if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
            raise UsageError(f"communication step {step} must be a positive number of seconds")
        if step < MIN_STEP:
            raise UsageError(f"communication step {step:g} s is below {MIN_STEP:g} s: the models' discretizations "
                             "(and the clock's doubles) do not hold there; give --step of at least 1e-6")
        self.max_steps = int(max_steps)
        self.components = list(components)
        self.by_name = {c.name: c for c in self.components}
        if len(self.by_name) != len(self.components):
            raise UsageError("two components have the same name")
        self.connections = list(connections)
        self.step = float(step)
        self.algorithm = algorithm
        self._check_connections()
        self.stages = self._plan()
        clocks = [c for c in self.components if getattr(c, "owns_clock", False)]
        if len(clocks) > 1:
            raise UsageError(f"components {', '.join(c.name for c in clocks)} each own a clock; a run can follow "
                             "one device's clock only")
        self.device = clocks[0] if clocks else None

    # -- planning --------------------------------------------------------------
    def _check_connections(self) -> None:
        driven: dict[tuple[str, str], Connection] = {}
        for c in self.connections:
            for comp, var, causality in ((c.src, c.src_var, "output"), (c.dst, c.dst_var, "input")):
                if comp not in self.by_name:
                    raise UsageError(f"connection {c}: no component {comp!r}; "
                                     f"components: {', '.join(self.by_name)}")
                self.by_name[comp].check_names([var], (causality,))
            key = (c.dst, c.dst_var)
            if key in driven:
                raise UsageError(f"input {c.dst}.{c.dst_var} is driven twice: by {driven[key]} and {c}")
            driven[key] = c

    def _plan(self) -> list[_Stage]:
        # the connected outputs, and for each the connected outputs it depends on
        feeds: dict[tuple[str, str], list[tuple[str, str]]] = defaultdict(list)
        source_of: dict[tuple[str, str], tuple[str, str]] = {}
        for c in self.connections:
            feeds[(c.src, c.src_var)].append((c.dst, c.dst_var))
            source_of[(c.dst, c.dst_var)] = (c.src, c.src_var)
        self._feeds = dict(feeds)
        outputs = list(feeds)
        if self.algorithm == "jacobi":
            level = {o: 0 for o in outputs}
        else:
            deps = {
                o: [source_of[(o[0], i)] for i in self.by_name[o[0]].dependencies(o[1]) if (o[0], i) in source_of]
                for o in outputs
            }
            level = {}
            remaining = dict(deps)
            k = 0
            while remaining:
                ready = [o for o, d in remaining.items() if all(x in level for x in d)]
                if not ready:
                    raise AlgebraicLoopError(
                        "algebraic loop between direct-feedthrough outputs: "
                        + ", ".join(f"{o[0]}.{o[1]}" for o in _cycle(remaining))
                        + "; break it with a component that has no direct feedthrough, or use --algorithm jacobi"
                    )
                for o in ready:
                    level[o] = k
                    del remaining[o]
                k += 1
        self._level = level
        stages: list[_Stage] = []
        for k in range(max(level.values(), default=-1) + 1):
            st = _Stage()
            outs = [o for o in outputs if level[o] == k]
            for comp in self.components:
                mine = [o for o in outs if o[0] == comp.name]
                if mine:
                    st.gets.append((comp, comp.refs([o[1] for o in mine]), mine))
            stages.append(st)
        return stages

    def describe(self) -> str:
        lines = [f"algorithm {self.algorithm}, step {self.step:g} s"]
        for k, st in enumerate(self.stages):
            got = ", ".join(f"{c}.{v}" for _, _, outs in st.gets for c, v in outs)
            lines.append(f"  stage {k}: {got}")
        return "\n".join(lines)

    # -- running ---------------------------------------------------------------
    def initialize(self, start_time: float, stop_time: float | None,
                   start_values: dict[str, dict[str, float]] | None = None) -> None:
        start_values = start_values or {}
        unknown = set(start_values) - set(self.by_name)
        if unknown:
            raise UsageError(f"no component {sorted(unknown)[0]!r}; components: {', '.join(self.by_name)}")
        for comp in self.components:  # a signal here stops at once, but never inside an FMU call (signals.py)
            comp.set_start_values(start_values.get(comp.name, {}))
        for comp in self.components:
            comp.initialize(start_time, stop_time)
        signals.check()

    def schedule(self, record: Sequence[str]) -> Schedule:
        """The phases of one exchange for these recorded "comp.var" names (checked)."""
        seen = set()
        wanted = []
        for full in record:
            if full in seen:
                raise UsageError(f"recorded variable {full!r} is named twice")
            seen.add(full)
            if "." not in full:
                raise UsageError(f"recorded variable {full!r} is not 'component.variable'")
            comp, var = full.split(".", 1)
            if comp not in self.by_name:
                raise UsageError(f"recorded variable {full!r}: no component {comp!r}")
            self.by_name[comp].check_names([var])
            wanted.append((comp, var))
        return build_schedule(self.components, self._feeds, self._level, wanted, self.algorithm == "jacobi")

    def exchange(self, schedule: Schedule) -> Sequence[float]:
        """Move outputs to inputs; returns the recorded values.

        Gauss-Seidel records each value once it is final at t_n (every input it depends on
        set); Jacobi records what was sampled, before the inputs change.
        """
        buf = [0.0] * schedule.n_slots
        for phase in schedule.phases:
            for comp, refs, a, b in phase.gets:
                buf[a:b] = comp.get(refs)
            for comp, refs, values in phase.sets:
                comp.set(refs, values(buf))
        return schedule.record(buf)

    def run(self, start_time: float, stop_time: float, record: Sequence[str] | None = None,
            csv_path=None, progress: Callable[[float], None] | None = None,
            pacer=None, keep: bool = True, sink: Callable[[np.ndarray], None] | None = None, tap=None
            ) -> tuple[np.ndarray, RunStats]:
        """Step from start_time to stop_time (after :meth:`initialize`).

        ``record``: "comp.var" names (default: every output). ``keep=False``: the rows
        go to the file and the ``sink`` only (memory independent of the run's length;
        the array returned holds the last rows); ``sink`` gets every recorded row once,
        in blocks (:class:`.recording.Recorder`). Returns the recorded
        structured array and run statistics; on Ctrl-C the rows so far are returned
        (``stats.interrupted``); a component failure raises a CosimError (an FMIError
        for an FMI call) that carries them (``result``, ``stats``, ``time``).
        """
        n = self.step_count(start_time, stop_time)
        if pacer is not None and self.device is not None:
            raise UsageError(f"component {self.device.name!r} owns the clock; a run on it cannot be paced as well")
        names = list(record) if record is not None else [
            f"{c.name}.{o}" for c in self.components for o in c.outputs()]
        schedule = self.schedule(names)
        recorder = self._recorder(names, csv_path, keep, sink)
        if tap is not None:
            tap.begin(names, start_time, stop_time, self.step)
        stats = RunStats()
        failure: CosimError | None = None
        t0 = _time.perf_counter()
        clock = {"t": start_time}
        loop = self._device_loop if self.device is not None else self._loop
        try:
            with signals.scope(), signals.deferred(reraise=False):  # stop between two steps, never inside
                loop(start_time, n, schedule, recorder, stats, clock, progress, pacer, tap)
        except signals.Stopped as exc:  # a safe point outside the loop's own check (the pacer's sleep)
            stats.interrupted, stats.signal = True, exc.signum
        except KeyboardInterrupt:
            stats.interrupted, stats.signal = True, signal.SIGINT
        except CosimError as exc:  # typed (an FMIError keeps its function and status): re-raised below
            failure = exc
        except Exception as exc:  # a model error inside an in-process component
            failure = CosimError(f"{type(exc).__name__}: {exc}")
            failure.__cause__ = exc
        finally:
            if stats.time is None:  # the fixed-step loop: the steps done (a device's loop sets it)
                stats.time = start_time + stats.steps * self.step
            try:
                recorder.close()
            except CosimError as exc:  # the last flush failed (a full disk): the run failed
                failure = failure or exc
            stats.wall_time = _time.perf_counter() - t0
            stats.rows = recorder.rows
            if pacer is not None:
                stats.realtime = pacer.report()
        result = recorder.result()
        if failure is not None:  # what was recorded up to the failure travels with it
            t = clock["t"]
            stats.error = f"at t = {t:.6g} s: {failure}"
            failure.result, failure.stats, failure.time = result, stats, t
            raise failure
        return result, stats

    @staticmethod
    def _recorder(names, csv_path, keep, sink) -> Recorder:
        try:
            return Recorder(names, csv_path, keep=keep, sink=sink)
        except OSError as exc:
            raise UsageError(f"cannot write {csv_path}: {exc.strerror or exc}") from None

    def step_count(self, start_time: float, stop_time: float) -> int:
        """The number of steps from start to stop, checked (whole, finite, not absurd)."""
        if not (math.isfinite(stop_time) and stop_time >= start_time):
            raise UsageError(f"stop time {stop_time} must be finite and not before the start time {start_time}")
        steps = (stop_time - start_time) / self.step
        if not math.isfinite(steps):
            raise UsageError(f"--stop-time {stop_time:g} s with --step {self.step:g} s is more steps than can be "
                             "counted; give a shorter run")
        if steps > self.max_steps:
            days = steps * TYPICAL_STEP_S / 86400
            raise UsageError(f"--stop-time {stop_time:g} s with --step {self.step:g} s is {steps:.3g} steps (about "
                             f"{days:.3g} days at {TYPICAL_STEP_S * 1e6:g} us a step), more than the limit of "
                             f"{self.max_steps:g}; if you mean it, raise --max-steps")
        n = int(round(steps))
        if n < 1 and stop_time > start_time:
            raise UsageError(f"stop time {stop_time} is shorter than one step ({self.step:g} s)")
        if abs(steps - n) > 1e-9 * max(1.0, steps):
            raise UsageError(f"the run from {start_time:g} s to {stop_time:g} s is not a whole number of "
                             f"{self.step:g} s steps; choose a stop time that is")
        return n

    def _loop(self, start_time, n, schedule, recorder, stats, clock, progress, pacer, tap=None) -> None:
        """The n steps: exchange and record at t_k, then every do_step; the last point without a step."""
        h = self.step
        if pacer is not None:
            pacer.start(start_time)
        watch = _CostWatch(n)
        for k in range(n):
            if signals.requested():  # SIGINT/SIGTERM: stop between two steps, never inside an FMU call
                stats.interrupted, stats.signal = True, signals.requested()
                return
            t = clock["t"] = start_time + k * h
            if pacer is not None:
                pacer.wait(t)  # the step starts (and samples) at its deadline
            row = recorder.append(t, self.exchange(schedule))
            if tap is not None:
                tap.row(row)
            for comp in self.components:
                comp.do_step(t, h)
            recorder.maybe_flush()  # after the step's calls: in a rig's cycle, after the command went out
            stats.steps = k + 1
            if progress is not None:
                progress(t + h)
            if not k & 255:
                watch.look(k + 1)
        t = clock["t"] = start_time + n * h
        row = recorder.append(t, self.exchange(schedule))
        if tap is not None:
            tap.row(row)

    def _device_loop(self, start_time, n, schedule, recorder, stats, clock, progress, pacer, tap) -> None:
        """The cycles on a device's clock (module docstring): from its first sample to the
        first at or after start_time + n h."""
        h, device = self.step, self.device
        others = [c for c in self.components if c is not device]
        stop = start_time + n * h - 1e-9 * h
        watch = _CostWatch(n)
        t = clock["t"] = device.start_clock(start_time)
        while True:
            row = recorder.append(t, self.exchange(schedule))
            if tap is not None:
                tap.row(row)
            stats.time = t
            if t >= stop:
                return
            if signals.requested():  # SIGINT/SIGTERM: between two cycles, never inside a call
                stats.interrupted, stats.signal = True, signals.requested()
                return
            device.write()
            for comp in self.components:
                comp.do_step(t, h)
            recorder.maybe_flush()  # after the command went out
            stats.steps += 1
            t_next = device.read()
            if t_next > t + h * (1 + 1e-9):  # samples lost: the others follow the device's clock
                for comp in others:
                    comp.do_step(t + h, t_next - t - h)
            t = clock["t"] = t_next
            if progress is not None:
                progress(t)
            if not stats.steps & 255:
                watch.look(stats.steps)

    def close(self) -> None:
        with signals.deferred():  # every component closed before a signal stops the command
            for comp in self.components:
                try:
                    comp.close()
                except Exception:  # closing must not mask the original error
                    pass


class _CostWatch:
    """Once, after a few seconds: warn (one line) when the run, at its pace, would take hours."""

    def __init__(self, n: int, after_s: float = 3.0, hours: float = 1.0):
        self.n, self.after_s, self.limit_s = n, after_s, hours * 3600
        self.t0 = _time.perf_counter()
        self.done = False

    def look(self, steps: int) -> None:
        if self.done:
            return
        elapsed = _time.perf_counter() - self.t0
        if elapsed < self.after_s:
            return
        self.done = True
        total = elapsed / steps * self.n
        if total > self.limit_s:
            log.warning("at this pace the run takes about %.3g h more (%.3g ms a step); Ctrl-C stops it and keeps "
                        "what was recorded", (total - elapsed) / 3600, elapsed / steps * 1e3)


def _cycle(deps: dict) -> list:
    """One cycle in a dependency graph with no ready node."""
    node = next(iter(deps))
    seen: list = []
    while node not in seen:
        seen.append(node)
        node = next(d for d in deps[node] if d in deps)
    return seen[seen.index(node):]
