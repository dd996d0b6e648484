"""The hardware-in-the-loop adapter: a real rig in the plant's place.

:class:`BallScrewRig` implements the model contract (fmus.models.contract) with the
plant's interface (input ``u``; outputs ``q``, ``q_dot``, ``u_applied`` and what the rig
reports), so a system swaps the plant FMU for the rig by configuration and the master
steps the controller and estimator FMUs around it as before. What it does, once, for
every backend (hardware.backends):

- torque -> DAC code with the rig's constants (the plant's own Actuator); counter
  register -> position with the plant's CounterUnwrapper and Encoder resolution (zeroed
  at the first sample, as an incremental encoder is); the same VelocityObserver as the
  plant model, driven by the torque the DAC code delivers;
- the device owns the sample clock: ``update`` sends the command for the sample just
  read, and the next read of an output waits for the next sample, so the controller's
  and the estimator's steps run while the rig's period elapses;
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
from typing import Callable

import numpy as np

from fmus.models.contract import Input, Model, Output
from fmus.models.instance import ModelInstance
from fmus.models.paper import inertia
from fmus.models.params import Params, group, param
from fmus.models.sensors import Actuator, ActuatorParams, CounterUnwrapper, EncoderParams
from fmus.models.velocity import VelocityObserver, VelocityObserverParams
from orchestrator.cosim.components import ModelComponent
from orchestrator.cosim.errors import CosimError, UsageError

from .device import RigBackend, RigFault, Sample
from .dcp import RigStatus

log = logging.getLogger(__name__)

__all__ = ["RigParams", "BallScrewRig", "RigComponent", "TimingMonitor", "OVERRUN_POLICIES"]

WARN, HOLD, ABORT = 0, 1, 2
OVERRUN_POLICIES = {"warn": WARN, "hold": HOLD, "abort": ABORT}
HISTOGRAM_EDGES_MS = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)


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
        if not self.actuator.dac_bits:
            from fmus.models.errors import ParameterError
            raise ParameterError("RigParams.dac_bits = 0: a rig has a real DAC; give its resolution (e.g. 12)")
        if not self.encoder.counts_per_rev:
            from fmus.models.errors import ParameterError
            raise ParameterError("RigParams.counts_per_rev = 0: a rig has a real encoder; give its counts per "
                                 "revolution after x4 decoding (e.g. 40000)")


class TimingMonitor:
    """Cycle time and lateness of every sample, kept in preallocated arrays."""

    def __init__(self, period: float, capacity: int = 1 << 16):
        self.period = period
        self.cycle = np.zeros(capacity)     # s, sample arrival -> command sent
        self.lateness = np.zeros(capacity)  # s, arrival against the rig's clock (min over the run = 0)
        self.n = 0
        self.misses = 0          # commands the rig did not have in force at the next sample
        self.consecutive = 0
        self.skipped = 0         # samples dropped by the hold policy
        self._offset: int | None = None  # host ns - rig ns at the earliest arrival
        self.tap = None          # the live scope's: each sample's timing once its command went out

    def arrival(self, s: Sample) -> None:
        offset = s.arrival_ns - s.rig_time_ns
        if self._offset is None or offset < self._offset:
            self._offset = offset  # the fastest arrival defines zero lateness
        if self.n == len(self.cycle):
            self.cycle = np.concatenate([self.cycle, np.zeros_like(self.cycle)])
            self.lateness = np.concatenate([self.lateness, np.zeros_like(self.lateness)])
        self.lateness[self.n] = (offset - self._offset) * 1e-9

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
            "misses": self.misses, "skipped": self.skipped,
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
    inputs = (Input("u", "N.m", "torque command (before DAC quantization and saturation)"),)
    outputs = (
        Output("q", "rad", "measured position (encoder count times 2 pi / counts_per_rev, zeroed at start)"),
        Output("q_dot", "rad/s", "velocity estimate (observer on encoder and applied torque)"),
        Output("u_applied", "N.m", "torque the DAC code delivers"),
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
        def make(params, start_time=0.0):
            rig = cls.__new__(cls)
            rig.backend = backend
            Model.__init__(rig, params, start_time=start_time)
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
        self._pending = False
        self._first = None
        self._still = (None, 0)  # (count, rig time in ns) since which the count is unchanged under a large command

    def open(self, period: float) -> None:
        """Connect and configure at this sample period (the clock starts at the first read)."""
        self.backend.open(period, self.params.sample_timeout)
        self.timing = TimingMonitor(period)

    def _start(self) -> None:
        """Start the rig's clock: when everything else is ready, at the first read; the
        first sample defines q0."""
        first = self.backend.start(self.params.sample_timeout)
        p = self.params
        self.unwrapper = CounterUnwrapper(p.encoder.counter_bits, first.register, 0)
        self.observer = VelocityObserver(p.velocity, self.timing.period, J=p.J, q0=p.q0)
        self._take(first)

    def close(self) -> None:
        """The safe state, then disconnect (never raises; safe to call twice)."""
        self.backend.safe()
        self.backend.close()

    # -- the contract ---------------------------------------------------------------------
    def _output(self, t, u):
        if self._pending:  # the step's sample: the rig's clock decides when it comes
            self._receive()
        elif self._first is None:
            self._start()
            self._first = self.sample
        s = self.sample
        return self.Outputs(self.q, self.q_dot, self.u_applied, float(s.status), float(s.sample),
                            s.rig_time_ns * 1e-9, self.timing.lateness[self.timing.n], float(self.timing.misses),
                            float(self.lost))

    def _update(self, t, u, dt):
        if self.timing is None:
            raise CosimError("the rig was not started")
        if abs(dt - self.timing.period) > 1e-9 * self.timing.period:
            raise UsageError(f"the system steps by {dt:g} s but the rig samples every {self.timing.period:g} s; "
                             f"run with --step {self.timing.period:g}")
        if self._pending:
            self._receive()
        elif self._first is None:
            self._start()
            self._first = self.sample
        self.code = self.actuator.code(u[0])
        self.u_applied = self.code * self.actuator.params.lsb_torque
        self.backend.write(self.code, True, self.sample.sample)
        self.timing.sent(self.sample.arrival_ns, _now())
        self.observer.predict(self.u_applied, dt)
        self._pending = True

    # -- samples ----------------------------------------------------------------------------
    def _receive(self) -> None:
        p = self.params
        skipped = 0
        if p.overrun == HOLD:  # behind: drop what is queued, answer the newest sample
            s, skipped = self.backend.read_latest(p.sample_timeout)
            self.timing.skipped += skipped
        else:
            s = self.backend.read(p.sample_timeout)
        self._pending = False
        on_time = s.applied_for == self.sample.sample
        lost = (s.sample - self.sample.sample - 1) & 0xFFFFFFFF  # by the rig's sample counter
        lost = 0 if lost >= 0x80000000 else lost - skipped
        self.lost += lost
        if p.max_lost and lost > p.max_lost:
            raise RigFault(f"the link to the rig lost {lost} samples in a row before sample {s.sample} "
                           f"(max_lost {p.max_lost}); stopped in the safe state; check the link")
        self._take(s)
        if not on_time:
            self._missed(s)
        else:
            self.timing.consecutive = 0

    def _take(self, s: Sample) -> None:
        p = self.params
        self.sample = s
        self.timing.arrival(s)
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
        return r


def _now() -> int:
    import time

    return time.monotonic_ns()


class RigComponent(ModelComponent):
    """The rig as a master component: a ModelInstance of BallScrewRig on a backend,
    sampled every ``step`` seconds (the system's communication step)."""

    def __init__(self, name: str, backend: RigBackend, step: float, tap=None):
        self.backend = backend
        self.step = step
        self.tap = tap  # the live scope's (orchestrator.scope), or None
        super().__init__(name, BallScrewRig)
        self.instance = ModelInstance(BallScrewRig, factory=BallScrewRig.factory(backend))

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        super().initialize(start_time, stop_time)
        self.instance.model.open(self.step)
        self.instance.model.timing.tap = self.tap

    def timing_report(self) -> dict:
        return self.instance.model.timing_report() if self.instance.model is not None else {}

    def close(self) -> None:
        model = self.instance.model
        if model is not None:
            model.close()
        else:
            self.backend.safe()
            self.backend.close()
