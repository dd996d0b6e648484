"""The hardware-in-the-loop adapter: a real rig in the plant's place.

:class:`BallScrewRig` implements the model contract (fmus.models.contract) and offers the
plant's interface (:data:`fmus.models.plant.PLANT_INTERFACE`, declared once beside the
plant model: input ``u``; outputs ``q``, ``q_dot``, ``u_applied``) plus what the rig reports,
so a system swaps the plant FMU for the rig by configuration and the master steps the
controller and estimator FMUs around it as before. What it does, once, for every
backend (hardware.backends):

- torque -> DAC code with the rig's constants (the plant's own Actuator); counter
  register -> position with the plant's CounterUnwrapper and Encoder resolution (zeroed
  at the first sample, as an incremental encoder is); the same VelocityObserver as the
  plant model, driven by the torque the DAC code delivers;
- the device owns the sample clock, and the cycle's I/O is two explicit steps, as
  ros2_control's read() and write(): :meth:`BallScrewRig.read` waits for the next
  sample, :meth:`BallScrewRig.write` sends the command for it; ``_output`` only reports
  and ``_update`` only moves the observer. :class:`RigComponent` gives them to the
  master, which then runs on the rig's clock (its time is the rig's sample number times
  the step, lost samples included);
- stale samples: when the newest sample has been older than ``max_sample_age`` for
  ``sample_timeout`` (as long as the host tolerates no sample at all) and is not
  catching up, the run stops (the controller would act on old measurements);
- deadline monitoring: a command is on time when the next sample says it was in force
  (``applied_for``); cycle time (sample in -> command out) and lateness (sample arrival
  against the rig's clock) percentiles and a histogram; an overrun policy (warn, hold:
  resynchronise on the newest sample, abort);
- soft position and velocity limits, a host watchdog (no sample within
  ``sample_timeout``), lost samples by the rig's sample counter;
- an encoder-loss guard: a command of at least ``stall_torque`` held for ``stall_time``
  with no change of the encoder count stops the run. A soft limit cannot see motion the
  encoder does not report: with a frozen count the controller's command grows while
  the real axis runs away (with the virtual rig's ``--fault stuck``: 0.45 rad in 0.5 s,
  then the hardware limit switch). A free axis at rest under 0.5 N m, 4.5 times the
  break-away torque, moves a count (0.16 mrad) in 14 ms (J q'' = 0.5 - 0.11 N m); the
  guard waits 0.1 s;
- the safe state (0 V, amplifier disabled) on every way out: :meth:`BallScrewRig.close`
  is called by the component on success, errors and signals; the rig's own watchdog
  covers a host that dies.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Callable

import numpy as np

from fmus.models.contract import Model, Output
from fmus.models.instance import ModelInstance
from fmus.models.paper import inertia
from fmus.models.params import Params, group, param
from fmus.models.plant import PLANT_INTERFACE
from fmus.models.sensors import Actuator, ActuatorParams, CounterUnwrapper, EncoderParams
from fmus.models.velocity import VelocityObserver, VelocityObserverParams
from orchestrator.cosim.components import ModelComponent
from orchestrator.cosim.errors import CosimError, UsageError

from .device import RigBackend, RigFault, RigStatus, Sample

log = logging.getLogger(__name__)

__all__ = ["RigParams", "BallScrewRig", "RigComponent", "TimingMonitor", "OVERRUN_POLICIES", "MEASURED"]

WARN, HOLD, ABORT = 0, 1, 2
OVERRUN_POLICIES = {"warn": WARN, "hold": HOLD, "abort": ABORT}
HISTOGRAM_EDGES_MS = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
#: the plant's outputs a rig measures: its interface (the rest only a simulation knows)
MEASURED = PLANT_INTERFACE.output_names
#: how fast the rig's clock may drift from the host's before its samples look later
#: and later: 1e-3 s/s (1000 ppm), ten times a poor crystal's tolerance
CLOCK_DRIFT = 1e-3
MASK32 = 0xFFFFFFFF


@dataclasses.dataclass(frozen=True)
class RigParams(Params):
    """The rig as the host sees it: the plant's actuator, encoder and observer fields
    (same names), plus limits and timing."""

    J: float = inertia("inertia the velocity observer assumes")
    actuator: ActuatorParams = group(ActuatorParams)
    encoder: EncoderParams = group(EncoderParams)
    velocity: VelocityObserverParams = group(VelocityObserverParams, names={"omega": "velocity_bandwidth"})
    q0: float = param(0.0, "rad", "position at the first sample (the incremental encoder is zeroed there)")
    q_limit: float = param(10.0, "rad", "soft position limit: |q - q0| beyond it stops the run (safe state)", gt=0.0)
    q_dot_limit: float = param(5.0, "rad/s", "soft velocity limit: |q_dot| beyond it stops the run", gt=0.0)
    sample_timeout: float = param(0.05, "s", "host watchdog: no sample for this long stops the run", gt=0.0, le=10.0)
    max_sample_age: float = param(0.005, "s", "stale samples: the newest sample older than this, for sample_timeout "
                                  "without catching up, stops the run (0: never); 5 ms costs the loop 17 degrees "
                                  "of phase at 60 rad/s", ge=0.0, le=10.0)
    overrun: int = param(WARN, "1", "on a missed deadline: 0 warn (count), 1 hold (resynchronise on the newest "
                         "sample), 2 abort (safe state, exit)", ge=0, le=2, integer=True)
    max_misses: int = param(0, "1", "stop the run after this many missed deadlines in a row (0: never)",
                            ge=0, le=2**31 - 1, integer=True)
    max_lost: int = param(10, "1", "stop the run when more than this many samples in a row are lost (0: never)",
                          ge=0, le=2**31 - 1, integer=True)
    stall_torque: float = param(0.5, "N.m", "encoder-loss guard: a command at least this large, held stall_time "
                                "with no change of the encoder count, stops the run (above any holding torque)",
                                gt=0.0)
    stall_time: float = param(0.1, "s", "encoder-loss guard: how long a command of at least stall_torque may go "
                              "with no change of the encoder count (0: never stop)", ge=0.0, le=60.0)

    def _check_relations(self) -> None:
        from fmus.models.errors import ParameterError

        if not self.actuator.dac_bits:
            raise ParameterError("RigParams.dac_bits = 0: a rig has a real DAC; give its resolution (e.g. 12)")
        if not self.encoder.counts_per_rev:
            raise ParameterError("RigParams.counts_per_rev = 0: a rig has a real encoder; give its counts per "
                                 "revolution after x4 decoding (e.g. 40000)")


class TimingMonitor:
    """Cycle time and lateness of every sample, kept in preallocated arrays.

    Lateness is a sample's arrival (host clock) against its sampling instant (rig
    clock), less the smallest such offset seen: the fastest arrival defines zero. The
    zero may rise at CLOCK_DRIFT (a rig whose crystal runs slow against the host's), so
    a drifting clock does not read as samples getting older.
    """

    def __init__(self, period: float, capacity: int = 1 << 16):
        self.period = period
        self.cycle = np.zeros(capacity)     # s, sample arrival -> command sent
        self.lateness = np.zeros(capacity)  # s, arrival against the rig's clock (min over the run = 0)
        self.n = 0
        self.misses = 0          # commands the rig did not have in force at the next sample
        self.consecutive = 0
        self.skipped = 0         # samples dropped by the hold policy
        self.max_newest_age = 0.0  # s, the oldest the newest sample has been
        self._zero: float | None = None  # ns, host - rig clock at zero lateness
        self._last_rig_ns = 0
        self.tap = None          # the live scope's: each sample's timing once its command went out

    def arrival(self, s: Sample) -> float:
        """Record a sample's lateness (s) and return it."""
        offset = s.arrival_ns - s.rig_time_ns
        if self._zero is None:
            self._zero = offset
        else:  # the lower envelope, rising no faster than a drifting clock
            self._zero = min(offset, self._zero + CLOCK_DRIFT * max(0, s.rig_time_ns - self._last_rig_ns))
        self._last_rig_ns = s.rig_time_ns
        if self.n == len(self.cycle):
            self.cycle = np.concatenate([self.cycle, np.zeros_like(self.cycle)])
            self.lateness = np.concatenate([self.lateness, np.zeros_like(self.lateness)])
        late = (offset - self._zero) * 1e-9
        self.lateness[self.n] = late
        return late

    def sent(self, arrival_ns: int, now_ns: int) -> None:
        self.cycle[self.n] = (now_ns - arrival_ns) * 1e-9
        self.n += 1
        if self.tap is not None:
            self.tap.sample(self.lateness[self.n - 1], self.cycle[self.n - 1], self.misses)

    def report(self) -> dict:
        """p50/p99/max of cycle time and lateness (ms), a histogram, misses and losses."""
        n = max(self.n, 1)
        cyc, late = self.cycle[:n] * 1e3, self.lateness[:n] * 1e3
        edges = (0.0, *HISTOGRAM_EDGES_MS, math.inf)

        def summary(x):
            return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}

        return {
            "samples": self.n, "period_ms": self.period * 1e3,
            "cycle_ms": summary(cyc), "lateness_ms": summary(late),
            "histogram_ms": {"edges": [e for e in edges[1:-1]],
                             "cycle": np.histogram(cyc, edges)[0].tolist(),
                             "lateness": np.histogram(late, edges)[0].tolist()},
            "misses": self.misses, "skipped": self.skipped, "max_newest_age_ms": self.max_newest_age * 1e3,
        }


