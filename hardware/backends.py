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

:func:`open_backend` checks a URL completely before anything is opened or sent (its
syntax, its options, the host name, the .dcpx file and its variables), so a command
can call it first and end with one line on bad input.
"""
from __future__ import annotations

import ipaddress
import logging
import os
import socket
import time
import urllib.parse
from pathlib import Path

from orchestrator.cosim.errors import UsageError

from .dcp import (DcpError, DcpException, DcpMaster, DcpSlaveFault, DcpTimeout, SerialTransport,
                  SlaveDescription)
from .dcp.constants import DataType
from .device import RigBackend, RigFault, RigStatus, RigTimeout, Sample
from .rig import COMMAND, RIG_VARIABLES, SAMPLE, rig_description

log = logging.getLogger(__name__)

__all__ = ["Sample", "RigBackend", "DcpBackend", "RigTimeout", "RigFault", "open_backend", "parse_rig_url",
           "udp_address", "COMMAND", "SAMPLE"]

SCHEMES = ("udp", "serial", "dcpx", "labjack", "nidaqmx")
KINDS = ("udp://HOST:PORT, serial:///dev/ttyX?baud=N, a .dcpx file, labjack://ID or nidaqmx://DEVICE")
#: the rig variables the adapter's wrap-around arithmetic needs as uint32
_UINT32 = {"sample", "applied_for", "command_for"}


class DcpBackend(RigBackend):
    """A DCP 1.0 slave in SRT mode (the device owns the sample clock), over UDP or serial.

    ``serial``: (path, baud) of a serial link, opened in :meth:`open`; else the slave's
    UDP ``slave_address``. ``transport`` (tests): an already open transport.
    """

    owns_clock = True

    def __init__(self, url: str, description: SlaveDescription, slave_address=None, transport=None, serial=None):
        self.url = url
        self.description = description
        self.slave_address = slave_address
        self.transport = transport
        self.serial = serial
        self.master: DcpMaster | None = None
        tr = description.time_resolutions
        self.period = tr[0].numerator / tr[0].denominator if tr else 1e-3
        self._last_sample: int | None = None

    def open(self, period: float, timeout: float) -> None:
        tr = self.description.time_resolutions
        num, den = _ratio(period)
        if tr and not self.description.supports_time_resolution(num, den):
            have = ", ".join(f"{r.numerator}/{r.denominator} s" for r in tr)
            raise UsageError(f"the rig at {self.url} samples at {have}, not at the system's step {period:g} s; "
                             f"run with --step {tr[0].numerator / tr[0].denominator:g}")
        self.period = period
        if self.serial is not None and self.transport is None:
            path, baud = self.serial
            try:
                self.transport = SerialTransport(path, baudrate=baud)
            except OSError as exc:
                raise UsageError(f"--rig {self.url}: cannot open {path}: {exc.strerror or exc}") from None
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
        except OSError as exc:
            self.close()
            raise UsageError(f"cannot reach the rig at {self.url}: {exc.strerror or exc}") from None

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
        """Samples received and not read yet, those still in the socket included."""
        if self.master is None:
            return 0
        self.master.poll()
        return self.master.pending_outputs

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
        if self.master is None or not self.master.inputs:
            return  # nothing configured: the rig never had a command from us (it is in its safe state)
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
        elif self.serial is not None and self.transport is not None:
            self.transport.close()  # opened here, and no master took it over
        if self.serial is not None:
            self.transport = None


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
    try:
        parts = urllib.parse.urlsplit(url)
        query = urllib.parse.parse_qsl(parts.query, strict_parsing=bool(parts.query))
    except ValueError as exc:
        raise UsageError(f"--rig {url!r} is not a URL ({exc}); use {KINDS}") from None
    scheme = parts.scheme.lower()
    if scheme not in SCHEMES:
        raise UsageError(f"--rig {url!r}: unknown kind of rig; use {KINDS}")
    where = parts.path if scheme == "dcpx" else parts.netloc + parts.path
    return scheme, where, dict(query)


def udp_address(where: str, url: str, *, resolve: bool = False, any_port: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); with ``resolve`` the host as an IPv4 address (a
    name looked up once here, so a bad one is bad input, not a failure mid-run);
    ``any_port``: port 0 (a free one, for listening) is allowed."""
    host, _, port = where.rpartition(":")
    if not host or not port.isdigit() or not (0 if any_port else 1) <= int(port) < 65536:
        free = " (0: a free one)" if any_port else ""
        raise UsageError(f"{url!r}: expected udp://HOST:PORT with a port in 1..65535{free}")
    if not resolve:
        return host, int(port)
    try:
        return str(ipaddress.IPv4Address(host)), int(port)
    except ValueError:
        pass
    if host.replace(".", "").isdigit():
        raise UsageError(f"--rig {url}: {host} is not an IPv4 address (four numbers 0..255)")
    try:
        return socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)[0][4][0], int(port)
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(f"--rig {url}: the host {host!r} does not resolve to an IPv4 address "
                         f"({getattr(exc, 'strerror', None) or exc}); check the name or give the address") from None


