"""A generic DCP 1.0 slave in soft real-time mode (SRT), over UDP or a serial link.

Three parts, as DCPLib splits its slave (AbstractDcpManagerSlave, the timing threads of
DcpManagerSlave, the driver):

- :class:`.protocol.SlaveProtocol`: the state, the configuration and the (state, PDU)
  -> next states table, with no socket (its module docstring lists the checks in their
  order; each request's own checks are :mod:`.checks`);
- :class:`.clock.TickClock`: the sample clock, tick k due at t0 + k * period;
- :class:`DcpSlave` (here): the serving loop over a transport (a selector with a
  microsecond timeout, epoll's is milliseconds), the data sockets the configuration asks
  for, a thread, and the hooks a subclass overrides.

Hooks: on_configure, on_initialize, on_run, on_inputs, step, on_stop, on_watchdog,
on_deregister and safe_state. safe_state is called on every way out: STC_stop,
STC_deregister, any error (a hook raising, a socket error), and close().
"""
from __future__ import annotations

import logging
import selectors
import socket
import threading
import time
from typing import Mapping, Protocol

from .clock import TickClock
from .constants import ErrorCode
from .description import SlaveDescription
from .protocol import SlaveConfiguration, SlaveProtocol, SlaveStats  # noqa: F401 (SlaveStats: re-exported)
from .transport import Transport, UdpTransport

log = logging.getLogger(__name__)

__all__ = ["DcpSlave", "Timer"]


class Timer(Protocol):
    """Something the serving loop wakes up for: the tick clock, a delayed send."""

    def next_deadline_ns(self) -> int | None: ...

    def fire(self, now_ns: int) -> None: ...


