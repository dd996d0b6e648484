"""The scope of a live run, on the run's side: the tap its loop writes to, and the
server process that serves the page.

The server runs in a process of its own (``python -m orchestrator.scope.server``), at
normal priority and niceness 10, started before the run loads anything: it never holds
the run's interpreter lock, and a real-time loop (SCHED_FIFO when granted) preempts it.
The loop hands it rows through a shared-memory ring (:mod:`.ring`) and nothing else:
the only other traffic is a few lines on the server's standard input (the columns when
the run begins, the outcome when it ends), written without blocking. The server sends
SIGINT to this process when the page's stop control is confirmed: the run then stops the
way Ctrl-C stops it (orchestrator/cosim/signals.py: at the next safe point, rig in its
safe state, log kept, exit 130).
"""
from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np

from orchestrator.cosim import signals
from orchestrator.cosim.errors import CosimError, UsageError

from .address import Address, bind
from .page import check_page
from .ring import RingWriter, create_memory

__all__ = ["Tap", "LiveScope", "live_scope", "HIL_COLUMNS"]

#: what the HIL tap adds to every row, whatever was recorded: this sample's lateness (s),
#: its cycle time from sample in to command out (s), the missed deadlines so far
HIL_COLUMNS = ("hil.lateness", "hil.cycle", "hil.misses")
READY_TIMEOUT_S = 30.0
LINGER_S = 1.5  # at most, after the run: the server hands the outcome to every page, then ends


class Tap:
    """What the run calls; every call returns at once and none waits for the page.

    - :meth:`begin` once, before the first step (the master, with the recorded names);
    - :meth:`row` at every recorded step with the row the recorder stored (the master);
    - :meth:`sample` for a rig, at every sample once its command went out (the adapter's
      timing monitor), filling the row of that step.
    """

    def __init__(self, scope: "LiveScope", extra: tuple[str, ...] = ()):
        self._scope, self.extra = scope, tuple(extra)
        self._ring: RingWriter | None = None
        self._slot: np.ndarray | None = None  # the row being filled
        self._staged = self._sampled = False

    def begin(self, names, start_time: float, stop_time: float, step: float) -> None:
        columns = ["time", *names, *self.extra, "wall"]  # wall: the monotonic clock at the row
        self._close_ring()
        self._ring = RingWriter(self._scope.memory, len(columns))
        self._n, self._wall = 1 + len(names), len(columns) - 1
        self._staged = False
        self._scope.send({"begin": {"columns": columns, "start_time": start_time, "stop_time": stop_time,
                                    "step": step, "capacity": self._ring.capacity}})

    def row(self, row: np.ndarray) -> None:
        """The step's recorded row (time first), as the recorder stored it."""
        if self._staged:
            self._publish()
        slot = self._slot = self._ring.slot()
        slot[:self._n] = row
        slot[self._wall] = time.monotonic()
        self._staged, self._sampled = True, False

    def sample(self, lateness: float, cycle: float, misses: int) -> None:
        slot = self._slot
        if slot is not None:
            n = self._n
            slot[n], slot[n + 1], slot[n + 2] = lateness, cycle, misses
            self._sampled = True

    def _publish(self) -> None:
        if self.extra and not self._sampled:  # no sample's timing for this row (a run's last point)
            self._slot[self._n:self._wall] = np.nan
        self._ring.publish()

    def flush(self) -> None:
        """Publish the last row (the run ended)."""
        if self._staged:
            self._publish()
            self._staged, self._slot = False, None

    def _close_ring(self) -> None:
        if self._ring is not None:
            self.flush()
            self._slot = None
            self._ring.close()
            self._ring = None


