"""A LabJack T4/T7/T8 through LJM as a rig backend, paced by the host.

``pip install 'ballscrew-cosim[labjack]'`` plus LabJack's LJM library; the ``labjack``
module is imported in ``open()`` only, and an absent module or library is a
:class:`UsageError` that says what to install.

What was read where (vendor sources, as stored copies):

- Quadrature input: "Configuring & Reading a Quadrature Signal",
  support.labjack.com/docs/configuring-reading-a-quadrature-signal: write DIO0_EF_ENABLE=0,
  DIO1_EF_ENABLE=0 (the index cannot change while enabled), DIO0_EF_INDEX=10,
  DIO1_EF_INDEX=10 (quadrature input), DIO0_EF_ENABLE=1, DIO1_EF_ENABLE=1; DIO0_EF_READ_A
  then holds the count "in two's complement"; FIO0/FIO1 are DIO0/DIO1 (the phase A/B pair).
- T7 DAC: "15.0 DAC [T-Series Datasheet]", labjack.com/support/datasheets/t-series/dac:
  12 bits, about 0..5 V (T8: -0.1..10 V). The LJTick-DAC (support.labjack.com/docs/
  ljtick-dac-datasheet) gives +-10 V at 14 bits on a DIO pair.
- The watchdog: "23.0 Watchdog [T-Series Datasheet]", support.labjack.com/docs/
  23-0-watchdog-t-series-datasheet, and LJM's examples (write_watchdog_config): the
  registers WATCHDOG_ENABLE_DEFAULT (must be 0 while the others are written),
  WATCHDOG_ADVANCED_DEFAULT, WATCHDOG_TIMEOUT_S_DEFAULT (whole seconds),
  WATCHDOG_STARTUP_DELAY_S_DEFAULT, WATCHDOG_STRICT_ENABLE_DEFAULT,
  WATCHDOG_STRICT_KEY_DEFAULT, WATCHDOG_RESET_ENABLE_DEFAULT, WATCHDOG_DIO_ENABLE_DEFAULT,
  WATCHDOG_DIO_STATE_DEFAULT, WATCHDOG_DIO_DIRECTION_DEFAULT, WATCHDOG_DIO_INHIBIT_DEFAULT
  (bit masks on the DIO numbering; an inhibit bit set leaves that line alone),
  WATCHDOG_DAC0_ENABLE_DEFAULT, WATCHDOG_DAC0_DEFAULT, WATCHDOG_DAC1_ENABLE_DEFAULT,
  WATCHDOG_DAC1_DEFAULT (volts). Any command-response communication clears the timer.
  The settings are kept in flash and each write wears it: write only what changed.
- LJM's Python API, github.com/labjack/labjack-ljm-python labjack/ljm/ljm.py (1.23.0):
  ``openS(deviceType, connectionType, identifier) -> handle``, ``eWriteNames(handle,
  numFrames, aNames, aValues)``, ``eReadNames(handle, numFrames, aNames) -> list``,
  ``close(handle)``, ``writeLibraryConfigS(name, value)``; ``LJMError(errorCode,
  errorAddress, errorString)``. The C library is loaded at import; when libLabJackM is
  missing the import still succeeds (it prints the error) and the first call fails, with
  AttributeError on the absent library or LJMError without an error code. Error codes
  from labjack/ljm/errorcodes.py.
"""
from __future__ import annotations

import logging
import re

from orchestrator.cosim.errors import UsageError

from ..device import RigBackend, RigFault, RigStatus, RigTimeout, Sample
from .common import Options, best_effort, dac_map
from .pacing import HostClock

log = logging.getLogger("hardware.vendors")

__all__ = ["LabJackBackend", "LABJACK_INSTALL"]

LABJACK_INSTALL = ("pip install 'ballscrew-cosim[labjack]' and LabJack's LJM library "
                   "(installer at labjack.com/ljm)")

