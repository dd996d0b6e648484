"""The comparison's numbers and figures from a run's rows as they are recorded.

A run of ``compare`` or ``sweep`` gives its rows to a sink (:class:`RunSink`) a block
at a time instead of keeping them: the metrics over the window (:class:`WindowMetrics`,
the same definitions as :func:`.experiment.metrics`) and every n-th row for the figures
(:class:`Decimated`) are kept, so a run's memory does not grow with its span.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .experiment import Metrics

__all__ = ["WindowMetrics", "Decimated", "RunSink", "plot_every"]

MAX_PLOT_POINTS = 5_000  # per series in a figure (a 40 s run at every 10th step: 4001)


def plot_every(rows: int, at_least: int = 10) -> int:
    """Keep every n-th row: at least every ``at_least``-th, and at most MAX_PLOT_POINTS in all."""
    return max(at_least, math.ceil(rows / MAX_PLOT_POINTS))


class WindowMetrics:
    """RMS and max of q_true - q_d and RMS of u over t in [t0, t1] (as :func:`.experiment.metrics`),
    accumulated block by block."""

    def __init__(self, window: tuple[float, float], columns: Sequence[str]):
        self.t0, self.t1 = window[0] - 1e-9, window[1] + 1e-9
        cols = ["time", *columns]
        self._q, self._qd, self._u = (cols.index(n) for n in ("plant.q_true", "trajectory.q_d", "controller.u"))
        self.n = 0
        self._e2 = self._u2 = 0.0
        self._emax = 0.0

    def add(self, block: np.ndarray) -> None:
        t = block[:, 0]
        sel = (t >= self.t0) & (t <= self.t1)
        if not sel.any():
            return
        e = block[sel, self._q] - block[sel, self._qd]
        u = block[sel, self._u]
        self.n += int(sel.sum())
        self._e2 += float(np.dot(e, e))
        self._u2 += float(np.dot(u, u))
        self._emax = max(self._emax, float(np.max(np.abs(e))))

    def metrics(self) -> Metrics:
        if not self.n:
            return Metrics(float("nan"), float("nan"), float("nan"))
        return Metrics(math.sqrt(self._e2 / self.n), self._emax, math.sqrt(self._u2 / self.n))


class Decimated:
    """Every ``every``-th row (row 0 first), in blocks of their own."""

    def __init__(self, every: int):
        self.every = every
        self._seen = 0
        self._parts: list[np.ndarray] = []

    def add(self, block: np.ndarray) -> None:
        first = (-self._seen) % self.every  # the first row of this block that falls on the grid
        self._parts.append(block[first::self.every].copy())
        self._seen += len(block)

    def series(self, columns: Sequence[str]) -> dict[str, list[float]]:
        data = np.concatenate(self._parts) if self._parts else np.empty((0, len(columns) + 1))
        return {name: data[:, i].tolist() for i, name in enumerate(["time", *columns])}


class RunSink:
    """What a run of the comparison keeps: its window metrics and, if asked, its decimated rows."""

    def __init__(self, window: tuple[float, float], columns: Sequence[str], every: int | None = None):
        self.columns = list(columns)
        self.window = WindowMetrics(window, columns)
        self.rows = Decimated(every) if every else None

    def __call__(self, block: np.ndarray) -> None:
        self.window.add(block)
        if self.rows is not None:
            self.rows.add(block)

    def series(self) -> dict[str, list[float]]:
        return self.rows.series(self.columns) if self.rows is not None else {}