def format_timing(r: dict) -> str:
    c, l = r["cycle_ms"], r["lateness_ms"]
    return (f"rig timing: {r['samples']} samples of {r['period_ms']:g} ms; cycle p50 {c['p50']:.3f} ms, "
            f"p99 {c['p99']:.3f} ms, max {c['max']:.3f} ms; lateness p50 {l['p50']:.3f} ms, p99 {l['p99']:.3f} ms, "
            f"max {l['max']:.3f} ms; {r['misses']} missed deadlines, {r.get('lost', 0)} lost samples, "
            f"{r['skipped']} skipped")


class BallScrewRig(Model):
    """The rig behind the plant's interface (construct with :meth:`factory`)."""

    identifier = "BallScrewRig"
    description = "A real (or virtual) ball-screw rig in the plant's place: DAC out, encoder in"
    Params = RigParams
    interface = PLANT_INTERFACE
    inputs = PLANT_INTERFACE.inputs
    outputs = PLANT_INTERFACE.outputs + (
        Output("status", "1", "the rig's status bits (1 watchdog, 2 limit, 4 amplifier on, 8 fault)"),
        Output("sample", "1", "the rig's sample counter"),
        Output("rig_time", "s", "the rig's clock at the sample"),
        Output("lateness", "s", "this sample's arrival against the rig's clock"),
        Output("misses", "1", "missed deadlines so far"),
        Output("lost", "1", "lost samples so far"),
    )

    backend: RigBackend  # set by factory()

    @classmethod
    def factory(cls, backend: RigBackend) -> Callable:
        """``(params, start_time) -> BallScrewRig`` on this backend, for ModelInstance."""
        def make(params, start_time=0.0, step=1e-3):
            rig = cls.__new__(cls)
            rig.backend = backend
            Model.__init__(rig, params, start_time=start_time, step=step)
            return rig
        return make

    # -- life cycle -------------------------------------------------------------------
    def _reset(self) -> None:
        p = self.params
        self.actuator = Actuator(p.actuator)
        self.resolution = p.encoder.resolution
        self.u_applied = 0.0
        self.code = 0
        self.lost = 0
        self.timing: TimingMonitor | None = None
        self.sample: Sample | None = None
        self._stale_since: int | None = None  # host ns since which the newest sample is older than max_sample_age
        self._stale_first = 0.0  # s, the age of the newest sample when the stale episode began
        self._still = (None, 0)  # (count, rig time in ns) since which the count is unchanged under a large command

    def open(self, period: float) -> None:
        """Connect and configure at this sample period (the clock does not run yet)."""
        self.backend.open(period, self.params.sample_timeout)
        self.timing = TimingMonitor(period)

    def start(self) -> Sample:
        """Start the rig's clock; its first sample defines q0 (the encoder's zero)."""
        if self.timing is None:
            raise CosimError("the rig was not opened")
        first = self.backend.start(self.params.sample_timeout)
        p = self.params
        self.unwrapper = CounterUnwrapper(p.encoder.counter_bits, first.register, 0)
        self.observer = VelocityObserver(p.velocity, self.timing.period, J=p.J, q0=p.q0)
        self._take(first, self.timing.arrival(first))
        return first

    def close(self) -> None:
        """The safe state, then disconnect (never raises; safe to call twice)."""
        self.backend.safe()
        self.backend.close()

    # -- the cycle: read, (the others compute), write ---------------------------------------
    def read(self) -> int:
        """Wait for the rig's next sample (the newest one under the hold policy) and take
        it; returns how many sample periods have passed since the last one (1, more when
        samples were lost or skipped)."""
        p = self.params
        skipped = 0
        if p.overrun == HOLD:  # behind: drop what is queued, answer the newest sample
            s, skipped = self.backend.read_latest(p.sample_timeout)
            self.timing.skipped += skipped
        else:
            s = self.backend.read(p.sample_timeout)
        answered = self.sample.sample
        elapsed = (s.sample - answered) & MASK32
        if not 0 < elapsed < 0x80000000:
            raise RigFault(f"the rig's sample counter went from {answered} to {s.sample}: it must count up by one "
                           "per sample; stopped in the safe state")
        lost = elapsed - 1 - skipped  # by the rig's sample counter, less what the hold policy dropped on purpose
        self.lost += lost
        if p.max_lost and lost > p.max_lost:
            raise RigFault(f"the link to the rig lost {lost} samples in a row before sample {s.sample} "
                           f"(max_lost {p.max_lost}); stopped in the safe state; check the link")
        if elapsed > 1:  # the observer predicts on over the samples that did not come
            self.observer.predict(self.u_applied, (elapsed - 1) * self.timing.period)
        age = self.timing.arrival(s)
        self._check_stale(s, age)
        self._take(s, age)
        if s.applied_for != answered:
            self._missed(s)
        else:
            self.timing.consecutive = 0
        return elapsed

    def write(self, u: float) -> None:
        """Send the command for the sample just read: torque u as a DAC code, amplifier on."""
        self.code = self.actuator.code(u)
        self.u_applied = self.code * self.actuator.params.lsb_torque
        self.backend.write(self.code, True, self.sample.sample)
        self.timing.sent(self.sample.arrival_ns, time.monotonic_ns())

    # -- the contract ---------------------------------------------------------------------
    def _output(self, t, u):
        s, timing = self.sample, self.timing
        if s is None:
            raise CosimError("the rig's outputs were read before its clock started")
        return self.Outputs(self.q, self.q_dot, self.u_applied, float(s.status), float(s.sample),
                            s.rig_time_ns * 1e-9, timing.lateness[timing.n], float(timing.misses), float(self.lost))

    def _update(self, t, u, dt):
        period = self.timing.period if self.timing is not None else None
        if period is None or self.sample is None:
            raise CosimError("the rig was not started")
        if abs(dt - period) > 1e-9 * period:
            raise UsageError(f"the system steps by {dt:g} s but the rig samples every {period:g} s; "
                             f"run with --step {period:g}")
        self.observer.predict(self.u_applied, dt)

    # -- samples ----------------------------------------------------------------------------
    def _take(self, s: Sample, age: float) -> None:
        p = self.params
        self.sample = s
        count = self.unwrapper.update(s.register)
        self.q = p.q0 + count * self.resolution
        self.q_dot = self.observer.correct(self.q)
        self._check_stall(count, s)
        if s.status & RigStatus.FAULT or s.status & RigStatus.LIMIT:
            raise RigFault(f"the rig reports {'a fault' if s.status & RigStatus.FAULT else 'a limit switch'} at "
                           f"sample {s.sample} (status 0x{s.status:04x}); stopped in the safe state")
        if s.status & RigStatus.WATCHDOG_TRIPPED:
            raise RigFault(f"the rig's watchdog tripped (no command in time) at sample {s.sample}; it holds 0 V")
        if abs(self.q - p.q0) > p.q_limit:
            raise RigFault(f"position limit: q = {self.q:.4g} rad is beyond q0 +- {p.q_limit:g} rad at sample "
                           f"{s.sample}; stopped in the safe state (raise plant.q_limit if the travel allows)")
        if abs(self.q_dot) > p.q_dot_limit:
            raise RigFault(f"velocity limit: q_dot = {self.q_dot:.4g} rad/s is beyond +-{p.q_dot_limit:g} rad/s at "
                           f"sample {s.sample}; stopped in the safe state")

    def _check_stale(self, s: Sample, age: float) -> None:
        """Stale samples: the newest sample the host has (this one, less one period for
        each newer one already queued behind it) older than max_sample_age, for as long
        as the host watchdog tolerates no sample at all (sample_timeout), by the host's
        clock, without catching up. Not stale: a host that fell behind (it
        has fresh samples queued: its own deadlines are the misses), and a rig that was
        held up and sends what it owes back to back: each sample is fresher, and once one
        is half a period fresher than the first of the episode the episode starts again. A lag that grows or stays (a delay can only add lateness, never take it
        away) does not get fresher, and stops the run."""
        p = self.params
        newest = age - self.backend.pending() * self.timing.period
        self.timing.max_newest_age = max(self.timing.max_newest_age, newest)
        if not p.max_sample_age or newest <= p.max_sample_age:
            self._stale_since = None
            return
        if self._stale_since is None or newest < self._stale_first - 0.5 * self.timing.period:
            self._stale_since, self._stale_first = s.arrival_ns, newest
        stale_for = (s.arrival_ns - self._stale_since) * 1e-9
        if stale_for >= p.sample_timeout:
            raise RigFault(f"stale samples: the rig's newest sample has been older than {p.max_sample_age * 1e3:g} ms "
                           f"for {stale_for * 1e3:.3g} ms (sample {s.sample} arrived {newest * 1e3:.3g} ms after its "
                           "sampling instant); stopped in the safe state; the rig or the link delivers late "
                           "(plant.max_sample_age sets the bound, 0 turns the check off)")

    def _check_stall(self, count: int, s: Sample) -> None:
        """The encoder-loss guard; ``self.u_applied`` is the command in force over the
        period that ended with sample s."""
        p = self.params
        if count != self._still[0] or abs(self.u_applied) < p.stall_torque:
            self._still = (count, s.rig_time_ns)
        elif p.stall_time and s.rig_time_ns - self._still[1] >= round(p.stall_time * 1e9):
            held = (s.rig_time_ns - self._still[1]) * 1e-9
            raise RigFault(f"encoder stalled: the count has not changed for {held:.3g} s while the command stayed at "
                           f"|u| >= {p.stall_torque:g} N m (u = {self.u_applied:+.3g} N m at sample {s.sample}); "
                           "stopped in the safe state; check the encoder's cable and supply (an axis held against "
                           "a load: raise plant.stall_torque above its holding torque; plant.stall_time = 0 turns "
                           "the guard off)")

    def _missed(self, s: Sample) -> None:
        timing, p = self.timing, self.params
        timing.misses += 1
        timing.consecutive += 1
        message = (f"deadline missed: at sample {s.sample} the rig still applied the command for sample "
                   f"{s.applied_for}")
        if p.overrun == ABORT or (p.max_misses and timing.consecutive >= p.max_misses):
            raise RigFault(f"{message}; stopped (overrun policy {'abort' if p.overrun == ABORT else 'max_misses'})")
        if timing.misses <= 10 or timing.misses % 1000 == 0:
            log.warning("%s (%d so far)", message, timing.misses)

    def timing_report(self) -> dict:
        r = self.timing.report() if self.timing is not None else {}
        r["lost"] = self.lost
        r["late_on_device"] = getattr(self.backend, "late", 0)  # samples the device itself reported late
        r["backend"] = self.backend.url
        r["device_clock"] = self.backend.owns_clock
        r["max_sample_age_ms"] = self.params.max_sample_age * 1e3
        return r


