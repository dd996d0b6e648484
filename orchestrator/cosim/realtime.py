"""Soft real-time pacing of the master to a target real-time factor.

The pacer sleeps until each step's wall-clock deadline (start + t_sim / RTF), then
measures how late the step started. Coarse sleeps hand the CPU back; the last
``spin`` seconds are busy-waited for accuracy. The report gives the measured RTF,
lateness percentiles and the number of overruns (steps that started more than one
step period late).

The lateness of every step goes into a :class:`LogHistogram` (fixed bins, 100 per
decade from 0.1 us to 100 s), so memory does not grow with the run: the count, the
overruns and the maximum are exact, a percentile is within half a bin (1.2 %).
"""
from __future__ import annotations

import math
import time

from . import signals
from .errors import UsageError

RTF_RANGE = (1e-6, 1e6)  # slow motion to fast forward; beyond, the deadlines mean nothing


class LogHistogram:
    """Counts of non-negative values in log-spaced bins (``per_decade`` bins a decade
    from ``low`` to ``high``; one bin below, one above), the exact count and maximum."""

    def __init__(self, low: float = 1e-7, high: float = 1e2, per_decade: int = 100):
        self.low, self.per_decade = low, per_decade
        self._log_low = math.log10(low)
        self.bins = int(round((math.log10(high) - self._log_low) * per_decade))
        self.counts = [0] * (self.bins + 2)  # [0]: below low (0 included); [-1]: above high
        self.n = 0
        self.max = 0.0

    def add(self, x: float) -> None:
        self.n += 1
        if x > self.max:
            self.max = x
        if x < self.low:
            self.counts[0] += 1
            return
        k = int((math.log10(x) - self._log_low) * self.per_decade) + 1
        self.counts[k if k <= self.bins else self.bins + 1] += 1

    def clear(self) -> None:
        self.__init__(self.low, 10 ** (self._log_low + self.bins / self.per_decade), self.per_decade)

    def percentile(self, p: float) -> float:
        """The p-th percentile (0-100): the geometric middle of its bin (0 below the range,
        the maximum above it)."""
        if not self.n:
            return 0.0
        rank = max(1, math.ceil(p / 100 * self.n))
        seen = 0
        for k, c in enumerate(self.counts):
            seen += c
            if seen >= rank:
                break
        if k == 0:
            return 0.0
        if k > self.bins:
            return self.max
        return min(self.max, 10 ** (self._log_low + (k - 0.5) / self.per_decade))


class Pacer:
    def __init__(self, rtf: float = 1.0, step: float = 1e-3, spin: float = 2e-4):
        if not (math.isfinite(rtf) and RTF_RANGE[0] <= rtf <= RTF_RANGE[1]):
            raise UsageError(f"real-time factor {rtf:g} is out of range; give one in "
                             f"[{RTF_RANGE[0]:g}, {RTF_RANGE[1]:g}] (1 = real time, 0.01 = 100 times slower)")
        self.rtf = float(rtf)
        self.period = step / self.rtf
        self.spin = spin
        self.lateness = LogHistogram()
        self.overruns = 0

    def start(self, t0: float) -> None:
        self.t0 = t0
        self.wall0 = time.perf_counter()
        self.lateness.clear()
        self.overruns = 0

    def wait(self, t: float) -> None:
        """Until step t's deadline; a signal ends the wait at once (Stopped)."""
        deadline = self.wall0 + (t - self.t0) / self.rtf
        now = time.perf_counter()
        if deadline - now > self.spin and signals.sleep(deadline - now - self.spin):
            signals.check()  # slow motion: act on SIGINT/SIGTERM within 50 ms, not after the step
        while time.perf_counter() < deadline:
            pass
        late = time.perf_counter() - deadline
        self.lateness.add(late)
        if late > self.period:
            self.overruns += 1

    def report(self) -> dict:
        wall = time.perf_counter() - self.wall0
        late = self.lateness
        sim = late.n * self.period * self.rtf
        return {
            "target_rtf": self.rtf,
            "measured_rtf": sim / wall if wall > 0 else float("nan"),
            "steps": late.n,
            "lateness_ms": {f"p{p}": late.percentile(p) * 1e3 for p in (50, 95, 99)} | {"max": late.max * 1e3},
            "overruns": self.overruns,
        }


def format_report(r: dict) -> str:
    lat = r["lateness_ms"]
    return (f"real time: target RTF {r['target_rtf']:g}, measured {r['measured_rtf']:.4f}; lateness "
            f"p50 {lat['p50']:.3f} ms, p95 {lat['p95']:.3f} ms, p99 {lat['p99']:.3f} ms, "
            f"max {lat['max']:.3f} ms; {r['overruns']} overruns in {r['steps']} steps")