def _baud(query: dict[str, str], url: str) -> int:
    raw = query.pop("baud", "115200")
    if not raw.isdigit() or int(raw) <= 0:
        raise UsageError(f"--rig {url}: baud={raw!r} is not a baud rate (a whole number, e.g. 115200)")
    if query:
        raise UsageError(f"--rig {url}: unknown option{'s' if len(query) > 1 else ''} {', '.join(sorted(query))}; "
                         "serial:// takes baud= only")
    return int(raw)


def check_rig_description(description: SlaveDescription, where: str) -> None:
    """UsageError (one line) unless the slave has the rig's variables (names, directions,
    integer types; sample, applied_for and command_for uint32: they wrap as the rig's do)."""
    problems, missing = [], []
    by_name = {v.name: v for v in description.variables}
    for want in RIG_VARIABLES:
        have = by_name.get(want.name)
        if have is None:
            missing.append(want.name)
        elif have.causality is not want.causality:
            problems.append(f"{want.name} is an {have.causality.value.lower()}, not an {want.causality.value.lower()}")
        elif (want.name in _UINT32 and have.data_type != DataType.uint32) or have.data_type.name.startswith("float"):
            problems.append(f"{want.name} is {have.data_type.name}, not {want.data_type.name}")
    if missing:
        problems.insert(0, f"it has no variable {', '.join(missing)} (it has {', '.join(by_name) or 'none'})")
    if problems:
        raise UsageError(f"--rig {where}: the DCP slave {description.name!r} is not a ball-screw rig: "
                         f"{'; '.join(problems)}; a rig has the variables of 'cosim rig --describe' "
                         "(hardware/PROTOCOL.md, section 2)")


def _dcpx_backend(url: str, where: str) -> DcpBackend:
    from orchestrator.cosim.inputs import check_input_file

    path = Path(where)
    check_input_file(path, f"--rig {url}: the slave description")  # a regular file of bounded size
    try:
        description = SlaveDescription.read(path)
    except (DcpException, OSError) as exc:
        raise UsageError(f"--rig {url}: {exc}") from None
    check_rig_description(description, url)
    address = udp_address(f"{description.host}:{description.port}", url, resolve=True)
    return DcpBackend(url, description, slave_address=address)


def open_backend(url: str) -> RigBackend:
    """The backend for a ``--rig`` URL, checked and not yet opened: nothing is opened or
    sent, so a command calls it before any work starts (bad input: one UsageError line)."""
    scheme, where, query = parse_rig_url(url)
    if scheme in ("udp", "dcpx") and query:
        raise UsageError(f"--rig {url}: {scheme}:// takes no options")
    if scheme == "udp":
        address = udp_address(where, url, resolve=True)
        return DcpBackend(url, rig_description(*address), slave_address=address)
    if scheme == "dcpx":
        return _dcpx_backend(url, where)
    if scheme == "serial":
        baud = _baud(query, url)
        if not where:
            raise UsageError(f"--rig {url}: give the serial device, e.g. serial:///dev/ttyACM0?baud=115200")
        if not os.path.exists(where):
            raise UsageError(f"--rig {url}: cannot open {where}: no such device (is the rig plugged in?)")
        # no address on a serial link: the description's is a placeholder
        return DcpBackend(url, rig_description("0.0.0.0", 1), serial=(where, baud))
    from .vendors import open_vendor_backend
    return open_vendor_backend(scheme, where, query, url)


def check_rig_url(url: str) -> None:
    """Bad input in ``--rig URL`` as one UsageError line, before any work starts."""
    open_backend(url)
