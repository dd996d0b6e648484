"""An NI device through NI-DAQmx as a rig backend, on the device's sample clock.

``pip install 'ballscrew-cosim[nidaqmx]'`` plus the NI-DAQmx driver; the ``nidaqmx``
module is imported in ``open()`` only, and an absent module or driver is a
:class:`UsageError` that says what to install.

What was read where (vendor sources, as stored copies):

- nidaqmx-python, github.com/ni/nidaqmx-python generated/nidaqmx (1.0 .. 1.7):
  ``ci_channels.add_ci_ang_encoder_chan(counter, name_to_assign_to_channel="",
  decoding_type=EncoderType.X_4, ..., units=AngleUnits.DEGREES, ...)`` and
  ``add_ci_lin_encoder_chan(..., units=LengthUnits.METERS, ...)`` (AngleUnits.TICKS and
  LengthUnits.TICKS exist), ``ao_channels.add_ao_voltage_chan(physical_channel, "",
  min_val, max_val, units=VoltageUnits.VOLTS)``, ``do_channels.add_do_chan(lines, "",
  line_grouping)``, ``timing.cfg_samp_clk_timing(rate, source="", active_edge,
  sample_mode, samps_per_chan)`` with ``AcquisitionType.HW_TIMED_SINGLE_POINT``;
  stream_readers.CounterReader.read_one_sample_double(timeout),
  stream_writers.AnalogSingleChannelWriter.write_one_sample(data, timeout),
  DigitalSingleChannelWriter.write_one_sample_one_line(data, timeout);
  system.WatchdogTask(device_name, task_name, timeout) with cfg_watchdog_do_expir_states
  and reset_timer. The C library is found at the first task (nidaqmx/_lib.py), which
  raises DaqNotFoundError (not installed) or DaqNotSupportedError (platform).
- There is no ``Task.wait_for_next_sample_clock`` in nidaqmx-python: its code generator
  marks DAQmxWaitForNextSampleClock ``'python_codegen_method': 'no'``
  (src/codegen/metadata/functions.py) and lists it among the real-time functions it does
  not wrap (src/codegen/utilities/interpreter_helpers.py). :func:`_daqmx_wait_function`
  calls the C function ``int32 DAQmxWaitForNextSampleClock(TaskHandle, float64 timeout,
  bool32 *isLate)`` the way nidaqmx's own LibraryInterpreter calls every function.
  Missed clocks come back as errors -209802 (one or more missed), -209803 / -201027
  (three or more) (generated/nidaqmx/error_codes.py).
"""
from __future__ import annotations

import ctypes
import time

from orchestrator.cosim.errors import UsageError

from ..device import RigBackend, RigFault, RigStatus, RigTimeout, Sample
from .common import Options, best_effort, dac_map

__all__ = ["NidaqmxBackend", "NIDAQMX_INSTALL"]

NIDAQMX_INSTALL = ("pip install 'ballscrew-cosim[nidaqmx]' and the NI-DAQmx driver "
                   "(ni.com/downloads, or 'python -m nidaqmx installdriver')")

_NI_MISSED_CLOCKS = {-209802, -209803, -201027}  # WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK, ..._3_OR_MORE
_NI_TIMEOUT = {-200284, -200474, -200221}  # SAMPLES_NOT_YET_AVAILABLE, OPERATION_TIMED_OUT, TIMEOUT_EXCEEDED
_NI_LINK = {-200045, -201003, -50405}  # DEVICE_REMOVED, DEV_CANNOT_BE_ACCESSED, PAL_TRANSFER_ABORTED
_NI_OPEN_HINTS = {
    -200220: "no NI-DAQmx device has that name: see the names in NI MAX (or nidaqmx.system.System.local().devices)",
    -200170: "the device has no such channel: check counter=, ao= and enable=",
    -200303: "the counter needs a sample clock source here: give clock=/DEV/PFIn (an external clock) or another "
             "subsystem's sample clock terminal",
}