class DcpSlave:
    """A DCP slave in SRT mode. Subclass it and override the hooks.

    Parameters
    ----------
    description : SlaveDescription
        The slave's .dcpx: uuid, variables, time resolutions, control address.
    transport : Transport or None
        Where control PDUs arrive; default a UDP socket at the description's
        ``host:port``.
    watchdog_steps : int or None
        In RUNNING, call :meth:`on_watchdog` once when this many ticks passed without a
        DAT_input_output; None disables the watchdog.
    catch_up : bool
        When the loop is more than a period late: False skips the missed ticks (counted
        in ``clock.stats.skipped``), True runs each of them, as a device whose hardware
        clock sampled on time and whose data only arrive late.

    Attributes
    ----------
    protocol : SlaveProtocol
        The state machine: ``state``, ``values``, ``configuration``, ``stats``, ... (also
        readable here, see the properties).
    clock : TickClock
    timers : list of Timer
        Woken up by the serving loop besides the clock (a subclass may add its own).
    """

    def __init__(self, description: SlaveDescription, transport: Transport | None = None,
                 *, watchdog_steps: int | None = None, catch_up: bool = False) -> None:
        self.description = description
        self.transport: Transport = (transport if transport is not None else
                                     UdpTransport((description.host, description.port)))
        self.clock = TickClock(catch_up=catch_up)
        self.protocol = SlaveProtocol(description, self, self.transmit, self.clock,
                                      link=self.transport.protocol, watchdog_steps=watchdog_steps)
        self.clock.on_tick = self.protocol.tick_at
        self.timers: list[Timer] = [self.clock]
        self._names = {v.name: v for v in description.variables}
        self._data_transports: dict[tuple[str, int], Transport] = {}
        self._selector: selectors.BaseSelector | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # --- the protocol's state, for the hooks --------------------------------------------
    state = property(lambda self: self.protocol.state)
    dcp_id = property(lambda self: self.protocol.dcp_id)
    values = property(lambda self: self.protocol.values)
    configuration = property(lambda self: self.protocol.configuration)
    error_code = property(lambda self: self.protocol.error_code)
    stats = property(lambda self: self.protocol.stats)
    tick = property(lambda self: self.protocol.tick, doc="index of the current (or last) tick")
    tick_deadline_ns = property(lambda self: self.protocol.tick_deadline_ns,
                                doc="time.monotonic_ns deadline of that tick")
    watchdog_tripped = property(lambda self: self.protocol.watchdog_tripped,
                                doc="latched when the watchdog fires; cleared by STC_run from CONFIGURED")

    # --- hooks (override) --------------------------------------------------------------
    def on_configure(self, config: SlaveConfiguration) -> None:
        """CONFIGURING: apply the configuration (open the hardware, allocate buffers)."""

    def on_initialize(self) -> None:
        """INITIALIZING: establish a consistent initial state, compute the outputs."""

    def on_run(self, start_time: int) -> None:
        """Entering RUNNING (second STC_run); ``start_time`` Unix s, 0 = now."""

    def on_inputs(self, data_id: int, values: Mapping[int, int | float]) -> None:
        """A DAT_input_output arrived; ``values`` {vr: value} are already in ``values``."""

    def step(self) -> None:
        """One tick of the slave's clock (SYNCHRONIZING, SYNCHRONIZED, RUNNING).

        Read inputs from and write outputs to :attr:`values` (or get/set). Act on the
        hardware only in RUNNING, and not while :attr:`watchdog_tripped`.
        """

    def on_stop(self) -> None:
        """STOPPING: end the run (safe_state follows)."""

    def on_watchdog(self) -> None:
        """RUNNING and no DAT_input_output for ``watchdog_steps`` ticks (called once)."""

    def on_deregister(self) -> None:
        """Back in ALIVE after STC_deregister (the master has gone)."""

    def safe_state(self) -> None:
        """Put the hardware in its safe state (0 V, amplifier disabled). Must not fail."""

    def transmit(self, data: bytes, peer) -> None:
        """Send one PDU on the control transport (a subclass may delay or drop it)."""
        self.transport.send(data, peer)

    # --- values by name ----------------------------------------------------------------
    def get(self, name: str) -> int | float:
        """The value of a variable by name."""
        return self.values[self._variable(name).value_reference]

    def set(self, name: str, value: int | float) -> None:
        """Set a variable by name; the value is checked against its data type."""
        var = self._variable(name)
        self.values[var.value_reference] = var.check_value(value)

    def _variable(self, name: str):
        try:
            return self._names[name]
        except KeyError:
            raise KeyError(f"slave {self.description.name!r} has no variable {name!r}; "
                           f"it has {sorted(self._names)}") from None

    def handle_datagram(self, datagram: bytes, peer) -> None:
        """Process one received datagram (public for tests and custom transports)."""
        self.protocol.receive(datagram, peer)

    def enter_error(self, error_code: ErrorCode = ErrorCode.PROTOCOL_ERROR_GENERIC, reason: str = "") -> None:
        """For subclasses: go to ERROR_HANDLING, safe state, then ERROR_RESOLVED (from a hook)."""
        self.protocol.enter_error(error_code, reason)

    # --- running -----------------------------------------------------------------------
    def start(self) -> "DcpSlave":
        """Serve in a background thread (daemon); returns self."""
        if self._thread is not None:
            raise RuntimeError("the slave is already running")
        self._thread = threading.Thread(target=self.serve_forever, name=f"dcp-slave-{self.description.name}",
                                        daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask the serving loop to end (safe state, transports closed) at its next turn;
        safe from a signal handler or another thread."""
        self._closing.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def close(self, timeout: float = 5.0) -> None:
        """Stop serving, put the hardware in its safe state, close the transports."""
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._thread is None or not self._thread.is_alive():
            self._shutdown("close")
        else:  # the serving thread is stuck in a hook: make the hardware safe anyway
            log.critical("DCP slave %s: serving thread did not stop within %g s", self.description.name, timeout)
            self.protocol.safe("close (serving thread stuck)")

    def __enter__(self) -> "DcpSlave":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def serve_forever(self) -> None:
        """Serve PDUs and run the timers until close(). Safe state on every way out."""
        self._selector = selectors.SelectSelector()  # microsecond timeouts (epoll: ms)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._selector.register(self.transport, selectors.EVENT_READ, self.transport)
        try:
            while not self._closing.is_set():
                for key, _ in self._selector.select(self._timeout()):
                    if key.data is None:
                        self._drain_wake()
                    else:
                        self._receive_from(key.data)
                now = time.monotonic_ns()
                for timer in self.timers:
                    due = timer.next_deadline_ns()
                    if due is not None and now >= due:
                        timer.fire(now)
        except BaseException as exc:  # socket error, a bug: leave safely, then re-raise
            log.exception("DCP slave %s: main loop failed", self.description.name)
            self.protocol.enter_error(ErrorCode.PROTOCOL_ERROR_GENERIC, f"main loop failed: {exc!r}",
                                      notify=not isinstance(exc, OSError))
            raise
        finally:
            self._shutdown("close")

    def _timeout(self) -> float | None:
        """Seconds to the earliest timer, None when none is set."""
        deadlines = [d for d in (t.next_deadline_ns() for t in self.timers) if d is not None]
        if not deadlines:
            return None
        return max(0.0, (min(deadlines) - time.monotonic_ns()) * 1e-9)

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(64):
                pass
        except BlockingIOError:
            pass

    def _receive_from(self, transport: Transport) -> None:
        for datagram, peer in transport.receive():
            self.protocol.receive(datagram, peer)
        self._sync_data_inputs()

    def _sync_data_inputs(self) -> None:
        """A UDP socket for each address the configuration receives DAT on, besides the
        control socket's; closed when the configuration is cleared."""
        control = getattr(self.transport, "local_address", None)
        wanted = {(ip, port) for ip, port in self.protocol.listening_addresses()
                  if control is None or not (port == control[1] and ip in (control[0], "0.0.0.0"))}
        for address in set(self._data_transports) - wanted:
            self._close_data_input(address)
        for address in wanted - set(self._data_transports):
            extra = UdpTransport(address, tx_filter=None)
            self._data_transports[address] = extra
            if self._selector is not None:
                self._selector.register(extra, selectors.EVENT_READ, extra)

    def _close_data_input(self, address) -> None:
        extra = self._data_transports.pop(address)
        if self._selector is not None:
            try:
                self._selector.unregister(extra)
            except (KeyError, ValueError):
                pass
        extra.close()

    def _shutdown(self, reason: str) -> None:
        if self._closed:
            return
        self._closed = True
        self.protocol.stop_clock()
        self.protocol.safe(reason)
        for address in list(self._data_transports):
            self._close_data_input(address)
        if self._selector is not None:
            self._selector.close()
        self.transport.close()
        self._wake_r.close()
        self._wake_w.close()

