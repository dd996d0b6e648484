"""The DCP slave's sample clock: absolute tick deadlines on the monotonic clock.

STC_run (from CONFIGURED) starts it at ``start_time`` (Unix seconds, 0 = now); tick k is
due at ``t0 + k * numerator / denominator`` seconds, computed in integer nanoseconds from
t0 (never "previous tick + period"), so lateness never accumulates. The serving loop asks
:meth:`TickClock.next_deadline_ns` for its select timeout and calls
:meth:`TickClock.fire` when that time has come; ``fire`` runs the due tick through the
``on_tick(k, deadline_ns)`` callback (the protocol's :meth:`.protocol.SlaveProtocol.tick_at`).

A tick later than one period: by default the missed ticks are skipped and counted
(``stats.skipped``; the tick index then shows the gap to the master). With ``catch_up``
every missed tick runs at once, as a DAQ whose hardware clock sampled on time and whose
data only leave late (the virtual rig).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

#: lateness histogram bucket upper edges, ns (the last bucket is everything above)
LATENESS_EDGES_NS = (100_000, 500_000, 1_000_000, 5_000_000)


@dataclass
class ClockStats:
    """How the ticks ran: counts, lateness maximum and histogram (plain ints)."""

    ticks: int = 0             # ticks executed
    skipped: int = 0           # ticks skipped because the loop was more than a period late
    max_lateness_ns: int = 0
    lateness_histogram: list[int] = field(default_factory=lambda: [0] * (len(LATENESS_EDGES_NS) + 1))

    def count(self, late_ns: int) -> None:
        self.ticks += 1
        self.max_lateness_ns = max(self.max_lateness_ns, late_ns)
        for i, edge in enumerate(LATENESS_EDGES_NS):
            if late_ns < edge:
                self.lateness_histogram[i] += 1
                return
        self.lateness_histogram[-1] += 1


class TickClock:
    """A fixed-rate tick source with absolute deadlines (see the module docstring).

    Parameters
    ----------
    on_tick : callable ``(k, deadline_ns)``
        Runs tick k; set later with :attr:`on_tick` when the protocol is built after.
    catch_up : bool
        More than a period late: run every missed tick (True) or skip them (False).
    monotonic_ns, time_ns
        The clocks (tests may give others).
    """

    def __init__(self, on_tick: Callable[[int, int], None] | None = None, *, catch_up: bool = False,
                 monotonic_ns=time.monotonic_ns, time_ns=time.time_ns) -> None:
        self.on_tick = on_tick
        self.catch_up = catch_up
        self._monotonic_ns, self._time_ns = monotonic_ns, time_ns
        self.stats = ClockStats()
        self._t0: int | None = None
        self._num, self._den = 1, 1000
        self._next = 0

    @property
    def running(self) -> bool:
        return self._t0 is not None

    @property
    def period_ns(self) -> int:
        return self._num * 1_000_000_000 // self._den

    def monotonic_at(self, unix_s: int) -> int:
        """The monotonic time of a Unix time in s (0 = now)."""
        now = self._monotonic_ns()
        return now if unix_s == 0 else now + max(0, unix_s * 1_000_000_000 - self._time_ns())

    def start(self, time_res: tuple[int, int], start_time: int = 0) -> None:
        """Tick 0 at ``start_time`` (Unix s, 0 = now), one tick every num/den s."""
        self._num, self._den = time_res
        self._t0 = self.monotonic_at(start_time)
        self._next = 0

    def stop(self) -> None:
        self._t0 = None

    def deadline(self, k: int) -> int:
        """Tick k's deadline, monotonic ns."""
        return self._t0 + (k * self._num * 1_000_000_000) // self._den

    def next_deadline_ns(self) -> int | None:
        return self.deadline(self._next) if self._t0 is not None else None

    def fire(self, now_ns: int | None = None) -> None:
        """Run the tick due by now, if any. More than a period late: skip the missed ticks
        first, or (``catch_up``) run the oldest one; the serving loop calls again at once
        (its select timeout is 0 while a tick is overdue), so PDUs are served in between."""
        now = self._monotonic_ns() if now_ns is None else now_ns
        if self._t0 is None or now < self.deadline(self._next):
            return
        late = now - self.deadline(self._next)
        period = self.period_ns
        if late >= period > 0 and not self.catch_up:  # more than a period late: skip, don't burst
            skip = late // period
            self.stats.skipped += skip
            self._next += skip
            late = now - self.deadline(self._next)
        k = self._next
        self._next += 1
        self.stats.count(late)
        self.on_tick(k, self.deadline(k))
