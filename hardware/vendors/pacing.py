"""Pacing on the host clock: absolute deadlines with clock_nanosleep (for a device that
does not own the sample clock, the LabJack)."""
from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time

__all__ = ["HostClock", "sleep_until"]


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


TIMER_ABSTIME = 1  # <time.h>: the request is an absolute time on the clock
EINTR = 4
SPIN_NS = 200_000  # without clock_nanosleep: sleep to the deadline minus this, then spin


def _load_clock_nanosleep():
    """The C library's clock_nanosleep (Python's time module has none), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int  # 0, or the error number itself (not -1 and errno)
    return fn


_CLOCK_NANOSLEEP = _load_clock_nanosleep()


def sleep_until(deadline_ns: int, nanosleep=_CLOCK_NANOSLEEP) -> None:
    """Sleep until ``time.monotonic_ns()`` reaches ``deadline_ns`` (an absolute deadline,
    so a late wake-up does not shift the next one): clock_nanosleep(CLOCK_MONOTONIC,
    TIMER_ABSTIME) where the C library has it (the clock behind time.monotonic on Linux),
    else time.sleep to 0.2 ms before the deadline and a spin for the rest."""
    if nanosleep is not None:
        request = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
        while nanosleep(time.CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(request), None) == EINTR:
            pass  # a signal: Python runs its handler between these calls, then sleep on to the same deadline
        return
    coarse = deadline_ns - SPIN_NS - time.monotonic_ns()
    if coarse > 0:
        time.sleep(coarse * 1e-9)
    while time.monotonic_ns() < deadline_ns:
        pass


class HostClock:
    """The host's monotonic clock and an absolute-deadline sleep on it: the LabJack
    backend's time base (tests give the backend a simulated clock instead)."""

    now_ns = staticmethod(time.monotonic_ns)
    sleep_until = staticmethod(sleep_until)


