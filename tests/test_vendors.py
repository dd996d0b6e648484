"""The vendor DAQ backends (the hardware/vendors package) at their call boundary.

Neither vendor's driver can exist here, so fake ``labjack.ljm`` and ``nidaqmx`` modules go
into ``sys.modules``: they record every call with its arguments, raise the vendor's own
exception types where asked, and simulate a plant (the encoder count integrates the
commanded voltage while the amplifier is enabled). The tests check the exact
configuration calls and their order against what the vendors document (cited in
hardware/vendors/), one read call per sample, the command and safe-state writes, the
host-clock pacing of the LabJack backend in real time (clock_nanosleep, no busy loop),
lateness and lost-sample counting, and the one-line messages for an absent module, an
absent driver library and a refused configuration.
"""
from __future__ import annotations

import ctypes
import enum
import importlib.util
import sys
import threading
import time
import types
from collections import namedtuple

import pytest

from hardware import vendors
from hardware.vendors import pacing
from hardware.adapter import BallScrewRig, RigParams
from hardware.backends import RigFault, RigTimeout, open_backend
from hardware.device import RigStatus
from hardware.vendors import LabJackBackend, NidaqmxBackend, sleep_until
from orchestrator.cosim.errors import UsageError

P = 1e-3  # s, the sample period of every test
P_NS = 1_000_000


def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text and text, text
    return text


def hide_module(monkeypatch, name: str) -> None:
    """Make ``name`` unimportable: it is not installed here; should it be, hide it."""
    for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
        monkeypatch.delitem(sys.modules, key)
    if importlib.util.find_spec(name) is not None:
        monkeypatch.setitem(sys.modules, name, None)


# -- a fake labjack.ljm ------------------------------------------------------------------------
class FakeLJMError(Exception):
    """labjack.ljm.LJMError's constructor and attributes (labjack/ljm/ljm.py)."""

    def __init__(self, errorCode=None, errorAddress=None, errorString=None):  # noqa: N803 - LJM's names
        self.errorCode, self.errorAddress, self.errorString = errorCode, errorAddress, errorString or ""
        super().__init__(f"LJM library error code {errorCode} {self.errorString}" if errorCode else self.errorString)


class FakeLJM:
    """labjack.ljm as far as the backend uses it. The plant: at every eReadNames the count
    grows by ``gain * (V_dac - offset)`` while the enable line is high."""

    HANDLE = 7

    def __init__(self, gain=100.0, offset=2.5):
        self.calls: list[tuple] = []
        self.lines: dict[str, float] = {}
        self.count = 0.0
        self.gain, self.offset = gain, offset
        self.open_error: Exception | None = None
        self.read_error: Exception | None = None
        self.write_error: Exception | None = None
        m = self.module = types.ModuleType("labjack.ljm")
        m.LJMError = FakeLJMError
        m.constants = types.SimpleNamespace(SEND_RECEIVE_TIMEOUT_MS="LJM_SEND_RECEIVE_TIMEOUT_MS")
        for name in ("openS", "eWriteNames", "eReadNames", "writeLibraryConfigS", "close"):
            setattr(m, name, getattr(self, name))

    def openS(self, device_type, connection_type, identifier):  # noqa: N802
        self.calls.append(("openS", device_type, connection_type, identifier))
        if self.open_error is not None:
            raise self.open_error
        return self.HANDLE

    def eWriteNames(self, handle, num_frames, names, values):  # noqa: N802
        assert handle == self.HANDLE and num_frames == len(names) == len(values)
        self.calls.append(("eWriteNames", tuple(names), tuple(values)))
        if self.write_error is not None:
            raise self.write_error
        self.lines.update(zip(names, values))

    def eReadNames(self, handle, num_frames, names):  # noqa: N802
        assert handle == self.HANDLE and num_frames == len(names)
        self.calls.append(("eReadNames", tuple(names)))
        if getattr(self, "clock", None) is not None:
            self.clock.stall(self.clock.read_ns)
        if self.read_error is not None:
            raise self.read_error
        if self.lines.get("FIO2") == 1:
            self.count += self.gain * (self.lines.get("DAC0", self.offset) - self.offset)
        signed = (int(round(self.count)) + 2**31) % 2**32 - 2**31  # READ_A: two's complement
        return [float(signed) if n.endswith("_EF_READ_A") else float(self.lines.get(n, 0.0)) for n in names]

    def writeLibraryConfigS(self, name, value):  # noqa: N802
        self.calls.append(("writeLibraryConfigS", name, value))

    def close(self, handle):
        self.calls.append(("close", handle))

    def host_silent(self):
        """The T-series watchdog's actions as its datasheet gives them, when it is enabled:
        every DIO its inhibit mask leaves alone and its direction mask makes an output takes
        its state bit; an enabled DAC takes its value."""
        if not self.lines.get("WATCHDOG_ENABLE_DEFAULT"):
            return
        if self.lines.get("WATCHDOG_DIO_ENABLE_DEFAULT"):
            inhibit = int(self.lines.get("WATCHDOG_DIO_INHIBIT_DEFAULT", 0))
            direction = int(self.lines.get("WATCHDOG_DIO_DIRECTION_DEFAULT", 0))
            state = int(self.lines.get("WATCHDOG_DIO_STATE_DEFAULT", 0))
            for n in range(23):
                if direction >> n & 1 and not inhibit >> n & 1:
                    name = f"FIO{n}" if n < 8 else f"EIO{n - 8}" if n < 16 else f"CIO{n - 16}" if n < 20 else f"MIO{n - 20}"
                    self.lines[name] = state >> n & 1
        for dac in ("DAC0", "DAC1"):
            if self.lines.get(f"WATCHDOG_{dac}_ENABLE_DEFAULT"):
                self.lines[dac] = self.lines[f"WATCHDOG_{dac}_DEFAULT"]

    def watchdog_calls(self):
        return [c for c in self.calls if _watchdog_call(c)]

    def named(self, kind):
        """The calls of this kind, the watchdog's set-up aside (tests/test_vendors.py has its own test)."""
        return [c for c in self.io() if c[0] == kind]

    def io(self, since: int = 0):
        """The calls from index ``since`` on that are not the watchdog's set-up."""
        return [c for c in self.calls[since:] if not _watchdog_call(c)]