_DIO_BASE = {"DIO": 0, "FIO": 0, "EIO": 8, "CIO": 16, "MIO": 20}  # FIO0-7 = DIO0-7, EIO0-7 = DIO8-15, ...
_LJM_LINK = {1224, 1226, 1233, 1239, 1240, 1241, 1263, 1264}  # DEVICE_NOT_OPEN, DEVICE_DISCONNECTED,
# SOCKET_LEVEL_ERROR, RECONNECT_FAILED, CONNECTION_HAS_YIELDED_RECONNECT_FAILED, USB_FAILURE,
# NO_RESPONSE_BYTES_RECEIVED, INCORRECT_NUM_RESPONSE_BYTES_RECEIVED (labjack/ljm/errorcodes.py)
QUADRATURE_IN = 10  # DIO_EF_INDEX of the quadrature input feature
DIO_MASK = (1 << 23) - 1  # DIO0..DIO22, the bits of the WATCHDOG_DIO_* masks


def _dio_number(name: str) -> int | None:
    """DIOn / FIOn / EIOn / CIOn / MIOn -> n on the DIO numbering; None for other registers."""
    m = re.fullmatch(r"(DIO|FIO|EIO|CIO|MIO)(\d+)", name)
    return _DIO_BASE[m.group(1)] + int(m.group(2)) if m else None


def _labjack_target(where: str, url: str) -> tuple[str, str]:
    """``ANY`` / ``T7`` / ``T7/470012345`` / ``T7/192.168.1.207`` -> (device type, identifier)."""
    device, _, identifier = where.strip("/").partition("/")
    device = device.upper() or "ANY"
    if device not in ("ANY", "T4", "T7", "T8"):
        raise UsageError(f"--rig {url}: {device!r} is not a LabJack T-series type; use labjack://ANY, "
                         "labjack://T7 or labjack://T7/SERIAL_OR_IP")
    return device, identifier or "ANY"


def _import_ljm():
    try:
        from labjack import ljm
    except ImportError as exc:
        if (exc.name or "").split(".")[0] == "labjack":
            raise UsageError(f"labjack:// needs the labjack-ljm package: {LABJACK_INSTALL}") from None
        raise UsageError(f"the labjack-ljm package failed to import ({exc}); reinstall it: {LABJACK_INSTALL}") \
            from None
    return ljm


