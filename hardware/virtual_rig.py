"""The virtual rig: the plant model behind a DCP slave, on its own fixed-rate clock.

``cosim rig --listen udp://127.0.0.1:8090`` runs it as a separate process. It is what a
real I/O box does, with the ball-screw simulated: at every tick of its own clock (it
owns the sample clock, like a DAQ's hardware timer) it samples the encoder's counter
register at that instant and sends it with its status, clock and sample number; a
command (DAC code, amplifier enable) takes effect when it arrives, as a DAC written by
the host does, and holds until the next one. The physics between two ticks is the
plant model (fmus.models.plant) with an ideal DAC and encoder; the rig quantizes
itself: DAC code -> volts -> torque through the amplifier, position -> counter register
(with wrap-around).

Its own watchdog forces 0 V when commands stop (``watchdog_steps`` ticks without one),
a hardware limit at +-``limit`` rad from the start position disables the amplifier, and
the safe state (0 V, amplifier off) is entered on STC_stop, deregister, errors and
exit. Its log (``--log rig.csv``, fmpy's CSV layout, flushed every 20 ms and at every
safe state) records every tick: the command in force, the torque, the true position and
what was sent; its last rows prove the state it was left in.

Fault injection (``--fault``, repeatable, ``KIND[=VALUE][@TIME]``, TIME in s of rig time):
``drop=P`` loses a fraction P of the samples; ``delay=D`` sends every sample D late (e.g.
3ms: a constant lag, the rig still samples on time); ``lag=D`` sends each sample D later
than the one before (the lag grows by D a sample: a rig or link falling ever further
behind); ``stuck`` freezes the encoder register; ``wrap`` starts the counter register just
below 2**counter_bits so that it wraps; ``silent`` stops sending (the link is lost, the
rig stays up); ``die`` ends the process at once, with no safe state (a crash).
``--capture FILE`` writes every PDU received and sent (what is on the wire).
"""
from __future__ import annotations

import dataclasses
import heapq
import itertools
import logging
import math
import os
import random
import time
from collections import deque

from fmus.models.plant import BallScrewPlant, PlantParams
from fmus.models.sensors import Encoder
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.recording import Recorder

from .dcp import DcpSlave, PduType, SlaveDescription
from .dcp.transport import CaptureTransport
from .device import RigStatus

log = logging.getLogger(__name__)

__all__ = ["Fault", "parse_fault", "VirtualRig", "DelayLine", "LOG_COLUMNS"]

FAULTS = ("drop", "delay", "lag", "stuck", "wrap", "silent", "die")
LOG_COLUMNS = ("sample", "dac_code", "enable", "command_for", "torque", "q_true", "q_dot_true", "register",
               "status", "sent")


@dataclasses.dataclass(frozen=True)
class Fault:
    kind: str
    value: float = 0.0
    at: float = 0.0  # s of rig time

    def active(self, t: float) -> bool:
        return t >= self.at


def _seconds(text: str, what: str) -> float:
    scale = 1.0
    for suffix, factor in (("ms", 1e-3), ("us", 1e-6), ("s", 1.0)):
        if text.endswith(suffix):
            text, scale = text[: -len(suffix)], factor
            break
    try:
        value = float(text) * scale
    except ValueError:
        raise UsageError(f"--fault: {what} {text!r} is not a time (e.g. 2, 2s or 3ms)") from None
    if not (math.isfinite(value) and value >= 0):
        raise UsageError(f"--fault: {what} must be a finite time >= 0")
    return value


def parse_fault(text: str) -> Fault:
    """``"delay=3ms@2"`` -> Fault("delay", 0.003, 2.0)."""
    spec, _, at = text.partition("@")
    kind, _, value = spec.partition("=")
    kind = kind.strip()
    if kind not in FAULTS:
        raise UsageError(f"--fault {text!r}: unknown fault {kind!r}; known: {', '.join(FAULTS)}")
    t = _seconds(at, "the time after @") if at else 0.0
    if kind == "drop":
        try:
            p = float(value)
        except ValueError:
            raise UsageError(f"--fault {text!r}: drop takes a fraction, e.g. drop=0.05") from None
        if not 0.0 <= p <= 1.0:
            raise UsageError(f"--fault {text!r}: the drop fraction must be in [0, 1]")
        return Fault(kind, p, t)
    if kind in ("delay", "lag"):
        if not value:
            raise UsageError(f"--fault {text!r}: {kind} takes a time, e.g. {kind}=3ms")
        return Fault(kind, _seconds(value, f"the {kind}"), t)
    if value:
        raise UsageError(f"--fault {text!r}: {kind} takes no value")
    return Fault(kind, 0.0, t)


