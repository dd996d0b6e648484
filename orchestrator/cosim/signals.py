"""One policy for SIGINT and SIGTERM, in every command and every phase.

What a signal does depends on the phase the process is in (:func:`mode`):

- ``EXIT``: nothing has started (the interpreter is importing, the command line is
  being checked): there is nothing to clean up, so the process ends at once, with one
  line on stderr and exit status 130 (SIGINT) or 143 (SIGTERM).
- ``RAISE`` (the default once a command works): :class:`Stopped` is raised where the
  code is, like KeyboardInterrupt but for both signals, so every ``finally`` and
  ``with`` on the way out runs (temporary files removed, locks released, child
  processes stopped). Pure computations (a fit, a report's figures, a build) stop
  within milliseconds without having to look.
- ``DEFER`` (:func:`deferred`): the handler only records the signal and the code looks
  at safe points (between two steps, between loading two components, in the slices of
  a sleep or a wait) and stops there: in the stepping loop the run ends like a completed
  one with what was recorded (``RunStats.interrupted``); elsewhere :func:`check`
  raises :class:`Stopped`. Used around FMU calls (a Python exception raised inside an
  FMU's callback becomes fmi2Fatal and corrupts the instance: 4 aborts and 25 "Fatal py
  exception" in 115 trials of Ctrl-C while FMUs loaded) and around publishing an
  output (a set is renamed into place whole, or not at all).

In the RAISE phase the exception is never raised while an FMU call is on the stack
(a pythonfmu slave runs in this interpreter, called back from its C library: an
exception in its import or its methods becomes fmi2Fatal, or a crash): the code that
makes FMU calls and the FMUs' own folders are registered (:func:`protect`: fmpy, each
extracted FMU, the logger callbacks of the master's FMU component), and when the signal
finds one of their frames on the stack the raise is put off to a timer that looks again
every millisecond, so it happens as soon as the FMU call has returned.

Only the first signal raises; later ones are recorded. The command line installs the
policy first thing (:func:`install`); library use without it gets the DEFER behaviour
for the length of a run (:func:`scope`).
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

__all__ = ["Stopped", "install", "requested", "check", "scope", "sleep", "exit_status", "reset", "mode",
           "deferred", "protect", "set_mode", "EXIT", "RAISE", "DEFER", "EXIT_STATUS"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}
EXIT, RAISE, DEFER = "exit", "raise", "defer"
_state = {"signal": None, "installed": False, "mode": DEFER, "raised": False}


class Stopped(BaseException):
    """A stop was requested by a signal (raised where the code was, or at a safe point)."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return EXIT_STATUS.get(self.signum, 130)


_protected: list[str] = []  # folders of code an exception must not be raised in
_protected_code: set = set()  # functions (code objects) likewise: callbacks an FMU makes
RETRY_S = 0.001


def protect(what) -> None:
    """Never raise Stopped while ``what`` is on the stack: a folder of code (a library's,
    an FMU's extracted files) or a function (a callback the FMU's C library calls)."""
    code = getattr(what, "__code__", None)
    if code is not None:
        _protected_code.add(code)
        return
    entry = os.path.join(os.path.realpath(what), "")
    if entry not in _protected:
        _protected.append(entry)


def _in_protected(frame) -> bool:
    if not _protected and not _protected_code:
        return False
    prefixes = tuple(_protected)
    while frame is not None:
        code = frame.f_code
        name = code.co_filename
        if code in _protected_code or name.startswith(prefixes) or (
                prefixes and not name.startswith("<") and os.path.realpath(name).startswith(prefixes)):
            return True
        frame = frame.f_back
    return False


def _raise_now(frame) -> None:
    """In the RAISE phase: raise Stopped here, or a little later if here is an FMU's code."""
    if _state["mode"] != RAISE or _state["raised"] or _state["signal"] is None:
        return
    if _in_protected(frame):
        signal.setitimer(signal.ITIMER_REAL, RETRY_S)  # look again when the FMU call may have returned
        return
    _state["raised"] = True
    raise Stopped(_state["signal"])


