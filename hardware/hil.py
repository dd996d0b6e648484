"""``cosim hil`` and ``cosim rig``: a system with the rig in the plant's place, and the
virtual rig to run it against.

``cosim hil SYSTEM.ssp --rig URL`` loads the system like ``cosim run``, replaces the
plant component by :class:`hardware.adapter.RigComponent` on the backend the URL names,
and runs the same master (Gauss-Seidel, the controller and estimator FMUs stepped inside
the rig's cycle), recording like ``cosim run`` (streamed CSV, meta.json) plus the timing
report (printed, in meta.json under ``hardware``, and in ``<output>.timing.json``).
The system's plant parameter sets describe the rig (actuator, encoder, velocity
observer); what only a simulation has (friction, disturbances, initial bristle state)
is left out, and so are the connections from outputs only a simulation has (the
oracle's true z and T_d).
"""
from __future__ import annotations

import contextlib
import logging
import signal
import sys
from pathlib import Path

from orchestrator.cosim.errors import UsageError

__all__ = ["run_hil", "hil_session", "serve_rig"]

log = logging.getLogger(__name__)


@contextlib.contextmanager
def hil_session(component_name: str, priority: int | None, warn=print, report=print):
    """Around initialization and stepping: real-time set-up, then the timing report,
    printed (``report``) on every way out once the rig's clock has run (a failed run's
    report is the one that explains it); the run's output set has it as
    ``<output>.timing.json``."""
    def session(system, step):
        from orchestrator.study.experiment import told_the_truth

        rig = next(c for c in system.components if c.name == component_name)
        mode = system.start_values.get("controller", {}).get("mode")
        if mode is not None and told_the_truth(mode):
            raise UsageError("the oracle row (controller.mode = %g) needs the simulated plant's true friction and "
                             "disturbance, which a rig does not report; use another controller mode on a rig" % mode)
        for conn in system.dropped:
            warn(f"cosim: note: {conn} is not connected: the rig has no "
                 f"{conn.src_var if conn.src == component_name else conn.dst_var}")
        return _session(rig, priority, warn, report)

    yield session


@contextlib.contextmanager
def _session(rig, priority, warn, report):
    from .adapter import format_timing
    from .realtime import RealTime

    extra: dict = {}
    with RealTime(priority) as rt:
        for w in rt.warnings:
            warn(f"cosim: warning: {w}")
        try:
            yield extra
        finally:
            rig.backend.safe()  # at once, however the loop ended (close sends it again, then stops the rig)
            extra.update(rig.timing_report())
            extra["realtime"] = {"granted": rt.granted, "refused": rt.warnings}
            if extra.get("samples"):  # the rig's clock ran: the report says how the run went (the
                report(format_timing(extra))  # run's output set has it as <output>.timing.json)


def run_hil(system: str | Path, rig_url: str, *, component: str = "plant", stop_time=None, step=None,
            parameter_sets=(), overrides=None, output=None, record=None, overrun: str = "warn",
            priority: int | None = 50, warn=print, report=print, tap=None):
    """Run a system with the rig in place of ``component``; returns (result, info).

    The rig URL is checked first (:func:`hardware.backends.open_backend`): bad input is
    one UsageError before anything is loaded. The timing report goes to ``report`` and
    to ``<output>.timing.json`` (with the run's output set) on every way out of a run
    that recorded something. ``tap``: the live scope's (orchestrator.scope): the rows,
    and every sample's timing.
    """
    from orchestrator.cosim.system import run_system

    from .adapter import OVERRUN_POLICIES, RigComponent
    from .backends import open_backend

    if overrun not in OVERRUN_POLICIES:
        raise UsageError(f"--overrun {overrun!r}: use one of {', '.join(OVERRUN_POLICIES)}")
    backend = open_backend(rig_url)
    overrides = {f"{component}.overrun": OVERRUN_POLICIES[overrun], **(overrides or {})}
    period = step if step is not None else backend.period
    with hil_session(component, priority, warn, report) as session:
        return run_system(system, stop_time=stop_time, step=period, parameter_sets=parameter_sets,
                          overrides=overrides, record=record, output=output, backend="fmu", keep=output is None,
                          replace={component: lambda name: RigComponent(name, backend, period, tap)}, session=session,
                          tap=tap)