class LabJackBackend(RigBackend):
    """A LabJack T4/T7/T8 through LJM, paced by the host: ``labjack://TYPE/IDENTIFIER?OPTIONS``.

    Options: ``dac`` (DAC0; TDAC0.. for an LJTick-DAC), ``enable`` (FIO2: the amplifier
    enable, a digital output), ``enable_active`` (high | low), ``counter`` (DIO0: phase A of
    the quadrature pair DIOn/DIOn+1, n even), ``fault`` (a digital input read with every
    sample; its active level ``fault_active`` high | low sets the FAULT status bit),
    ``connection`` (any | usb | ethernet | wifi), ``dac_offset`` (2.5 V), ``v_max`` (2.5 V),
    ``dac_bits`` (12), ``dac_min``/``dac_max`` (0 / 5 V: the T7's DAC), ``late_us`` (a read
    this much after its deadline counts as late; a quarter period by default),
    ``watchdog`` (whole seconds, 1 by default; 0 leaves the device's watchdog alone).

    The T7's DAC puts out 0..5 V only: a bipolar amplifier input needs the offset (the
    default maps code 0 to 2.5 V: use a differential input referenced to 2.5 V or a
    level-shifting stage, and fold its gain into the rig's actuator.k_amp) or an
    LJTick-DAC (``dac=TDAC0&dac_offset=0&v_max=10&dac_min=-10&dac_max=10``).

    The host owns the clock (``owns_clock`` False): sample k is read at ``start + k
    period`` by one eReadNames (counter, and the fault line if any); when the host misses
    whole periods their deadlines are skipped and counted in ``lost``, and ``late`` counts
    the samples read after their deadline plus ``late_us``. Each command is one eWriteNames
    (DAC and enable). ``rig_time_ns`` is the deadline (k period), ``applied_for`` the
    sample the last command answered. LJM's send/receive timeout (a library-wide
    setting) is set to the open timeout, so a stuck link ends in RigTimeout rather than
    LJM's default 2.6 s.

    The device's own watchdog covers a host that dies: :meth:`start` arms it (when the
    host has not talked to the device for ``watchdog`` s it puts the enable line off and,
    for DAC0/DAC1, the DAC at the code-0 voltage; every other line is left alone) and
    :meth:`close` disarms it after a clean stop (no device error, the safe state written);
    otherwise it stays armed. Its settings live in flash: only registers whose value
    differs are written (arming an unchanged configuration writes the enable alone).
    The T-series watchdog counts whole seconds: a dead host leaves the amplifier on for up
    to that long (an LJTick-DAC, TDACn, keeps its voltage: the enable line is the safety).
    """

    owns_clock = False
    clock = HostClock()  # now_ns() and sleep_until(ns): the deadlines and the arrival times

    def __init__(self, url: str, where: str, query: dict[str, str]):
        o = Options(url, query)
        self.url = url
        self.device_type, self.identifier = _labjack_target(where, url)
        self.connection = o.choice("connection", "any", ("any", "usb", "ethernet", "wifi", "tcp")).upper()
        self.dac_channel = o.text("dac", "DAC0").upper()
        self.enable_channel = o.text("enable", "FIO2").upper()
        self.enable_on = 1 if o.choice("enable_active", "high", ("high", "low")) == "high" else 0
        counter = o.text("counter", "DIO0").upper()
        self.fault_channel = o.text("fault", "").upper() or None
        self.fault_level = 1 if o.choice("fault_active", "high", ("high", "low")) == "high" else 0
        self.dac = dac_map(o, offset=2.5, v_max=2.5, low=0.0, high=5.0)
        self.late_us = o.number("late_us", None, "us", positive=True)
        self.watchdog = o.integer("watchdog", 1, 0, 86400)
        o.done()
        self.counter_a = self._check_lines(counter)
        self.period = 1e-3
        self.lost = 0
        self.late = 0
        self._ljm = None
        self._handle = None
        self._read_names = [f"DIO{self.counter_a}_EF_READ_A"] + ([self.fault_channel] if self.fault_channel else [])
        self._enabled = False
        self._applied_for = 0
        self._armed = False   # the device's watchdog armed by this run
        self._failed = False  # a device error during the run: the watchdog stays armed

    def _check_lines(self, counter: str) -> int:
        a = _dio_number(counter)
        if a is None or a % 2:
            raise UsageError(f"--rig {self.url}: counter={counter}: give phase A of a quadrature pair, an even "
                             "DIO (DIO0 for DIO0/DIO1; see the datasheet for the pairs your device has)")
        taken = {a, a + 1, _dio_number(self.enable_channel), _dio_number(self.fault_channel or "")}
        free = next(f"FIO{n}" for n in range(8) if n not in taken)
        for option, name in (("enable", self.enable_channel), ("fault", self.fault_channel)):
            if name is not None and _dio_number(name) in (a, a + 1):
                raise UsageError(f"--rig {self.url}: {option}={name} is one of the counter's lines DIO{a}/DIO{a + 1}; "
                                 f"give {option}= another line ({free}, for example)")
        return a

    def _off(self) -> int:
        return 1 - self.enable_on

    # -- life cycle ------------------------------------------------------------------------------
    def open(self, period: float, timeout: float) -> None:
        ljm = _import_ljm()
        self.period = period
        self._period_ns = round(period * 1e9)
        self._late_ns = round(self.late_us * 1e3) if self.late_us is not None else self._period_ns // 4
        self._open_device(ljm)
        try:
            self._configure(ljm, timeout)
        except ljm.LJMError as exc:
            self.close()
            raise UsageError(f"the LabJack at {self.url} refused the configuration: {exc}; check the options "
                             f"dac={self.dac_channel}, enable={self.enable_channel}, counter=DIO{self.counter_a}"
                             f"{', fault=' + self.fault_channel if self.fault_channel else ''}") from None

    def _open_device(self, ljm) -> None:
        what = f"{self.device_type} {self.identifier} over {self.connection}"
        try:
            self._handle = ljm.openS(self.device_type, self.connection, self.identifier)
        except (AttributeError, OSError) as exc:  # the C library did not load: ljm calls a None library
            raise UsageError(f"LabJack's LJM library is not installed ({exc}): {LABJACK_INSTALL}") from None
        except ljm.LJMError as exc:
            if exc.errorCode is None:  # "Cannot load the LJM library ..."
                raise UsageError(f"LabJack's LJM library is not usable ({exc}): {LABJACK_INSTALL}") from None
            raise UsageError(f"cannot open the LabJack {what} ({exc}); check the cable and the identifier, "
                             "that no other program (Kipling) holds it, or try labjack://ANY") from None
        self._ljm = ljm

    def _configure(self, ljm, timeout: float) -> None:
        h, a, b = self._handle, f"DIO{self.counter_a}", f"DIO{self.counter_a + 1}"
        ljm.eWriteNames(h, 2, [self.enable_channel, self.dac_channel], [self._off(), self.dac.zero])  # safe first
        # quadrature input on the pair, in the order LabJack gives (the index cannot change while enabled)
        names = [f"{a}_EF_ENABLE", f"{b}_EF_ENABLE", f"{a}_EF_INDEX", f"{b}_EF_INDEX", f"{a}_EF_ENABLE",
                 f"{b}_EF_ENABLE"]
        ljm.eWriteNames(h, len(names), names, [0, 0, QUADRATURE_IN, QUADRATURE_IN, 1, 1])
        ljm.writeLibraryConfigS(ljm.constants.SEND_RECEIVE_TIMEOUT_MS, max(1.0, timeout * 1e3))

    def start(self, timeout: float) -> Sample:
        """Arm the device's watchdog, then sample 0 now; the deadlines of the next ones follow from it."""
        if self.watchdog:
            self._arm_watchdog()
        self.lost = self.late = 0
        self._t0 = self.clock.now_ns()
        return self._sample(0)

    def watchdog_settings(self) -> dict[str, float]:
        """The T-series watchdog registers for this run (WATCHDOG_ENABLE_DEFAULT aside)."""
        line = _dio_number(self.enable_channel)
        bit = 1 << line if line is not None else 0
        settings = {"WATCHDOG_ADVANCED_DEFAULT": 0, "WATCHDOG_TIMEOUT_S_DEFAULT": self.watchdog,
                    "WATCHDOG_STARTUP_DELAY_S_DEFAULT": 0, "WATCHDOG_STRICT_ENABLE_DEFAULT": 0,
                    "WATCHDOG_RESET_ENABLE_DEFAULT": 0,
                    "WATCHDOG_DIO_ENABLE_DEFAULT": int(bool(bit)), "WATCHDOG_DIO_DIRECTION_DEFAULT": bit,
                    "WATCHDOG_DIO_STATE_DEFAULT": bit if self._off() else 0,
                    "WATCHDOG_DIO_INHIBIT_DEFAULT": DIO_MASK & ~bit}
        for dac in ("DAC0", "DAC1"):
            on = self.dac_channel == dac
            settings[f"WATCHDOG_{dac}_ENABLE_DEFAULT"] = int(on)
            settings[f"WATCHDOG_{dac}_DEFAULT"] = self.dac.zero if on else 0.0
        return settings

    def _arm_watchdog(self) -> None:
        """Write the watchdog's settings that differ (flash), then enable it."""
        wanted = self.watchdog_settings()
        names = ["WATCHDOG_ENABLE_DEFAULT", *wanted]
        try:
            have = dict(zip(names, self._ljm.eReadNames(self._handle, len(names), names)))
            changed = [n for n, v in wanted.items() if abs(have[n] - v) > 1e-6 * max(1.0, abs(v))]
            if changed or have["WATCHDOG_ENABLE_DEFAULT"] != 1:
                frames = [("WATCHDOG_ENABLE_DEFAULT", 0)] * bool(changed) + [(n, wanted[n]) for n in changed] \
                    + [("WATCHDOG_ENABLE_DEFAULT", 1)]
                self._ljm.eWriteNames(self._handle, len(frames), [n for n, _ in frames], [v for _, v in frames])
        except self._ljm.LJMError as exc:
            raise RigFault(f"the LabJack at {self.url} refused its watchdog ({exc}); set watchdog=0 to run without "
                           "it (a dead host then leaves the outputs as they were)") from None
        self._armed = True
        log.info("rig %s: the device's watchdog is armed: %s off%s after %d s without the host", self.url,
                 self.enable_channel, f", {self.dac_channel} at {self.dac.zero:g} V" if self.dac_channel in
                 ("DAC0", "DAC1") else "", self.watchdog)

    def read(self, timeout: float) -> Sample:
        k = self._k
        deadline = self._t0 + k * self._period_ns
        now = self.clock.now_ns()
        if now < deadline:
            self.clock.sleep_until(deadline)
            now = self.clock.now_ns()
        skipped = (now - deadline) // self._period_ns
        if skipped:  # the host missed whole periods: their deadlines are gone, like lost samples
            k += skipped
            deadline += skipped * self._period_ns
            self.lost += skipped
        if skipped or now - deadline > self._late_ns:
            self.late += 1
        return self._sample(k)

    def _sample(self, k: int) -> Sample:
        try:
            values = self._ljm.eReadNames(self._handle, len(self._read_names), self._read_names)
        except self._ljm.LJMError as exc:
            raise self._run_error(f"reading {', '.join(self._read_names)}", exc) from None
        arrival = self.clock.now_ns()
        self._k = k + 1
        status = RigStatus.AMPLIFIER_ENABLED if self._enabled else RigStatus(0)
        if self.fault_channel and int(values[1]) == self.fault_level:
            status |= RigStatus.FAULT
        # READ_A is the signed count; the register is its 32-bit pattern (the adapter unwraps it)
        return Sample(k & 0xFFFFFFFF, int(values[0]) & 0xFFFFFFFF, int(status), k * self._period_ns,
                      self._applied_for, arrival)

    def write(self, dac_code: int, enable: bool, for_sample: int) -> None:
        volts, level = self.dac.volts(dac_code), self.enable_on if enable else self._off()
        # enabling: the voltage first; disabling: the enable first (never on with a stale voltage)
        frames = [(self.dac_channel, volts), (self.enable_channel, level)]
        if not enable:
            frames.reverse()
        try:
            self._ljm.eWriteNames(self._handle, 2, [n for n, _ in frames], [v for _, v in frames])
        except self._ljm.LJMError as exc:
            raise self._run_error("writing the command", exc) from None
        self._enabled = bool(enable)
        self._applied_for = int(for_sample) & 0xFFFFFFFF

    def _run_error(self, what: str, exc) -> Exception:
        self._failed = True
        if getattr(exc, "errorCode", None) in _LJM_LINK:
            return RigTimeout(f"the LabJack at {self.url} stopped answering: {what} failed ({exc}); its outputs "
                              "hold their last values unless its watchdog is set; check the cable and the power")
        return RigFault(f"the LabJack at {self.url}: {what} failed ({exc}); stopped in the safe state")

    def safe(self) -> bool:
        """The enable off and the code-0 voltage; whether the device took it (never raises)."""
        if self._handle is None:
            return False
        done = best_effort(self.url, f"writing the safe state (enable off, {self.dac.zero:g} V)",
                           self._ljm.eWriteNames, self._handle, 2, [self.enable_channel, self.dac_channel],
                           [self._off(), self.dac.zero])
        self._enabled = False
        self._failed = self._failed or not done
        return done

    def close(self) -> None:
        """The safe state; the watchdog disarmed after a clean stop; the handle closed."""
        handle = self._handle
        if handle is None:
            return
        if self.safe() and self._armed and not self._failed:
            if best_effort(self.url, "disarming the device's watchdog", self._ljm.eWriteNames, handle, 1,
                           ["WATCHDOG_ENABLE_DEFAULT"], [0]):
                self._armed = False
        elif self._armed:
            log.warning("rig %s: the device's watchdog stays armed (%s off after %d s without the host): the run did "
                        "not end cleanly", self.url, self.enable_channel, self.watchdog)
        self._handle = None
        best_effort(self.url, "closing the LabJack", self._ljm.close, handle)