def _handler(signum, frame) -> None:
    if _state["signal"] is None:
        _state["signal"] = signum
    if _state["mode"] == EXIT:
        os.write(2, f"cosim: stopped by {signal.Signals(signum).name} before anything started\n".encode())
        os._exit(EXIT_STATUS.get(signum, 130))
    _raise_now(frame)


def _on_alarm(signum, frame) -> None:
    _raise_now(frame)


def _unraisable(info) -> None:
    """sys.unraisablehook: a Stopped raised where an exception cannot leave (a finalizer,
    a weakref callback the collector ran: the soak found a compare whose signal landed in
    WeakSet._remove, printed as "Exception ignored" and lost) is raised again as soon as
    the code is back in an ordinary frame, looked for every millisecond."""
    if isinstance(info.exc_value, Stopped):
        _state["raised"] = False
        signal.setitimer(signal.ITIMER_REAL, RETRY_S)
        return
    _previous_unraisable(info)


_previous_unraisable = sys.unraisablehook


def install() -> None:
    """Take SIGINT and SIGTERM from now on, in the EXIT phase (main thread only; the
    command line calls it before anything else is imported)."""
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNALS:
            signal.signal(sig, _handler)
        signal.signal(signal.SIGALRM, _on_alarm)
        sys.unraisablehook = _unraisable
        _state["installed"] = True
        _state["mode"] = EXIT


def set_mode(new: str) -> str:
    """Enter a phase (EXIT, RAISE or DEFER); returns the previous one. Entering RAISE
    with a signal already recorded raises it at once."""
    if new not in (EXIT, RAISE, DEFER):
        raise ValueError(f"unknown signal mode {new!r}")
    old, _state["mode"] = _state["mode"], new
    if new == RAISE and _state["signal"] is not None and not _state["raised"]:
        _state["raised"] = True
        raise Stopped(_state["signal"])
    return old


def raised() -> bool:
    """Whether the recorded signal was raised already (a command then reports it itself)."""
    return _state["raised"]


def mode() -> str:
    return _state["mode"]


@contextlib.contextmanager
def deferred(reraise: bool = True):
    """Signals are only recorded inside the block (FMU calls, publishing an output).

    On leaving it normally, a signal recorded inside is raised as :class:`Stopped` if
    the phase outside is RAISE, unless ``reraise=False``: the block reported the stop
    itself (a run that returns its interrupted result)."""
    old = _state["mode"]
    if old == EXIT or not _state["installed"]:
        yield  # nothing to defer to (start-up), or library use without the policy
        return
    _state["mode"] = DEFER
    try:
        yield
    finally:
        _state["mode"] = old
        if not reraise and _state["signal"] is not None:
            # the block reported the stop itself (a run returned interrupted): it counts as
            # the one raise, so a later signal (a parent passing it on again) cannot raise
            # in the clean-up that follows (a temporary folder half removed)
            _state["raised"] = True
    if reraise and old == RAISE and _state["signal"] is not None and not _state["raised"]:
        _state["raised"] = True
        raise Stopped(_state["signal"])


def reset() -> None:
    """Forget a recorded signal (a worker process that starts a new task)."""
    _state["signal"] = None
    _state["raised"] = False


def requested() -> int | None:
    """The signal received, if any."""
    return _state["signal"]


def check() -> None:
    """A safe point: raise Stopped if a signal came."""
    if _state["signal"] is not None:
        _state["raised"] = True
        raise Stopped(_state["signal"])


@contextlib.contextmanager
def scope():
    """The DEFER policy for the length of the block when the command line did not
    install one (library use); the handlers are restored after."""
    if _state["installed"] or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _handler) for sig in SIGNALS}
    old, _state["mode"] = _state["mode"], DEFER
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _state["mode"] = old
        reset()


def sleep(seconds: float, slice_s: float = 0.05) -> bool:
    """Sleep, in slices, until the time is up or a signal came (then True, at once; in
    the RAISE phase the handler raises from inside the sleep)."""
    end = time.monotonic() + seconds
    while True:
        if _state["signal"] is not None:
            return True
        left = end - time.monotonic()
        if left <= 0:
            return False
        time.sleep(min(left, slice_s))


def exit_status(signum: int | None) -> int:
    return EXIT_STATUS.get(signum, 0) if signum else 0