# -- the virtual rig --------------------------------------------------------------------------
def rig_plant_params(system: str | None, parameter_sets, overrides):
    """The virtual rig's plant: the system's plant parameter sets (if a system is given)
    then ``overrides`` (plant.var=value), validated."""
    from fmus.models import ParameterError, PlantParams

    values: dict = {}
    if system is not None:  # read in place (nothing unpacked)
        from orchestrator.cosim.ssp import describe_system
        values.update(describe_system(system).start_values(list(parameter_sets)).get("plant", {}))
    elif parameter_sets:
        raise UsageError("--parameter-set needs --system SYSTEM.ssp (the sets are in the system file)")
    for full, value in (overrides or {}).items():
        comp, _, var = full.partition(".")
        if comp != "plant":
            raise UsageError(f"--set {full}: the rig simulates the plant only; use plant.VARIABLE=VALUE")
        values[var] = value
    try:
        return PlantParams.from_flat(values)
    except ParameterError as exc:
        raise UsageError(f"the rig's plant: {exc}") from None


def serve_rig(listen: str, plant, *, faults=(), log_path=None, watchdog: float = 0.05, limit: float = 20.0,
              seed: int = 0, once: bool = False, priority: int | None = 50, announce=print, capture=None) -> int:
    """Run the virtual rig until SIGINT/SIGTERM (or, with ``once``, until the master
    deregisters); returns the exit status (0, 130, 143)."""
    from .backends import parse_rig_url, udp_address
    from .realtime import RealTime
    from .rig import rig_description
    from .virtual_rig import VirtualRig

    scheme, where, query = parse_rig_url(listen)
    transport, pty_peer = None, None
    if scheme == "udp":
        host, port = udp_address(where, listen, any_port=True)
        if port == 0:  # a free port, chosen by the system (tests, parallel rigs): announced below
            transport, port = _free_udp_port(host, listen)
            listen = f"udp://{host}:{port}"
    elif scheme == "serial":
        host, port = "0.0.0.0", 1
        transport, pty_peer, listen = _serial_endpoint(where, query, listen)
    else:
        raise UsageError(f"--listen {listen!r}: the virtual rig listens on udp://HOST:PORT or serial://PATH "
                         "(serial://pty makes a pseudo-terminal)")
    description = rig_description(host, port)
    period = description.time_resolutions[0].numerator / description.time_resolutions[0].denominator
    try:
        rig = VirtualRig(description, plant, transport=transport, faults=tuple(faults), log_path=log_path,
                         watchdog_steps=max(1, round(watchdog / period)), limit=limit, seed=seed, capture=capture)
    except OSError as exc:
        raise UsageError(f"--listen {listen}: {exc.strerror or exc}") from None
    stopped = {"signal": None}

    def stop(signum, frame):
        stopped["signal"] = signum
        rig.request_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    if once:
        rig.on_deregister = rig.request_stop
    with RealTime(priority) as rt:
        for w in rt.warnings:
            print(f"cosim rig: warning: {w}", file=sys.stderr)
        announce(f"virtual rig listening on {listen} ({1 / period:g} Hz, watchdog {watchdog * 1e3:g} ms)")
        sys.stdout.flush()
        try:
            rig.serve_forever()
        finally:
            rig.close()
            if pty_peer is not None:
                import os
                os.close(pty_peer)
    if stopped["signal"] is not None:  # the way a rig is ended: said in one line, as every command does
        log = f"; its log: {log_path}" if log_path else ""
        print(f"cosim: rig stopped by {signal.Signals(stopped['signal']).name}{log}",
              file=sys.stderr)
    return {None: 0, signal.SIGINT: 130, signal.SIGTERM: 143}[stopped["signal"]]


def _free_udp_port(host: str, listen: str):
    """A UDP transport bound to a port the system chose on host, and that port."""
    from .dcp.transport import UdpTransport

    try:
        transport = UdpTransport((host, 0))
    except OSError as exc:
        raise UsageError(f"--listen {listen}: {exc.strerror or exc}") from None
    return transport, transport.local_address[1]


def _serial_endpoint(where: str, query: dict, listen: str):
    """serial://pty: a new pseudo-terminal (the rig holds the master end; the host opens
    the path printed); else the tty at PATH."""
    import os
    import termios
    import tty

    from .dcp import SerialTransport

    baud = int(query.get("baud", "115200"))
    if where in ("pty", "/pty"):
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        path = os.ttyname(slave)
        return SerialTransport(master, baudrate=baud), slave, f"serial://{path}?baud={baud}"
    try:
        return SerialTransport(where, baudrate=baud), None, listen
    except OSError as exc:
        raise UsageError(f"--listen {listen}: cannot open {where}: {exc.strerror or exc}") from None