def _first_line(exc) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def _import_nidaqmx():
    try:
        import nidaqmx
        from nidaqmx import constants, errors, stream_readers, stream_writers  # noqa: F401 - used as attributes
    except ImportError as exc:
        if (exc.name or "").split(".")[0] == "nidaqmx":
            raise UsageError(f"nidaqmx:// needs the nidaqmx package: {NIDAQMX_INSTALL}") from None
        raise UsageError(f"the nidaqmx package failed to import ({exc}); reinstall it: {NIDAQMX_INSTALL}") from None
    return nidaqmx


def _daqmx_wait_function(task):
    """``wait(timeout) -> is_late`` for ``task``: DAQmxWaitForNextSampleClock of the
    NI-DAQmx C API, which nidaqmx-python does not wrap (see the module docstring), called
    as nidaqmx's LibraryInterpreter calls the others: through ``nidaqmx._lib.lib_importer``
    with the task's handle, the status checked by the task's interpreter (DaqError for
    errors, DaqWarning for warnings). Resolved once, in open: a driver without the
    function raises DaqFunctionNotSupportedError there."""
    from nidaqmx._lib import c_bool32, lib_importer

    c_func = lib_importer.windll.DAQmxWaitForNextSampleClock
    if c_func.argtypes is None:
        with c_func.arg_lock:
            if c_func.argtypes is None:
                c_func.argtypes = [lib_importer.task_handle, ctypes.c_double, ctypes.POINTER(c_bool32)]
    handle, check = task._handle, task._interpreter.check_for_error
    is_late = c_bool32()
    is_late_ref = ctypes.byref(is_late)

    def wait(timeout: float) -> bool:
        check(c_func(handle, timeout, is_late_ref))
        return bool(is_late.value)

    return wait


