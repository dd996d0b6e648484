"""The device side of the hardware-in-the-loop adapter: one interface, several backends.

A backend moves raw values only: it reads one *sample* (the encoder's counter
register, the device's status bits and clock, its sample number, and which command
was in force at that sample) and writes one *command* (a DAC code and the amplifier
enable). Scaling (torque <-> DAC code, counts -> rad), the velocity observer, limits,
timing and the safe state are done once, for every backend, by
:class:`hardware.adapter.BallScrewRig`.

Backends, by the URL of ``cosim hil --rig URL``:

- ``udp://host:port`` or a ``.dcpx`` file: a DCP 1.0 slave in soft real time over
  UDP (:class:`DcpBackend`; our virtual rig ``cosim rig``, or an I/O box speaking DCP);
- ``serial:///dev/ttyACM0?baud=115200``: the same PDUs over a serial link (COBS + CRC-16
  framing, hardware/PROTOCOL.md);
- ``labjack://ANY`` and ``nidaqmx://Dev1``: vendor DAQs (:mod:`hardware.vendors`),
  optional extras that fail with a clear message when their driver is absent.
"""
from __future__ import annotations

import logging
import time
import urllib.parse
from pathlib import Path

from orchestrator.cosim.errors import UsageError

from .dcp import (DcpError, DcpException, DcpMaster, DcpSlaveFault, DcpTimeout, RigStatus, SerialTransport,
                  SlaveDescription, rig_description)

from .device import RigBackend, RigFault, RigTimeout, Sample

log = logging.getLogger(__name__)

__all__ = ["Sample", "RigBackend", "DcpBackend", "RigTimeout", "RigFault", "open_backend", "parse_rig_url"]

COMMAND = ("dac_code", "enable", "command_for")
SAMPLE = ("encoder_count", "status", "rig_time_ns", "sample", "applied_for")


class DcpBackend(RigBackend):
    """A DCP 1.0 slave in SRT mode (the device owns the sample clock), over UDP or serial."""

    owns_clock = True

    def __init__(self, url: str, description: SlaveDescription, slave_address=None, transport=None):
        self.url = url
        self.description = description
        self.slave_address = slave_address
        self.transport = transport
        self.master: DcpMaster | None = None
        self.period = description.time_resolutions[0].numerator / description.time_resolutions[0].denominator \
            if description.time_resolutions else 1e-3
        self._last_sample: int | None = None

    def open(self, period: float, timeout: float) -> Sample:
        tr = self.description.time_resolutions
        num, den = _ratio(period)
        if tr and not self.description.supports_time_resolution(num, den):
            have = ", ".join(f"{r.numerator}/{r.denominator} s" for r in tr)
            raise UsageError(f"the rig at {self.url} samples at {have}, not at the system's step {period:g} s; "
                             f"run with --step {tr[0].numerator / tr[0].denominator:g}")
        self.period = period
        local = ("127.0.0.1", 0) if self.slave_address and self.slave_address[0].startswith("127.") else ("0.0.0.0", 0)
        try:
            self.master = m = DcpMaster(self.slave_address, local, self.description, timeout=max(timeout, 0.5),
                                        transport=self.transport)
            m.register()
            m.send_configuration(COMMAND, SAMPLE, time_res=(num, den))
            m.prepare()
            m.configure()
            m.initialize()
            m.send_outputs()
        except DcpTimeout as exc:
            self.close()
            raise UsageError(f"no DCP rig answers at {self.url} ({exc}); start one with "
                             f"'cosim rig --listen {self.url}' or check the address") from None
        except DcpException as exc:
            self.close()
            raise UsageError(f"the rig at {self.url} refused the configuration: {exc}") from None

    def start(self, timeout: float) -> Sample:
        try:
            self.master.run()  # SYNCHRONIZED: the rig's clock runs
            self.master.run()  # RUNNING
            self.write(0, False, 0)  # the safe command, until the first real one
            sample, _ = self.read_latest(max(timeout, 0.5))
            return sample
        except DcpException as exc:
            raise RigFault(f"the rig at {self.url} did not start: {exc}") from None

    def read(self, timeout: float) -> Sample:
        try:
            seq, v = self.master.receive_outputs(timeout)
        except DcpTimeout:
            last = "no sample yet" if self._last_sample is None else f"the last was sample {self._last_sample}"
            raise RigTimeout(f"the rig at {self.url} stopped answering: no sample for {timeout * 1e3:g} ms "
                             f"({last}); its own watchdog puts it in its safe state; check the rig and the link") \
                from None
        except DcpSlaveFault as exc:
            raise RigFault(f"the rig at {self.url} reported a fault: {exc}") from None
        now = time.monotonic_ns()
        self._last_sample = v["sample"]
        return Sample(v["sample"], v["encoder_count"], v["status"], v["rig_time_ns"], v["applied_for"], now)

    def pending(self) -> int:
        return self.master.pending_outputs if self.master is not None else 0

    def write(self, dac_code: int, enable: bool, for_sample: int) -> None:
        try:
            self.master.send_inputs((int(dac_code), int(bool(enable)), int(for_sample) & 0xFFFFFFFF))
        except DcpSlaveFault as exc:
            raise RigFault(f"the rig at {self.url} reported a fault: {exc}") from None
        except (DcpError, OSError) as exc:
            raise RigTimeout(f"cannot send to the rig at {self.url}: {exc}") from None

    def safe(self) -> None:
        """The safe command (dac_code 0, enable 0) three times (a datagram can be lost), then
        a few periods at most for a sample in which the rig reports its amplifier off."""
        if self.master is None:
            return
        command_for = (self._last_sample or 0) & 0xFFFFFFFF
        for _ in range(3):  # a datagram can be lost: say it more than once
            try:
                self.master.send_inputs((0, 0, command_for))
            except Exception as exc:  # noqa: BLE001 - the safe state must not raise
                log.warning("rig %s: sending the safe command failed: %s", self.url, exc)
                return
        self._confirm_safe(command_for, max(20 * self.period, 0.1))

    def _confirm_safe(self, command_for: int, timeout: float) -> None:
        """Read samples until one had the safe command in force (applied_for its
        command_for, the amplifier off), so the rig's own record shows it too; a rig that
        no longer answers is left to its watchdog. Never raises."""
        deadline = time.monotonic() + timeout
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:  # what arrived is still read (this process may have been held up)
                    self.master.poll()
                    if not self.pending():
                        break
                s = self.read(max(left, 0.0))
                if s.applied_for == command_for and not s.status & RigStatus.AMPLIFIER_ENABLED:
                    return
        except Exception:  # noqa: BLE001 - the safe state must not raise (a timeout: see below)
            pass
        log.warning("rig %s: no sample confirmed the safe command within %g ms; the rig's own watchdog "
                    "turns it off", self.url, timeout * 1e3)

    def close(self) -> None:
        master, self.master = self.master, None
        if master is not None:
            master.shut_down()  # STC_stop, STC_deregister (best effort, never raises)
            try:
                master.close()
            except Exception:  # noqa: BLE001
                pass