def _watchdog_call(call) -> bool:
    return len(call) > 1 and isinstance(call[1], tuple) and str(call[1][0]).startswith("WATCHDOG_")


class SimulatedClock:
    """The LabJack backend's time base, simulated: a sleep wakes ``wake_ns`` after its
    deadline, a USB round trip (eReadNames) takes ``read_ns``, ``stall`` is the host
    busy elsewhere. Deterministic, whatever else this shared machine is doing."""

    def __init__(self, wake_ns=20_000, read_ns=150_000):
        self.t = 10**12
        self.wake_ns, self.read_ns = wake_ns, read_ns
        self.sleeps: list[int] = []

    def now_ns(self) -> int:
        return self.t

    def sleep_until(self, deadline_ns: int) -> None:
        self.sleeps.append(deadline_ns)
        self.t = max(self.t, deadline_ns) + self.wake_ns

    def stall(self, ns: int) -> None:
        self.t += ns


@pytest.fixture
def clock(monkeypatch):
    c = SimulatedClock()
    monkeypatch.setattr(LabJackBackend, "clock", c)
    return c


@pytest.fixture
def ljm(monkeypatch, clock):
    fake = FakeLJM()
    fake.clock = clock
    package = types.ModuleType("labjack")
    package.__path__ = []
    package.ljm = fake.module
    monkeypatch.setitem(sys.modules, "labjack", package)
    monkeypatch.setitem(sys.modules, "labjack.ljm", fake.module)
    return fake


def labjack(url="labjack://T7/470012345", period=P) -> LabJackBackend:
    backend = open_backend(url)
    backend.open(period, 0.05)
    return backend


SAFE_LJ = ("eWriteNames", ("FIO2", "DAC0"), (0, 2.5))