class RigComponent(ModelComponent):
    """The rig as a master component: a ModelInstance of BallScrewRig on a backend,
    sampled every ``step`` seconds (the system's communication step). It owns the
    run's clock (:class:`orchestrator.cosim.components.Component`): the master calls
    :meth:`start_clock`, then per cycle :meth:`write` and :meth:`read`."""

    owns_clock = True

    def __init__(self, name: str, backend: RigBackend, step: float, tap=None):
        self.backend = backend
        self.step = step
        self.tap = tap  # the live scope's (orchestrator.scope), or None
        super().__init__(name, BallScrewRig)
        self.instance = ModelInstance(BallScrewRig, factory=BallScrewRig.factory(backend))
        self._t0 = 0.0
        self._n = 0  # sample periods since the first sample

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        super().initialize(start_time, stop_time)
        self.instance.model.open(self.step)
        self.instance.model.timing.tap = self.tap

    def start_clock(self, t0: float) -> float:
        """Start the rig; its first sample is at t0."""
        self.instance.model.start()
        self.instance.invalidate()
        self._t0, self._n = t0, 0
        return t0

    def read(self) -> float:
        """The next sample, and its time: t0 + the periods since the first sample."""
        self._n += self.instance.model.read()
        self.instance.invalidate()
        # here, once per cycle, the sample (model.sample) and its timing (model.timing) are known
        return self._t0 + self._n * self.step

    def write(self) -> None:
        """The command for the sample read, from the input u the master has just set."""
        self.instance.model.write(self.instance.u[0])

    def timing_report(self) -> dict:
        return self.instance.model.timing_report() if self.instance.model is not None else {}

    def close(self) -> None:
        model = self.instance.model
        if model is not None:
            model.close()
        else:
            self.backend.safe()
            self.backend.close()