def _ratio(period: float) -> tuple[int, int]:
    """A period in s as (numerator, denominator) of integers (1e-3 -> (1, 1000))."""
    from fractions import Fraction

    f = Fraction(period).limit_denominator(1_000_000_000)
    return f.numerator, f.denominator


def parse_rig_url(url: str) -> tuple[str, str, dict[str, str]]:
    """``udp://127.0.0.1:8090`` -> ("udp", "127.0.0.1:8090", {}); a path ending in .dcpx
    -> ("dcpx", path, {}); a clear UsageError for anything else."""
    if url.endswith(".dcpx") and "://" not in url:
        return "dcpx", url, {}
    parts = urllib.parse.urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in ("udp", "serial", "dcpx", "labjack", "nidaqmx"):
        raise UsageError(f"--rig {url!r}: unknown kind of rig; use udp://HOST:PORT, serial:///dev/ttyX?baud=N, "
                         "a .dcpx file, labjack://ID or nidaqmx://DEVICE")
    where = parts.path if scheme == "dcpx" else parts.netloc + parts.path
    return scheme, where, dict(urllib.parse.parse_qsl(parts.query))


def udp_address(where: str, url: str, any_port: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); ``any_port``: port 0 (a free one, for listening) is allowed."""
    host, _, port = where.rpartition(":")
    if not host or not port.isdigit() or not (0 if any_port else 1) <= int(port) < 65536:
        free = " (0: a free one)" if any_port else ""
        raise UsageError(f"{url!r}: expected udp://HOST:PORT with a port in 1..65535{free}")
    return host, int(port)


def open_backend(url: str) -> RigBackend:
    """The backend for a ``--rig`` URL (not yet opened)."""
    scheme, where, query = parse_rig_url(url)
    if scheme == "udp":
        address = udp_address(where, url)
        return DcpBackend(url, rig_description(*address), slave_address=address)
    if scheme == "dcpx":
        path = Path(where)
        if not path.is_file():
            raise UsageError(f"--rig {url}: the slave description {path} does not exist")
        try:
            description = SlaveDescription.read(path)
        except DcpException as exc:
            raise UsageError(f"--rig {url}: {exc}") from None
        return DcpBackend(url, description, slave_address=(description.host, description.port))
    if scheme == "serial":
        baud = int(query.get("baud", "115200"))
        try:
            transport = SerialTransport(where, baudrate=baud)
        except OSError as exc:
            raise UsageError(f"--rig {url}: cannot open {where}: {exc.strerror or exc}") from None
        return DcpBackend(url, rig_description("0.0.0.0", 1), transport=transport)  # no address on a serial link
    from .vendors import open_vendor_backend
    return open_vendor_backend(scheme, where, query, url)