class NidaqmxBackend(RigBackend):
    """An NI device through NI-DAQmx, on the device's sample clock: ``nidaqmx://DEVICE?OPTIONS``.

    Options: ``counter`` (ctr0), ``encoder`` (angular | linear), ``ao`` (ao0), ``enable``
    (port0/line0, a digital output line), ``enable_active`` (high | low), ``clock`` (the
    sample clock's source terminal; empty: the device's own), ``dac_offset`` (0 V),
    ``v_max`` (10 V), ``dac_bits`` (12), ``dac_min``/``dac_max`` (-10 / 10 V), ``watchdog``
    (s; 0 = none: otherwise a device watchdog task puts the enable line off when the host
    stops commanding for that long; X Series and others that have one).

    Three tasks: a counter input in X4 encoder mode counting ticks, hardware-timed single
    point on the sample clock at 1/period (the device owns the clock: ``owns_clock``); an
    on-demand analog output at +-v_max around dac_offset; an on-demand digital output for
    the enable. ``read`` waits for the next sample clock (DAQmxWaitForNextSampleClock) and
    reads the count: a late return counts in ``late``, and missed clocks (DAQmx errors
    -209802/-209803) count as late and, by the host's clock, as ``lost``. ``write`` writes
    the AO value and the DO line (and resets the watchdog). Channel names without the
    device prefix get it (``ao0`` -> ``Dev1/ao0``).
    """

    owns_clock = True

    def __init__(self, url: str, where: str, query: dict[str, str]):
        o = Options(url, query)
        self.url = url
        self.device = where.strip("/")
        if not self.device or "/" in self.device:
            raise UsageError(f"--rig {url}: give the NI-DAQmx device name, e.g. nidaqmx://Dev1 (see NI MAX)")
        self.counter = self._channel(o.text("counter", "ctr0"))
        self.encoder = o.choice("encoder", "angular", ("angular", "linear"))
        self.ao = self._channel(o.text("ao", "ao0"))
        self.enable = self._channel(o.text("enable", "port0/line0"))
        self.enable_on = o.choice("enable_active", "high", ("high", "low")) == "high"
        self.clock = o.text("clock", "")
        self.dac = dac_map(o, offset=0.0, v_max=10.0, low=-10.0, high=10.0)
        self.watchdog = o.number("watchdog", 0.0, "s")
        if self.watchdog < 0.0:
            raise UsageError(f"--rig {url}: watchdog={self.watchdog:g} s; give a timeout in s, or 0 for none")
        o.done()
        self.period = 1e-3
        self.lost = 0
        self.late = 0
        self._ni = None
        self._ci = self._ao = self._do = self._watchdog = None
        self._ao_writer = self._do_writer = None
        self._enabled = False
        self._applied_for = 0

    def _channel(self, name: str) -> str:
        return name if name.startswith("/") or name.startswith(self.device + "/") else f"{self.device}/{name}"

    # -- life cycle ------------------------------------------------------------------------------
    def open(self, period: float, timeout: float) -> None:
        ni = _import_nidaqmx()
        self.period, self._timeout = period, timeout
        self._period_ns = round(period * 1e9)
        e = ni.errors
        try:
            self._ni = ni
            self._open_outputs(ni)
            self._open_counter(ni, period)
            if self.watchdog:
                self._open_watchdog(ni)
        except UsageError:
            self.close()
            raise
        except e.DaqNotFoundError:
            self.close()
            raise UsageError(f"the NI-DAQmx driver is not installed: {NIDAQMX_INSTALL}") from None
        except e.DaqNotSupportedError as exc:
            self.close()
            raise UsageError(f"NI-DAQmx does not run here ({_first_line(exc)}); use Windows or a supported Linux") \
                from None
        except e.DaqFunctionNotSupportedError as exc:
            self.close()
            raise UsageError(f"the installed NI-DAQmx driver is too old ({_first_line(exc)}): {NIDAQMX_INSTALL}") \
                from None
        except e.DaqError as exc:
            self.close()
            hint = _NI_OPEN_HINTS.get(exc.error_code, "check the options counter=, ao=, enable=, clock=")
            raise UsageError(f"NI-DAQmx refused the configuration of {self.url}: {_first_line(exc)} "
                             f"(status {exc.error_code}); {hint}") from None

    def _open_outputs(self, ni) -> None:
        """The enable line (off) first, then the analog output (at the amplifier's zero)."""
        c = ni.constants
        self._do = ni.Task()
        self._do.do_channels.add_do_chan(self.enable, line_grouping=c.LineGrouping.CHAN_PER_LINE)
        self._do.start()
        self._do_writer = ni.stream_writers.DigitalSingleChannelWriter(self._do.out_stream)
        self._do_writer.write_one_sample_one_line(not self.enable_on, timeout=self._timeout)
        self._ao = ni.Task()
        self._ao.ao_channels.add_ao_voltage_chan(self.ao, min_val=self.dac.offset - self.dac.v_max,
                                                 max_val=self.dac.offset + self.dac.v_max,
                                                 units=c.VoltageUnits.VOLTS)
        self._ao.start()
        self._ao_writer = ni.stream_writers.AnalogSingleChannelWriter(self._ao.out_stream)
        self._ao_writer.write_one_sample(self.dac.zero, timeout=self._timeout)

    def _open_counter(self, ni, period: float) -> None:
        c = ni.constants
        self._ci = ni.Task()
        if self.encoder == "angular":
            self._ci.ci_channels.add_ci_ang_encoder_chan(self.counter, decoding_type=c.EncoderType.X_4,
                                                         units=c.AngleUnits.TICKS)
        else:
            self._ci.ci_channels.add_ci_lin_encoder_chan(self.counter, decoding_type=c.EncoderType.X_4,
                                                         units=c.LengthUnits.TICKS)
        self._ci.timing.cfg_samp_clk_timing(1.0 / period, source=self.clock,
                                            sample_mode=c.AcquisitionType.HW_TIMED_SINGLE_POINT)
        self._ci.control(c.TaskMode.TASK_COMMIT)  # configuration errors now, not at the first sample
        rate = self._ci.timing.samp_clk_rate
        if abs(rate * period - 1.0) > 1e-6:
            raise UsageError(f"the sample clock of {self.device} runs at {rate:g} Hz, not at 1/{period:g} s; run "
                             f"with --step {1.0 / rate:g}")
        self._reader = ni.stream_readers.CounterReader(self._ci.in_stream)
        self._wait = _daqmx_wait_function(self._ci)

    def _open_watchdog(self, ni) -> None:
        """A device watchdog that puts the enable line off when no command came for ``watchdog`` s."""
        from nidaqmx.system import DOExpirationState, WatchdogTask

        level = ni.constants.Level.LOW if self.enable_on else ni.constants.Level.HIGH
        self._watchdog = WatchdogTask(self.device, timeout=self.watchdog)
        self._watchdog.cfg_watchdog_do_expir_states([DOExpirationState(self.enable, level)])

    def start(self, timeout: float) -> Sample:
        e = self._ni.errors
        try:
            self._ci.start()  # the sample clock runs
            if self._watchdog is not None:
                self._watchdog.start()
        except e.DaqError as exc:
            raise RigFault(f"{self.url} did not start: {_first_line(exc)} (status {exc.error_code})") from None
        self.lost = self.late = 0
        self._k, self._last_ns = -1, time.monotonic_ns()
        return self.read(max(timeout, 2 * self.period))

    def read(self, timeout: float) -> Sample:
        e, missed = self._ni.errors, 0
        try:
            late = self._wait(timeout)
        except e.DaqError as exc:
            if exc.error_code not in _NI_MISSED_CLOCKS:
                raise self._run_error("waiting for the sample clock", exc) from None
            late = True  # DAQmx waited on for the next clock; how many passed, the host's clock says
            missed = max(1, round((time.monotonic_ns() - self._last_ns) / self._period_ns) - 1)
        try:
            value = self._reader.read_one_sample_double(timeout)
        except e.DaqError as exc:
            raise self._run_error("reading the encoder counter", exc) from None
        arrival = time.monotonic_ns()
        self._k += 1 + missed
        self.lost += missed
        self.late += bool(late)
        self._last_ns = arrival
        status = RigStatus.AMPLIFIER_ENABLED if self._enabled else RigStatus(0)
        return Sample(self._k & 0xFFFFFFFF, round(value) & 0xFFFFFFFF, int(status), self._k * self._period_ns,
                      self._applied_for, arrival)

    def write(self, dac_code: int, enable: bool, for_sample: int) -> None:
        volts, level = self.dac.volts(dac_code), self.enable_on if enable else not self.enable_on
        try:
            if enable:  # the voltage first, then the enable; disabling in the other order
                self._ao_writer.write_one_sample(volts, timeout=self._timeout)
            self._do_writer.write_one_sample_one_line(level, timeout=self._timeout)
            if not enable:
                self._ao_writer.write_one_sample(volts, timeout=self._timeout)
            if self._watchdog is not None:
                self._watchdog.reset_timer()
        except self._ni.errors.DaqError as exc:
            raise self._run_error("writing the command", exc) from None
        self._enabled = bool(enable)
        self._applied_for = int(for_sample) & 0xFFFFFFFF

    def _run_error(self, what: str, exc) -> Exception:
        code = getattr(exc, "error_code", None)
        if code in _NI_TIMEOUT or code in _NI_LINK:
            return RigTimeout(f"{self.device} at {self.url} stopped answering: {what} failed: {_first_line(exc)} "
                              f"(status {code}); check the device and its cable")
        return RigFault(f"{self.device} at {self.url}: {what} failed: {_first_line(exc)} (status {code}); "
                        "stopped in the safe state")

    def safe(self) -> None:
        if self._do_writer is not None:
            best_effort(self.url, "writing the enable off", self._do_writer.write_one_sample_one_line,
                         not self.enable_on, timeout=self._timeout)
        if self._ao_writer is not None:
            best_effort(self.url, f"writing {self.dac.zero:g} V", self._ao_writer.write_one_sample,
                         self.dac.zero, timeout=self._timeout)
        self._enabled = False

    def close(self) -> None:
        """Stop the clock, the safe state, then stop and clear every task (never raises)."""
        if self._ci is None and self._ao is None and self._do is None and self._watchdog is None:
            return
        self._stop_close("_ci")
        self.safe()
        for name in ("_ao", "_do", "_watchdog"):
            self._stop_close(name)
        self._ao_writer = self._do_writer = None

    def _stop_close(self, name: str) -> None:
        task = getattr(self, name)
        setattr(self, name, None)
        if task is not None:
            best_effort(self.url, f"stopping the {name.strip('_')} task", task.stop)
            best_effort(self.url, f"closing the {name.strip('_')} task", task.close)