# -- the URL and its options -------------------------------------------------------------------
def test_the_vendor_backends_import_the_device_interface_not_the_dcp_package():
    # one module per vendor, each standing on hardware/device.py alone (and the package's own helpers)
    import ast
    from pathlib import Path

    package = Path(vendors.__file__).parent
    modules = sorted(p.name for p in package.glob("*.py"))
    assert modules == ["__init__.py", "common.py", "labjack.py", "nidaq.py", "pacing.py"]
    for name in modules:
        tree = ast.parse((package / name).read_text())
        imported = [("." * n.level) + (n.module or "") for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        imported += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        hardware = [m for m in imported if m.startswith("..") or m.startswith("hardware")]
        assert set(hardware) <= {"..device"}, (name, hardware)


def test_open_backend_returns_the_vendor_backends_unopened():
    lj = open_backend("labjack://ANY")
    assert isinstance(lj, LabJackBackend) and not lj.owns_clock
    assert (lj.device_type, lj.identifier, lj.connection) == ("ANY", "ANY", "ANY")
    assert (lj.dac_channel, lj.enable_channel, lj.counter_a) == ("DAC0", "FIO2", 0)
    lj2 = open_backend("labjack://T7/192.168.1.207?connection=ethernet&counter=DIO2&enable=FIO4&dac=DAC1")
    assert (lj2.device_type, lj2.identifier, lj2.connection, lj2.counter_a, lj2.dac_channel) == \
        ("T7", "192.168.1.207", "ETHERNET", 2, "DAC1")
    ni = open_backend("nidaqmx://Dev1")
    assert isinstance(ni, NidaqmxBackend) and ni.owns_clock
    assert (ni.device, ni.counter, ni.ao, ni.enable, ni.clock) == ("Dev1", "Dev1/ctr0", "Dev1/ao0",
                                                                   "Dev1/port0/line0", "")
    assert "labjack" not in sys.modules and "nidaqmx" not in sys.modules  # imported by open() only
    lj.close(), ni.close(), lj.safe(), ni.safe()  # unopened: nothing to do, nothing raised


def test_the_dac_code_maps_to_volts_by_the_documented_rule():
    lj = open_backend("labjack://ANY")  # T7 0..5 V: code 0 at 2.5 V, 12-bit codes span 0..5 V
    assert lj.dac.volts(0) == 2.5 and lj.dac.zero == 2.5
    assert lj.dac.volts(-2048) == 0.0 and lj.dac.volts(2047) == pytest.approx(5.0 - 5.0 / 4096, abs=1e-12)
    assert lj.dac.volts(100) == pytest.approx(2.5 + 100 * 5.0 / 4096, abs=1e-12)
    assert lj.dac.volts(10**6) == 5.0  # held within the converter's range
    tdac = open_backend("labjack://ANY?dac=TDAC0&dac_offset=0&v_max=10&dac_min=-10&dac_max=10&dac_bits=14")
    assert tdac.dac.volts(-8192) == -10.0 and tdac.dac.volts(4096) == pytest.approx(5.0, abs=1e-12)
    ni = open_backend("nidaqmx://Dev1")  # +-10 V, 12 bits, like the rig's default actuator
    assert ni.dac.volts(2048 // 2) == pytest.approx(5.0, abs=1e-12) and ni.dac.zero == 0.0


@pytest.mark.parametrize("url, says", [
    ("labjack://ANY?dac_ofset=2.5", "unknown option dac_ofset"),
    ("labjack://ANY?enable=FIO1", "enable=FIO1 is one of the counter's lines DIO0/DIO1"),
    ("labjack://ANY?counter=DIO1", "even DIO"),
    ("labjack://ANY?counter=AIN0", "even DIO"),
    ("labjack://ANY?fault=DIO3&counter=DIO2&enable=FIO4", "fault=DIO3 is one of the counter's lines"),
    ("labjack://ANY?counter=DIO2", "enable=FIO2 is one of the counter's lines DIO2/DIO3; give enable= another line "
                                   "(FIO0, for example)"),
    ("labjack://U6", "not a LabJack T-series type"),
    ("labjack://ANY?v_max=5", "outside the DAC's 0..5 V"),
    ("labjack://ANY?v_max=-1", "v_max=-1 must be positive"),
    ("labjack://ANY?dac_bits=x", "dac_bits='x' must be an integer"),
    ("labjack://ANY?late_us=abc", "late_us='abc' is not a number (us)"),
    ("labjack://ANY?enable_active=maybe", "enable_active='maybe'; use one of high, low"),
    ("nidaqmx://", "give the NI-DAQmx device name"),
    ("nidaqmx://Dev1?encoder=rotary", "encoder='rotary'"),
    ("nidaqmx://Dev1?ao=ao0&a0=ao1", "unknown option a0"),
    ("nidaqmx://Dev1?watchdog=-1", "watchdog=-1 s; give a timeout in s, or 0 for none"),
])
def test_bad_options_are_one_line_usage_errors(url, says):
    with pytest.raises(UsageError) as e:
        open_backend(url)
    assert says in one_line(e) and url in str(e.value)


# -- LabJack: configuration, samples, commands, safe state --------------------------------------
def test_labjack_configuration_calls_and_their_order(ljm):
    labjack("labjack://T7/470012345?counter=DIO2&enable=FIO0")
    assert ljm.calls == [
        ("openS", "T7", "ANY", "470012345"),
        ("eWriteNames", ("FIO0", "DAC0"), (0, 2.5)),  # the safe state before anything else
        ("eWriteNames", ("DIO2_EF_ENABLE", "DIO3_EF_ENABLE", "DIO2_EF_INDEX", "DIO3_EF_INDEX",
                         "DIO2_EF_ENABLE", "DIO3_EF_ENABLE"), (0, 0, 10, 10, 1, 1)),
        ("writeLibraryConfigS", "LJM_SEND_RECEIVE_TIMEOUT_MS", 50.0),
    ]


def test_labjack_reads_once_per_sample_and_writes_once_per_command(ljm):
    b = labjack()
    n0 = len(ljm.calls)
    s = b.start(0.05)
    assert (s.sample, s.register, s.rig_time_ns, s.applied_for, s.status) == (0, 0, 0, 0, 0)
    samples, code = [s], 1024  # 3.75 V: 125 counts a sample
    for k in range(5):
        b.write(code, True, samples[-1].sample)
        samples.append(b.read(0.05))
    new = ljm.io(n0)
    assert [c[0] for c in new] == ["eReadNames"] + ["eWriteNames", "eReadNames"] * 5
    assert all(c == ("eReadNames", ("DIO0_EF_READ_A",)) for c in new if c[0] == "eReadNames")
    volts = 2.5 + code * 5.0 / 4096
    assert all(c == ("eWriteNames", ("DAC0", "FIO2"), (volts, 1)) for c in new if c[0] == "eWriteNames")
    step = round(ljm.gain * (volts - 2.5))  # the plant: counts per sample at this voltage
    assert [s.sample for s in samples] == list(range(6)) and b.lost == 0
    assert [s.register for s in samples] == [0] + [step * k for k in range(1, 6)]
    assert [s.applied_for for s in samples] == [0, 0, 1, 2, 3, 4]
    assert [s.rig_time_ns for s in samples] == [k * P_NS for k in range(6)]
    assert all(s.status == RigStatus.AMPLIFIER_ENABLED for s in samples[1:])
    arrivals = [s.arrival_ns for s in samples]
    assert arrivals == sorted(arrivals) and all(a <= ljm.clock.now_ns() for a in arrivals)  # on the backend's clock


def test_labjack_a_negative_count_is_the_registers_32_bit_pattern(ljm):
    b = labjack()
    ljm.count = -5
    assert b.start(0.05).register == 2**32 - 5
    b.write(-2048, True, 0)  # 0 V: the plant runs backwards
    assert ljm.named("eWriteNames")[-1] == ("eWriteNames", ("DAC0", "FIO2"), (0.0, 1))
    assert b.read(0.05).register == (-5 - 250) & 0xFFFFFFFF


def test_labjack_fault_line_is_read_in_the_same_call(ljm):
    b = labjack("labjack://ANY?fault=FIO3&fault_active=low")
    ljm.lines["FIO3"] = 1.0
    assert b.start(0.05).status & RigStatus.FAULT == 0
    ljm.lines["FIO3"] = 0.0
    assert b.read(0.05).status & RigStatus.FAULT
    assert ljm.named("eReadNames") == [("eReadNames", ("DIO0_EF_READ_A", "FIO3"))] * 2


def test_labjack_safe_state_on_close_and_twice_is_harmless(ljm):
    b = labjack("labjack://ANY?enable_active=low")
    b.start(0.05)
    b.write(500, True, 0)
    assert ljm.calls[-1] == ("eWriteNames", ("DAC0", "FIO2"), (2.5 + 500 * 5 / 4096, 0))  # active low: on = 0
    b.write(0, False, 1)  # disabling: the enable first, then the voltage
    assert ljm.calls[-1] == ("eWriteNames", ("FIO2", "DAC0"), (1, 2.5))
    b.write(500, True, 2)
    b.safe()
    assert ljm.calls[-1] == ("eWriteNames", ("FIO2", "DAC0"), (1, 2.5))  # off (high), 0 V-equivalent
    b.write(500, True, 3)
    b.close()  # the safe state on its own, then the handle
    assert ljm.calls[-3:] == [("eWriteNames", ("FIO2", "DAC0"), (1, 2.5)),
                              ("eWriteNames", ("WATCHDOG_ENABLE_DEFAULT",), (0,)),  # a clean stop: disarmed
                              ("close", FakeLJM.HANDLE)]
    n = len(ljm.calls)
    b.close(), b.safe(), b.close()
    assert len(ljm.calls) == n


def test_labjack_safe_never_raises(ljm, caplog):
    b = labjack()
    ljm.write_error = FakeLJMError(1239, errorString="LJME_RECONNECT_FAILED")
    b.safe()
    b.close()  # the safe write fails again, the handle is closed all the same
    assert ljm.calls[-1] == ("close", FakeLJM.HANDLE)
    assert "safe state" in caplog.text


@pytest.mark.parametrize("code, kind", [(1263, RigTimeout), (1226, RigTimeout), (2330, RigFault)])
def test_labjack_read_error_through_the_adapter_ends_in_the_safe_state(ljm, code, kind):
    b = open_backend("labjack://ANY")
    rig = BallScrewRig.factory(b)(RigParams())
    rig.open(P)
    rig.start()
    u = [0.1]  # N.m
    for k in range(5):  # the adapter's cycle: the command for the sample read, the step, the next sample
        rig.write(u[0])
        rig.update(k * P, u, P)
        if k < 4:
            rig.read()
    volts = 2.5 + rig.code * 5.0 / 4096
    assert rig.code == 25 and ljm.named("eWriteNames")[-1] == ("eWriteNames", ("DAC0", "FIO2"), (volts, 1))
    assert rig.timing.misses == 0 and rig.sample.register == round(4 * ljm.gain * (volts - 2.5))
    ljm.read_error = FakeLJMError(code, errorString="LJME_SOMETHING")
    with pytest.raises(kind) as e:
        rig.read()
    assert "the LabJack at labjack://ANY" in one_line(e) and str(code) in str(e.value)
    rig.close()  # what the component does on every way out: after a device error the watchdog stays armed
    assert ljm.calls[-2:] == [SAFE_LJ, ("close", FakeLJM.HANDLE)]


WATCHDOG_NAMES = ("WATCHDOG_ENABLE_DEFAULT", "WATCHDOG_ADVANCED_DEFAULT", "WATCHDOG_TIMEOUT_S_DEFAULT",
                  "WATCHDOG_STARTUP_DELAY_S_DEFAULT", "WATCHDOG_STRICT_ENABLE_DEFAULT", "WATCHDOG_RESET_ENABLE_DEFAULT",
                  "WATCHDOG_DIO_ENABLE_DEFAULT", "WATCHDOG_DIO_DIRECTION_DEFAULT", "WATCHDOG_DIO_STATE_DEFAULT",
                  "WATCHDOG_DIO_INHIBIT_DEFAULT", "WATCHDOG_DAC0_ENABLE_DEFAULT", "WATCHDOG_DAC0_DEFAULT",
                  "WATCHDOG_DAC1_ENABLE_DEFAULT", "WATCHDOG_DAC1_DEFAULT")


def test_labjack_arms_its_watchdog_at_the_start_and_disarms_it_on_a_clean_stop(ljm):
    # the T7's watchdog: read first (its settings are in flash), the changed ones written
    # with the watchdog disabled, then enabled; on a silent host it puts FIO2 (the enable,
    # active high) low and DAC0 at 2.5 V (code 0), and leaves every other line alone
    b = labjack("labjack://T7/470012345?watchdog=2")
    assert ljm.watchdog_calls() == []  # open() does not touch it: the run has not started
    b.start(0.05)
    read, write = ljm.watchdog_calls()
    assert read[0] == "eReadNames" and set(read[1]) == set(WATCHDOG_NAMES) and read[1][0] == WATCHDOG_NAMES[0]
    names, values = write[1], write[2]
    assert write[0] == "eWriteNames" and names[0] == names[-1] == "WATCHDOG_ENABLE_DEFAULT" and \
        (values[0], values[-1]) == (0, 1)
    assert dict(zip(names[1:-1], values[1:-1])) == {  # what differs from the device's zeros
        "WATCHDOG_TIMEOUT_S_DEFAULT": 2, "WATCHDOG_DIO_ENABLE_DEFAULT": 1, "WATCHDOG_DIO_DIRECTION_DEFAULT": 1 << 2,
        "WATCHDOG_DIO_INHIBIT_DEFAULT": (1 << 23) - 1 - (1 << 2), "WATCHDOG_DAC0_ENABLE_DEFAULT": 1,
        "WATCHDOG_DAC0_DEFAULT": 2.5}
    b.write(1000, True, 0)
    assert (ljm.lines["FIO2"], ljm.lines["DAC0"]) == (1, 2.5 + 1000 * 5 / 4096)
    ljm.lines["FIO4"] = 1  # a line the rig does not use
    ljm.host_silent()  # the host died: the device's own watchdog acts
    assert (ljm.lines["FIO2"], ljm.lines["DAC0"], ljm.lines["FIO4"]) == (0, 2.5, 1)
    b.close()  # a clean stop: the safe state, the watchdog disabled, the handle closed
    assert ljm.calls[-3:] == [SAFE_LJ, ("eWriteNames", ("WATCHDOG_ENABLE_DEFAULT",), (0,)), ("close", FakeLJM.HANDLE)]
    # the next run: the settings are in flash already, only the enable is written
    again = labjack("labjack://T7/470012345?watchdog=2")
    n = len(ljm.calls)
    again.start(0.05)
    assert [c for c in ljm.watchdog_calls() if c in ljm.calls[n:]][-1] == \
        ("eWriteNames", ("WATCHDOG_ENABLE_DEFAULT",), (1,))


def test_labjack_watchdog_with_an_active_low_enable_and_a_tickdac(ljm):
    # the enable's off level is high: its state bit is set; an LJTick-DAC keeps its voltage
    # (the T7's watchdog drives DAC0/DAC1 only), so no DAC action
    b = labjack("labjack://ANY?enable=EIO0&enable_active=low&dac=TDAC0&dac_offset=0&v_max=10&dac_min=-10&dac_max=10")
    b.start(0.05)
    _, (_, names, values) = ljm.watchdog_calls()
    got = dict(zip(names[1:-1], values[1:-1]))
    assert got["WATCHDOG_DIO_STATE_DEFAULT"] == got["WATCHDOG_DIO_DIRECTION_DEFAULT"] == 1 << 8
    assert got["WATCHDOG_TIMEOUT_S_DEFAULT"] == 1 and "WATCHDOG_DAC0_ENABLE_DEFAULT" not in got
    ljm.lines["EIO0"] = 0  # on
    ljm.host_silent()
    assert ljm.lines["EIO0"] == 1


def test_labjack_watchdog_stays_armed_after_a_device_error_and_can_be_left_alone(ljm, caplog):
    b = labjack()
    b.start(0.05)
    ljm.read_error = FakeLJMError(1263, errorString="LJME_NO_RESPONSE_BYTES_RECEIVED")
    with pytest.raises(RigTimeout):
        b.read(0.05)
    b.close()  # not a clean stop: the watchdog keeps guarding the outputs
    assert ljm.calls[-2:] == [SAFE_LJ, ("close", FakeLJM.HANDLE)] and ljm.lines["WATCHDOG_ENABLE_DEFAULT"] == 1
    assert "watchdog stays armed" in caplog.text
    ljm.read_error = None
    n = len(ljm.calls)
    quiet = labjack("labjack://T7/470012345?watchdog=0")
    quiet.start(0.05)
    quiet.close()
    assert not [c for c in ljm.calls[n:] if c in ljm.watchdog_calls()]
    with pytest.raises(UsageError) as e:
        open_backend("labjack://ANY?watchdog=0.5")
    assert "watchdog='0.5' must be an integer in 0..86400" in one_line(e)


def test_labjack_write_error_is_a_run_error(ljm):
    b = labjack()
    b.start(0.05)
    ljm.write_error = FakeLJMError(1264, errorString="LJME_INCORRECT_NUM_RESPONSE_BYTES_RECEIVED")
    with pytest.raises(RigTimeout) as e:
        b.write(10, True, 0)
    assert "writing the command failed" in one_line(e) and "check the cable" in str(e.value)


# -- LabJack: pacing on the host clock -----------------------------------------------------------
def test_labjack_paces_on_absolute_deadlines(ljm, clock):
    # on the simulated clock: every read sleeps to t0 + k P exactly (absolute deadlines:
    # the 20 us wake-up and the 150 us USB read do not accumulate), one read per sample
    b = labjack()
    first = b.start(0.05)
    t0 = b._t0
    samples = [first] + [b.read(0.05) for _ in range(199)]
    assert clock.sleeps == [t0 + k * P_NS for k in range(1, 200)]
    assert [s.sample for s in samples] == list(range(200)) and b.lost == 0 and b.late == 0
    assert [s.arrival_ns - t0 for s in samples] == [150_000] + [k * P_NS + 170_000 for k in range(1, 200)]
    assert len(ljm.named("eReadNames")) == 200


def test_labjack_lateness_and_skipped_deadlines_are_counted(ljm, clock):
    b = labjack("labjack://ANY?late_us=100")
    b.start(0.05)
    assert b.read(0.05).sample == 1 and (b.late, b.lost) == (0, 0)  # woke 20 us late: on time
    clock.t = b._t0 + 2 * P_NS + 500_000  # the host was busy until half a period after sample 2's deadline
    s = b.read(0.05)
    assert (s.sample, b.late, b.lost) == (2, 1, 0) and clock.sleeps[-1] == b._t0 + P_NS  # no sleep: late
    clock.stall(3_500_000)  # 3.5 periods more: samples 3, 4, 5 have passed, their deadlines are skipped
    s2 = b.read(0.05)
    assert (s2.sample, b.late, b.lost) == (6, 2, 3)
    s3 = b.read(0.05)  # back on the grid: sample 7 at its deadline, not caught up on
    assert (s3.sample, b.late, b.lost) == (7, 2, 3) and clock.sleeps[-1] == b._t0 + 7 * P_NS


def test_labjack_paces_200_samples_at_1khz_in_real_time(ljm, monkeypatch):
    # the host clock itself (clock_nanosleep): what holds on a loaded machine too. No sample
    # before its deadline, a stall skips deadlines (counted), and the pacing sleeps: the
    # process uses far less CPU than the wall time (a busy loop would use all of it)
    monkeypatch.setattr(LabJackBackend, "clock", vendors.HostClock())
    ljm.clock = None
    b = labjack()
    cpu0 = time.process_time()
    first = b.start(0.05)
    t0 = b._t0
    samples = [first] + [b.read(0.05) for _ in range(199)]
    cpu = time.process_time() - cpu0
    elapsed = (samples[-1].arrival_ns - t0) * 1e-9
    assert [s.sample for s in samples] == sorted({s.sample for s in samples})  # increasing
    assert samples[-1].sample == 199 + b.lost
    assert all(s.arrival_ns >= t0 + s.sample * P_NS for s in samples)
    assert elapsed >= samples[-1].sample * P and cpu < 0.5 * elapsed, (elapsed, cpu)
    assert len(ljm.named("eReadNames")) == 200


@pytest.mark.parametrize("nanosleep", [pacing._CLOCK_NANOSLEEP, None], ids=["clock_nanosleep", "sleep+spin"])
def test_sleep_until_reaches_the_deadline_and_not_much_later(nanosleep):
    if sys.platform.startswith("linux"):
        assert pacing._CLOCK_NANOSLEEP is not None
    start = time.monotonic_ns()
    for k in range(1, 6):
        deadline = start + k * 2_000_000
        sleep_until(deadline, nanosleep=nanosleep)
        now = time.monotonic_ns()
        assert deadline <= now < deadline + 20_000_000, (k, now - deadline)


# -- LabJack: absent module, absent driver, no device, refused configuration -------------------
def test_labjack_absent_module_says_what_to_install(monkeypatch):
    hide_module(monkeypatch, "labjack")
    b = open_backend("labjack://ANY")
    with pytest.raises(UsageError) as e:
        b.open(P, 0.05)
    text = one_line(e)
    assert "pip install 'ballscrew-cosim[labjack]'" in text and "labjack.com/ljm" in text


@pytest.mark.parametrize("error", [
    FakeLJMError(errorString="Cannot load the LJM library libLabJackM.so. libLabJackM.so: cannot open shared "
                             "object file: No such file or directory"),
    AttributeError("'NoneType' object has no attribute 'LJM_OpenS'"),  # what ljm does with no library
], ids=["LJMError", "no library loaded"])
def test_labjack_absent_driver_library_says_what_to_install(ljm, error):
    ljm.open_error = error
    with pytest.raises(UsageError) as e:
        open_backend("labjack://ANY").open(P, 0.05)
    text = one_line(e)
    assert "LJM library is not" in text and "labjack.com/ljm" in text and "[labjack]" in text


def test_labjack_no_device_found(ljm):
    ljm.open_error = FakeLJMError(1227, errorString="LJME_DEVICE_NOT_FOUND")
    with pytest.raises(UsageError) as e:
        open_backend("labjack://T7/470099999").open(P, 0.05)
    assert "cannot open the LabJack T7 470099999 over ANY" in one_line(e) and "1227" in str(e.value)


def test_labjack_refused_configuration_closes_the_device(ljm):
    ljm.write_error = FakeLJMError(1294, errorAddress=44000, errorString="LJME_INVALID_NAME")
    with pytest.raises(UsageError) as e:
        labjack("labjack://ANY?dac=DAC7")
    assert "refused the configuration" in one_line(e) and "dac=DAC7" in str(e.value)
    assert ljm.calls[-1] == ("close", FakeLJM.HANDLE)


# -- a fake nidaqmx ----------------------------------------------------------------------------
class FakeDaqError(Exception):
    def __init__(self, message, error_code, task_name=""):
        super().__init__(f"{message}\n\nStatus Code: {error_code}")
        self.error_code = error_code


class FakeDaqNotFoundError(Exception):
    pass


class FakeDaqNotSupportedError(Exception):
    pass


class FakeDaqFunctionNotSupportedError(Exception):
    pass


def _enum(name, **members):
    return enum.Enum(name, members)


FAKE_CONSTANTS = dict(  # names and values of nidaqmx.constants
    LineGrouping=_enum("LineGrouping", CHAN_PER_LINE=0, CHAN_FOR_ALL_LINES=1),
    VoltageUnits=_enum("VoltageUnits", VOLTS=10348),
    EncoderType=_enum("EncoderType", X_1=10090, X_2=10091, X_4=10092),
    AngleUnits=_enum("AngleUnits", DEGREES=10146, TICKS=10304),
    LengthUnits=_enum("LengthUnits", METERS=10219, TICKS=10304),
    AcquisitionType=_enum("AcquisitionType", FINITE=10178, CONTINUOUS=10123, HW_TIMED_SINGLE_POINT=12522),
    TaskMode=_enum("TaskMode", TASK_COMMIT=3),
    Level=_enum("Level", HIGH=10192, LOW=10214),
)
C = types.SimpleNamespace(**FAKE_CONSTANTS)


class FakeDAQmx:
    """nidaqmx as far as the backend uses it; every call is recorded as (kind, what, args),
    ``kind`` being ci / ao / do / wd by the task's channels. The plant: at each sample clock
    the count grows by ``gain * AO volts`` while the enable line is on."""

    def __init__(self, gain=10.0):
        self.calls: list[tuple] = []
        self.tasks: dict[int, FakeTask] = {}  # by handle
        self.gain, self.count, self.volts, self.enabled = gain, 0.0, 0.0, False
        self.late_script: list = []  # per wait: True/False, or a status code to fail with
        self.read_error = None
        self.task_error = None  # raised by Task()
        self.commit_error = None
        self.start_error = None  # raised by the first task's start()
        self.rate = None  # what timing.samp_clk_rate reads back (None: as configured)
        self.modules = self._modules()

    def record(self, task, what, *args, **kwargs):
        self.calls.append((task, what, args, kwargs))

    def log(self):
        return [(t.kind, what, args, kwargs) for t, what, args, kwargs in self.calls]

    def _modules(self):
        fake = self
        ni = types.ModuleType("nidaqmx")
        ni.__path__ = []
        ni.constants = types.ModuleType("nidaqmx.constants")
        vars(ni.constants).update(FAKE_CONSTANTS)
        ni.errors = types.ModuleType("nidaqmx.errors")
        ni.errors.DaqError = FakeDaqError
        ni.errors.DaqNotFoundError = FakeDaqNotFoundError
        ni.errors.DaqNotSupportedError = FakeDaqNotSupportedError
        ni.errors.DaqFunctionNotSupportedError = FakeDaqFunctionNotSupportedError
        ni.Task = lambda *a, **kw: FakeTask(fake)
        ni.stream_readers = types.ModuleType("nidaqmx.stream_readers")
        ni.stream_readers.CounterReader = lambda in_stream: FakeCounterReader(fake, in_stream.task)
        ni.stream_writers = types.ModuleType("nidaqmx.stream_writers")
        ni.stream_writers.AnalogSingleChannelWriter = lambda out: FakeWriter(fake, out.task, "ao")
        ni.stream_writers.DigitalSingleChannelWriter = lambda out: FakeWriter(fake, out.task, "do")
        lib = types.ModuleType("nidaqmx._lib")  # the C function the Python API does not wrap
        lib.c_bool32 = ctypes.c_uint
        lib.lib_importer = types.SimpleNamespace(task_handle=ctypes.c_void_p,
                                                 windll=types.SimpleNamespace(DAQmxWaitForNextSampleClock=
                                                                              FakeWait(fake)))
        system = types.ModuleType("nidaqmx.system")
        system.DOExpirationState = namedtuple("DOExpirationState", ["physical_channel", "expiration_state"])
        system.WatchdogTask = lambda device, task_name="", timeout=10: FakeWatchdog(fake, device, timeout)
        return {"nidaqmx": ni, "nidaqmx.constants": ni.constants, "nidaqmx.errors": ni.errors,
                "nidaqmx.stream_readers": ni.stream_readers, "nidaqmx.stream_writers": ni.stream_writers,
                "nidaqmx._lib": lib, "nidaqmx.system": system}

    def clock(self):
        """One sample clock: the plant moves."""
        if self.enabled:
            self.count += self.gain * self.volts


class FakeStream:
    def __init__(self, task):
        self.task = task


class FakeTask:
    handles = iter(range(100, 10**6))

    def __init__(self, fake):
        if fake.task_error is not None:
            raise fake.task_error
        self.fake, self.kind, self._handle = fake, "?", next(FakeTask.handles)
        fake.tasks[self._handle] = self
        self._interpreter = types.SimpleNamespace(check_for_error=self._check)
        self.in_stream = self.out_stream = FakeStream(self)
        self.timing = types.SimpleNamespace(cfg_samp_clk_timing=self._cfg_timing, samp_clk_rate=None)
        chan = self._add_chan
        self.ci_channels = types.SimpleNamespace(add_ci_ang_encoder_chan=chan("ci", "add_ci_ang_encoder_chan"),
                                                 add_ci_lin_encoder_chan=chan("ci", "add_ci_lin_encoder_chan"))
        self.ao_channels = types.SimpleNamespace(add_ao_voltage_chan=chan("ao", "add_ao_voltage_chan"))
        self.do_channels = types.SimpleNamespace(add_do_chan=chan("do", "add_do_chan"))
        fake.record(self, "Task")

    def _add_chan(self, kind, what):
        def add(*args, **kwargs):
            self.kind = kind
            self.fake.record(self, what, *args, **kwargs)
        return add

    def _cfg_timing(self, rate, **kwargs):
        self.fake.record(self, "cfg_samp_clk_timing", rate, **kwargs)
        self.timing.samp_clk_rate = self.fake.rate or rate

    def _check(self, code):
        if code < 0:
            raise FakeDaqError("DAQmx Wait for Next Sample Clock detected one or more missed sample clocks", code)

    def control(self, mode):
        self.fake.record(self, "control", mode)
        if self.fake.commit_error is not None:
            raise self.fake.commit_error

    def start(self):
        self.fake.record(self, "start")
        if self.fake.start_error is not None:
            raise self.fake.start_error

    def stop(self):
        self.fake.record(self, "stop")

    def close(self):
        self.fake.record(self, "close")


class FakeWait:
    """DAQmxWaitForNextSampleClock(TaskHandle, float64, bool32 *isLate) -> int32."""

    def __init__(self, fake):
        self.fake, self.argtypes, self.arg_lock = fake, None, threading.Lock()

    def __call__(self, handle, timeout, is_late_ref):
        fake = self.fake
        ci = fake.tasks[handle]
        fake.record(ci, "DAQmxWaitForNextSampleClock", timeout)
        fake.clock()
        step = fake.late_script.pop(0) if fake.late_script else False
        if isinstance(step, int) and not isinstance(step, bool):
            return step
        is_late_ref._obj.value = int(step)
        return 0


class FakeCounterReader:
    def __init__(self, fake, task):
        self.fake, self.task = fake, task

    def read_one_sample_double(self, timeout=10):
        self.fake.record(self.task, "read_one_sample_double", timeout)
        if self.fake.read_error is not None:
            raise self.fake.read_error
        return float(round(self.fake.count))


class FakeWriter:
    def __init__(self, fake, task, kind):
        self.fake, self.task, self.kind = fake, task, kind

    def write_one_sample(self, data, timeout=10):
        self.fake.record(self.task, "write_one_sample", data, timeout=timeout)
        self.fake.volts = data

    def write_one_sample_one_line(self, data, timeout=10):
        self.fake.record(self.task, "write_one_sample_one_line", data, timeout=timeout)
        self.fake.enabled = bool(data)


class FakeWatchdog:
    def __init__(self, fake, device, timeout):
        self.fake, self.kind = fake, "wd"
        fake.record(self, "WatchdogTask", device, timeout=timeout)

    def __getattr__(self, what):
        return lambda *args, **kwargs: self.fake.record(self, what, *args, **kwargs)


@pytest.fixture
def daqmx(monkeypatch):
    fake = FakeDAQmx()
    for name, module in fake.modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    return fake


def ni_backend(url="nidaqmx://Dev1") -> NidaqmxBackend:
    b = open_backend(url)
    b.open(P, 0.05)
    return b


# -- NI-DAQmx ----------------------------------------------------------------------------------
def test_nidaqmx_configuration_calls_and_their_order(daqmx):
    b = ni_backend("nidaqmx://Dev1?counter=ctr1&ao=ao1&enable=port0/line3&clock=/Dev1/PFI0")
    tick = {"timeout": 0.05}
    assert [c for c in daqmx.log() if c[1] != "Task"] == [
        ("do", "add_do_chan", ("Dev1/port0/line3",), {"line_grouping": C.LineGrouping.CHAN_PER_LINE}),
        ("do", "start", (), {}),
        ("do", "write_one_sample_one_line", (False,), tick),  # the enable off first
        ("ao", "add_ao_voltage_chan", ("Dev1/ao1",), {"min_val": -10.0, "max_val": 10.0,
                                                      "units": C.VoltageUnits.VOLTS}),
        ("ao", "start", (), {}),
        ("ao", "write_one_sample", (0.0,), tick),  # then 0 V
        ("ci", "add_ci_ang_encoder_chan", ("Dev1/ctr1",), {"decoding_type": C.EncoderType.X_4,
                                                           "units": C.AngleUnits.TICKS}),
        ("ci", "cfg_samp_clk_timing", (1000.0,), {"source": "/Dev1/PFI0",
                                                  "sample_mode": C.AcquisitionType.HW_TIMED_SINGLE_POINT}),
        ("ci", "control", (C.TaskMode.TASK_COMMIT,), {}),
    ]
    assert len([c for c in daqmx.log() if c[1] == "Task"]) == 3
    wait = daqmx.modules["nidaqmx._lib"].lib_importer.windll.DAQmxWaitForNextSampleClock
    assert wait.argtypes == [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(ctypes.c_uint)]
    assert b.lost == b.late == 0


def test_nidaqmx_linear_encoder(daqmx):
    ni_backend("nidaqmx://Dev1?encoder=linear")
    assert ("ci", "add_ci_lin_encoder_chan", ("Dev1/ctr0",),
            {"decoding_type": C.EncoderType.X_4, "units": C.LengthUnits.TICKS}) in daqmx.log()


def test_nidaqmx_waits_for_each_sample_clock_and_counts_late_ones(daqmx):
    b = ni_backend()
    n0 = len(daqmx.calls)
    daqmx.late_script = [False, False, True, False, -209802, False]
    s = b.start(0.05)
    samples = [s]
    for _ in range(5):
        b.write(2048 // 4, True, samples[-1].sample)  # +2.5 V
        samples.append(b.read(0.05))
    log = daqmx.log()[n0:]
    reads = [c for c in log if c[0] == "ci" and c[1] in ("DAQmxWaitForNextSampleClock", "read_one_sample_double")]
    assert [c[1] for c in reads] == ["DAQmxWaitForNextSampleClock", "read_one_sample_double"] * 6  # one each
    assert log[0] == ("ci", "start", (), {}) and reads[0][2] == (0.05,)
    assert b.late == 2 and b.lost >= 1  # the is_late sample and the missed-clock error
    assert [x.sample for x in samples[:4]] == [0, 1, 2, 3] and samples[4].sample == 4 + b.lost
    assert [x.applied_for for x in samples] == [0] + [x.sample for x in samples[:-1]]
    assert all(x.rig_time_ns == x.sample * P_NS for x in samples)
    assert [x.register for x in samples] == [0, 25, 50, 75, 100, 125]  # 10 counts/V/clock at 2.5 V
    assert all(x.status == RigStatus.AMPLIFIER_ENABLED for x in samples[1:])


def test_nidaqmx_command_writes_the_ao_value_and_the_do_line(daqmx):
    b = ni_backend("nidaqmx://Dev1?watchdog=0.1")
    b.start(0.05)
    n0 = len(daqmx.calls)
    b.write(-1024, True, 0)
    b.write(0, False, 1)
    assert daqmx.log()[n0:] == [
        ("ao", "write_one_sample", (-5.0,), {"timeout": 0.05}),
        ("do", "write_one_sample_one_line", (True,), {"timeout": 0.05}),
        ("wd", "reset_timer", (), {}),
        ("do", "write_one_sample_one_line", (False,), {"timeout": 0.05}),  # disabling: the line first
        ("ao", "write_one_sample", (0.0,), {"timeout": 0.05}),
        ("wd", "reset_timer", (), {}),
    ]
    wd = [c for c in daqmx.log() if c[0] == "wd"]
    assert wd[:3] == [("wd", "WatchdogTask", ("Dev1",), {"timeout": 0.1}),
                      ("wd", "cfg_watchdog_do_expir_states", ([("Dev1/port0/line0", C.Level.LOW)],), {}),
                      ("wd", "start", (), {})]


def test_nidaqmx_safe_state_on_close_and_twice_is_harmless(daqmx):
    b = ni_backend("nidaqmx://Dev1?enable_active=low")
    b.start(0.05)
    b.write(300, True, 0)
    assert daqmx.enabled is False  # active low: on is a low line
    n0 = len(daqmx.calls)
    b.close()
    assert daqmx.log()[n0:] == [
        ("ci", "stop", (), {}), ("ci", "close", (), {}),  # the clock stops first
        ("do", "write_one_sample_one_line", (True,), {"timeout": 0.05}),  # enable off (high)
        ("ao", "write_one_sample", (0.0,), {"timeout": 0.05}),  # 0 V
        ("ao", "stop", (), {}), ("ao", "close", (), {}), ("do", "stop", (), {}), ("do", "close", (), {}),
    ]
    n1 = len(daqmx.calls)
    b.close(), b.safe(), b.close()
    assert len(daqmx.calls) == n1


@pytest.mark.parametrize("code, kind", [(-200284, RigTimeout), (-200045, RigTimeout), (-200279, RigFault)])
def test_nidaqmx_read_error_is_a_run_error_and_close_is_safe(daqmx, code, kind):
    b = ni_backend()
    b.start(0.05)
    b.write(100, True, 0)
    daqmx.read_error = FakeDaqError("Some or all of the samples requested have not yet been acquired.", code)
    with pytest.raises(kind) as e:
        b.read(0.05)
    assert "reading the encoder counter failed" in one_line(e) and str(code) in str(e.value)
    b.close()
    assert ("do", "write_one_sample_one_line", (False,), {"timeout": 0.05}) in daqmx.log()[-6:]
    assert daqmx.volts == 0.0 and daqmx.enabled is False


def test_nidaqmx_absent_module_says_what_to_install(monkeypatch):
    hide_module(monkeypatch, "nidaqmx")
    with pytest.raises(UsageError) as e:
        open_backend("nidaqmx://Dev1").open(P, 0.05)
    text = one_line(e)
    assert "pip install 'ballscrew-cosim[nidaqmx]'" in text and "NI-DAQmx driver" in text


@pytest.mark.parametrize("error, says", [
    (FakeDaqNotFoundError("Could not find an installation of NI-DAQmx."), "the NI-DAQmx driver is not installed"),
    (FakeDaqNotSupportedError("NI-DAQmx Python is not supported on this platform: sunos5."), "does not run here"),
])
def test_nidaqmx_absent_driver_says_what_to_install(daqmx, error, says):
    daqmx.task_error = error
    with pytest.raises(UsageError) as e:
        open_backend("nidaqmx://Dev1").open(P, 0.05)
    assert says in one_line(e)


@pytest.mark.parametrize("code, says", [(-200220, "no NI-DAQmx device has that name"),
                                        (-200303, "give clock=/DEV/PFIn")])
def test_nidaqmx_refused_configuration_closes_the_tasks(daqmx, code, says):
    daqmx.commit_error = FakeDaqError("Device identifier is invalid.", code)
    with pytest.raises(UsageError) as e:
        open_backend("nidaqmx://Dev9").open(P, 0.05)
    assert says in one_line(e) and f"status {code}" in str(e.value)
    closed = {kind for kind, what, *_ in daqmx.log() if what == "close"}
    assert closed == {"ci", "ao", "do"}


def test_nidaqmx_a_coerced_sample_rate_is_bad_input(daqmx):
    daqmx.rate = 999.0
    with pytest.raises(UsageError) as e:
        open_backend("nidaqmx://Dev1").open(P, 0.05)
    assert "runs at 999 Hz" in one_line(e) and "--step" in str(e.value)
    assert {kind for kind, what, *_ in daqmx.log() if what == "close"} == {"ci", "ao", "do"}


def test_nidaqmx_a_failure_half_way_through_open_leaves_nothing_open(daqmx, caplog):
    daqmx.start_error = FakeDaqError("The specified resource is reserved.", -50103)
    b = open_backend("nidaqmx://Dev1")
    with pytest.raises(UsageError) as e:
        b.open(P, 0.05)
    assert "status -50103" in one_line(e)
    assert [c[1] for c in daqmx.log()] == ["Task", "add_do_chan", "start", "stop", "close"]  # no writer yet
    b.close(), b.safe()