class LiveScope:
    """The server process of one live run, and the lines sent to it."""

    def __init__(self, address: Address, describe: dict, announce=print):
        self.address, self.describe, self.announce = address, describe, announce
        self.memory = create_memory()
        self.proc: subprocess.Popen | None = None
        self._ended = False

    def start(self) -> None:
        """Start the server, hand it the socket and the ring, wait until it serves."""
        sock = self.address.sock
        config = {"mode": "live", "socket_fd": sock.fileno(), "memory_fd": self.memory, "parent": os.getpid(),
                  "token": self.address.token, "describe": self.describe}
        self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator.scope.server"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, pass_fds=(sock.fileno(), self.memory),
                                     start_new_session=True)  # a Ctrl-C at the terminal is the run's, not its
        try:
            self._write(json.dumps(config) + "\n", block=True)
            self._wait_ready()
        except BaseException:
            self.close()
            raise
        sock.close()  # the server has it
        os.set_blocking(self.proc.stdin.fileno(), False)
        self.announce(f"scope: {self.address.url}")

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        out = self.proc.stdout
        while time.monotonic() < deadline:
            signals.check()  # a signal while the server starts: stop like any other phase
            ready, _, _ = select.select([out], [], [], 0.05)
            if ready:
                line = out.readline().decode(errors="replace").strip()
                if line == "ready":
                    return
                raise UsageError(f"the scope's server did not start: {line or 'it exited'}")
        raise CosimError(f"the scope's server did not start within {READY_TIMEOUT_S:g} s")

    def send(self, message: dict) -> None:
        """One line to the server, never blocking (a line that does not fit is dropped)."""
        self._write(json.dumps(message, default=str) + "\n")

    def _write(self, text: str, block: bool = False) -> None:
        if self.proc is None or self.proc.stdin is None or self.proc.stdin.closed:
            return
        try:
            self.proc.stdin.write(text.encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, BlockingIOError, OSError):
            if block:
                raise

    def end(self, state: str, message: str, exit_status: int) -> None:
        if not self._ended:
            self._ended = True
            self.send({"end": {"state": state, "message": message, "exit": exit_status}})

    def close(self) -> None:
        """The server hands the outcome to the pages, then ends (made to after LINGER_S, or
        at once on a signal that comes meanwhile)."""
        if self.proc is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
            before, deadline = signals.requested(), time.monotonic() + LINGER_S
            while self.proc.poll() is None and time.monotonic() < deadline and signals.requested() == before:
                time.sleep(0.02)
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)
            self.proc.stdout.close()
            self.proc = None
        with contextlib.suppress(OSError):
            self.address.sock.close()
        if self.memory is not None:
            os.close(self.memory)
            self.memory = None


def _outcome(exc: BaseException) -> tuple[str, str, int]:
    if isinstance(exc, signals.Stopped):
        return "interrupted", str(exc), exc.exit_status
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted", "stopped by SIGINT", 130
    text = " ".join(str(exc).split())
    if isinstance(exc, UsageError):
        return "failed", f"bad input: {text}", 2
    if isinstance(exc, CosimError):
        where = f"at t = {exc.time:.6g} s: " if getattr(exc, "time", None) is not None else ""
        return "failed", where + text, 1
    return "failed", f"{type(exc).__name__}: {text}", 1


@contextlib.contextmanager
def live_scope(spec: str | None, *, remote: bool = False, describe: dict | None = None, extra=(), announce=print):
    """``with live_scope("8050") as tap: run_system(..., tap=tap)``; ``spec`` None: no scope
    (``tap`` is None). The page is served from here until the outcome is on it."""
    if spec is None:
        yield None
        return
    check_page()
    scope = LiveScope(bind(spec, remote=remote), dict(describe or {}), announce)
    scope.start()
    tap = Tap(scope, tuple(extra))
    try:
        yield tap
    except BaseException as exc:
        tap.flush()
        scope.end(*_outcome(exc))
        raise
    else:
        tap.flush()
        signum = signals.requested()
        if signum:
            scope.end("interrupted", f"stopped by {signal.Signals(signum).name}", signals.exit_status(signum))
        else:
            scope.end("completed", "", 0)
    finally:
        tap._close_ring()
        scope.close()