class DelayLine:
    """DAT_input_output PDUs held back until their time (the delay and lag faults): a
    timer of the serving loop, sent in the order they fall due."""

    def __init__(self, send) -> None:
        self._send = send
        self._heap: list = []
        self._order = itertools.count()

    def hold(self, due_ns: int, data: bytes, peer) -> None:
        heapq.heappush(self._heap, (due_ns, next(self._order), data, peer))

    def next_deadline_ns(self) -> int | None:
        return self._heap[0][0] if self._heap else None

    def fire(self, now_ns: int) -> None:
        while self._heap and self._heap[0][0] <= now_ns:
            _, _, data, peer = heapq.heappop(self._heap)
            self._send(data, peer)

    def clear(self) -> None:
        self._heap.clear()


class VirtualRig(DcpSlave):
    """The simulated rig as a DCP slave (see the module docstring)."""

    def __init__(self, description: SlaveDescription, plant: PlantParams, *, transport=None,
                 faults: tuple[Fault, ...] = (), log_path=None, watchdog_steps: int = 50, limit: float = 20.0,
                 seed: int = 0, capture=None):
        self.plant_params = plant
        self.faults = {f.kind: f for f in faults}
        self.limit = limit
        self.rng = random.Random(seed)
        self.encoder = Encoder(plant.encoder)
        a = plant.actuator
        self.torque_per_code = a.lsb_torque  # the actuator's own constants: code -> volts -> amperes -> N m
        self.code_range = a.code_range
        self._log = Recorder(LOG_COLUMNS, log_path, flush_interval=0.02) if log_path else None
        self._vr = {v.name: v.value_reference for v in description.variables}
        if capture is not None:
            from .dcp.transport import UdpTransport

            inner = transport if transport is not None else UdpTransport((description.host, description.port))
            transport = CaptureTransport(inner, capture)
        # catch_up: like a DAQ's hardware clock, the rig samples at every tick instant even
        # when its process was held up; the samples then arrive late, none is lost
        super().__init__(description, transport, watchdog_steps=watchdog_steps, catch_up=True)
        self.delay_line = DelayLine(self._send_late)
        self.timers.append(self.delay_line)
        self._new_run()

    # -- a run ------------------------------------------------------------------------------
    def _new_run(self) -> None:
        p = self.plant_params
        ideal = p.replace(dac_bits=0, counts_per_rev=0)  # the rig quantizes itself
        self.plant = BallScrewPlant(ideal, start_time=0.0)
        self.period = 1e-3
        self.q_start = p.q0
        self.code, self.enable, self.command_for = 0, 0, 0
        self.commands: deque = deque()  # (rig time of arrival, code, enable, command_for)
        self.limit_hit = False
        self.stuck_register: int | None = None
        self._register = 0
        offset = 0
        if "wrap" in self.faults:  # start 100 counts below the wrap: a small move crosses it
            offset = (1 << p.encoder.counter_bits) - 100 - self.encoder.count(p.q0)
        self.register_offset = offset

    def on_configure(self, config) -> None:
        self._new_run()
        self.period = config.period_s
        self.plant = BallScrewPlant(self.plant.params, start_time=0.0, step=self.period)

    def on_inputs(self, data_id, values) -> None:
        vr = self._vr
        code = int(values.get(vr["dac_code"], self.code))
        code = min(max(code, self.code_range[0]), self.code_range[1])
        now = time.monotonic_ns()
        base = self.tick_deadline_ns or now
        # the rig time of arrival: the last tick's instant plus the time since (never before the plant's time)
        t = max(self.plant.t, self.tick * self.period + (now - base) * 1e-9) if self.clock.running else self.plant.t
        self.commands.append((t, code, int(values.get(vr["enable"], 0)), int(values.get(vr["command_for"], 0))))

    def on_watchdog(self) -> None:
        self.commands.clear()
        self.code, self.enable = 0, 0
        log.warning("virtual rig: watchdog: no command for %d ticks; 0 V, amplifier off", self.protocol.watchdog_steps)

    def safe_state(self) -> None:
        self.commands.clear()
        self.delay_line.clear()  # a rig that stops sends nothing more
        self.code, self.enable = 0, 0
        if self._log is not None:
            self._write_log(sent=0)
            self._log.flush()

    def close(self, timeout: float = 5.0) -> None:
        super().close(timeout)
        if self._log is not None:
            self._log.close()

    # -- one tick -----------------------------------------------------------------------------
    def step(self) -> None:
        k = self.tick
        t_k = k * self.period
        self._advance_to(t_k)
        self._check_faults(t_k)
        q = self.plant.q
        if abs(q - self.q_start) > self.limit:
            self.limit_hit = True
        register = (self.encoder.count(q) + self.register_offset) % (1 << self.plant_params.encoder.counter_bits)
        if "stuck" in self.faults and self.faults["stuck"].active(t_k):
            if self.stuck_register is None:
                self.stuck_register = register
            register = self.stuck_register
        v, vr = self.values, self._vr
        v[vr["encoder_count"]] = register
        v[vr["status"]] = self._status()
        v[vr["rig_time_ns"]] = round(t_k * 1e9)
        v[vr["sample"]] = k & 0xFFFFFFFF
        v[vr["applied_for"]] = self.command_for & 0xFFFFFFFF
        self._register = register
        if self._log is not None:
            self._write_log(sent=1)
            self._log.maybe_flush()

    def _status(self) -> int:
        """The status bits of the state the rig is in now."""
        return int((RigStatus.WATCHDOG_TRIPPED if self.watchdog_tripped else 0)
                   | (RigStatus.LIMIT if self.limit_hit else 0)
                   | (RigStatus.AMPLIFIER_ENABLED if self._driving() else 0))

    def _driving(self) -> bool:
        return bool(self.enable) and not self.watchdog_tripped and not self.limit_hit and self.state.name == "RUNNING"

    def _torque(self) -> float:
        return self.code * self.torque_per_code if self._driving() else 0.0

    def _advance_to(self, t_end: float) -> None:
        """The plant from its time to t_end, each command in force from its arrival."""
        plant = self.plant
        while plant.t < t_end - 1e-12:
            t_next = t_end
            if self.commands and self.commands[0][0] < t_end:
                t_next = max(plant.t, self.commands[0][0])
            if t_next > plant.t + 1e-12:
                plant.update(plant.t, [self._torque()], t_next - plant.t)
            while self.commands and self.commands[0][0] <= plant.t + 1e-12:
                _, self.code, self.enable, self.command_for = self.commands.popleft()
        while self.commands and self.commands[0][0] <= t_end:  # arrived exactly at the tick
            _, self.code, self.enable, self.command_for = self.commands.popleft()

    def _check_faults(self, t: float) -> None:
        die = self.faults.get("die")
        if die is not None and die.active(t):
            if self._log is not None:
                self._log.flush()
            if hasattr(self.transport, "flush"):
                self.transport.flush()
            os._exit(17)  # a crash: no safe state, no goodbye

    def transmit(self, data: bytes, peer) -> None:
        """The link's faults act on the samples (DAT_input_output) only."""
        if not data or data[0] != PduType.DAT_input_output:
            return super().transmit(data, peer)
        t = self.tick * self.period
        f = self.faults
        if "silent" in f and f["silent"].active(t):
            return
        if "drop" in f and f["drop"].active(t) and self.rng.random() < f["drop"].value:
            return
        late = 0.0
        if "delay" in f and f["delay"].active(t):
            late += f["delay"].value
        if "lag" in f and f["lag"].active(t):  # D more for each sample since the fault began
            late += f["lag"].value * (self.tick - math.ceil(f["lag"].at / self.period - 1e-9) + 1)
        if late > 0.0:
            return self.delay_line.hold(time.monotonic_ns() + round(late * 1e9), data, peer)
        super().transmit(data, peer)

    def _send_late(self, data: bytes, peer) -> None:
        try:
            self.transport.send(data, peer)
        except OSError as exc:  # the link is lost: as for any send (no notification can get through)
            self.protocol.enter_error(reason=f"send failed: {exc}", notify=False)

    def _write_log(self, sent: int) -> None:
        self._log.append(self.plant.t, (self.tick, self.code, self.enable, self.command_for, self._torque(),
                                        self.plant.q, self.plant.q_dot, self._register, self._status(), sent))
