"""The live run as the server sees it: rows from the ring, decimated for display, kept
for a rolling window, and handed to each page when the page is ready for more.

Every row of the run passes through :meth:`LiveStream.poll` (25 times a second): the
lateness statistics and histogram are computed over every sample, the display keeps one
row per bucket of ``stride`` steps (the bucket's last row, a row of the run itself; the
timing columns the bucket's maximum, the status bits their or). A page gets, at each
poll, everything since its cursor, but only when its previous frame has left: a slow or
vanished page skips frames (and catches up with a bigger one), it never makes anything
wait, and nothing queues for it beyond one frame.
"""
from __future__ import annotations

import math
import os
import signal
import time

import numpy as np

from .ring import RingReader
from .views import decimation_modes, derive

__all__ = ["LiveStream", "DisplayStore", "Decimator", "LatenessStats", "to_json_list"]

DISPLAY_DT = 0.005     # s of run time per display row (at most)
KEEP_S = 120.0         # s of run time kept for the page's rolling window
STATUS_PERIOD = 0.25   # s between frames to a page when no rows came


def to_json_list(a: np.ndarray) -> list:
    """Floats as JSON takes them: repr round-trips each double; NaN and inf become null."""
    if np.isfinite(a).all():
        return a.tolist()
    return [x if math.isfinite(x) else None for x in a.tolist()]


class Decimator:
    """Full-rate rows -> one row per bucket of ``stride`` rows (rows carried between calls)."""

    def __init__(self, stride: int, maxed: list[int], ored: list[int]):
        self.stride, self.maxed, self.ored = stride, maxed, ored
        self._carry: np.ndarray | None = None

    def push(self, rows: np.ndarray, final: bool = False) -> np.ndarray:
        if self._carry is not None and len(self._carry):
            rows = np.concatenate([self._carry, rows])
        s = self.stride
        n = len(rows) // s * s
        full, self._carry = rows[:n], rows[n:]
        out = self._reduce(full.reshape(-1, s, rows.shape[1])) if n else np.empty((0, rows.shape[1]))
        if final and len(self._carry):
            out = np.concatenate([out, self._reduce(self._carry[None])])
            self._carry = None
        return out

    def gap(self) -> None:
        """Rows were lost: a bucket never spans the gap."""
        self._carry = None

    def _reduce(self, blocks: np.ndarray) -> np.ndarray:
        out = blocks[:, -1, :].copy()
        if self.maxed:
            out[:, self.maxed] = _nanmax(blocks[:, :, self.maxed])
        for c in self.ored:
            bits = np.nan_to_num(blocks[:, :, c]).astype(np.int64)
            out[:, c] = np.bitwise_or.reduce(bits, axis=1)
        return out


def _nanmax(x: np.ndarray) -> np.ndarray:
    filled = np.where(np.isnan(x), -np.inf, x).max(axis=1)
    return np.where(np.isneginf(filled), np.nan, filled)


class DisplayStore:
    """The decimated rows of the last ``capacity`` display rows, in a ring; row ``i``
    (global) is in slot ``i % capacity``."""

    def __init__(self, columns: int, capacity: int):
        self.rows = np.full((capacity, columns), np.nan)
        self.capacity = capacity
        self.count = 0

    @property
    def first(self) -> int:
        return max(0, self.count - self.capacity)

    def append(self, rows: np.ndarray) -> None:
        skip = max(0, len(rows) - self.capacity)  # more than the store holds: the newest
        self.count += skip
        rows = rows[skip:]
        self.rows[np.arange(self.count, self.count + len(rows)) % self.capacity] = rows
        self.count += len(rows)

    def since(self, index: int) -> tuple[int, np.ndarray]:
        start = max(index, self.first)
        slots = np.arange(start, self.count) % self.capacity
        return start, self.rows[slots]

    def index_at(self, t: float) -> int:
        """The first stored row at or after time t (column 0)."""
        start, rows = self.since(self.first)
        return start + int(np.searchsorted(rows[:, 0], t)) if len(rows) else self.count


class LatenessStats:
    """Every sample's lateness (ms): histogram counts, p50, p99 and max over the run."""

    def __init__(self, edges_ms: list[float]):
        self.edges = list(edges_ms)
        self.counts = np.zeros(len(self.edges) + 1, dtype=np.int64)
        self._values = np.empty(1 << 16)
        self.n = 0
        self._summary = {"p50": None, "p99": None, "max": None}
        self._when = 0.0

    def add(self, lateness_s: np.ndarray) -> None:
        x = lateness_s[np.isfinite(lateness_s)] * 1e3
        if not len(x):
            return
        self.counts += np.histogram(x, [-np.inf, *self.edges, np.inf])[0]
        while self.n + len(x) > len(self._values):
            self._values = np.concatenate([self._values, np.empty_like(self._values)])
        self._values[self.n:self.n + len(x)] = x
        self.n += len(x)

    def report(self, now: float, force: bool = False) -> dict:
        if self.n and (force or now - self._when > 1.0):  # percentiles once a second
            v = self._values[:self.n]
            self._summary = {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                             "max": float(v.max())}
            self._when = now
        return {"n": self.n, "edges_ms": self.edges, "counts": self.counts.tolist(), **self._summary}


class _Client:
    def __init__(self, send):
        self.send = send
        self.pending = None
        self.columns: list[int] = []
        self.cursor = 0
        self.seq = -1
        self.dropped = 0
        self.last_sent = 0.0


class LiveStream:
    """The server's view of one live run (begin, poll, end), and the pages watching it."""

    def __init__(self, describe: dict, memory_fd: int, parent: int, conventions: dict):
        self.describe, self.memory_fd, self.parent = describe, memory_fd, parent
        self.conventions = conventions
        self.state, self.message, self.exit = "loading", "", None
        self.stop_requested = False
        self.columns: list[str] = []
        self.clients: list[_Client] = []
        self.reader: RingReader | None = None
        self.run: dict = {}
        self._last: np.ndarray | None = None
        self._rtf = (None, None)  # (time, wall) a second back, for the real-time factor
        self.counts: dict[str, int] = {}
        self.rtf = None

    # -- the run ----------------------------------------------------------------------------
    def begin(self, msg: dict) -> None:
        self.reader = RingReader(self.memory_fd)
        ring_columns = list(msg["columns"])
        derived, _ = derive(ring_columns, np.empty((0, len(ring_columns))))
        self.columns = ring_columns + derived
        self.run = {k: msg[k] for k in ("start_time", "stop_time", "step")}
        step = float(msg["step"])
        self.stride = max(1, int(round(DISPLAY_DT / step)))
        self.decimator = Decimator(self.stride, *decimation_modes(self.columns))
        self.store = DisplayStore(len(self.columns), max(1000, int(KEEP_S / (step * self.stride))))
        self.lateness = LatenessStats(self.conventions.get("histogram_edges_ms", []))
        self._lateness_col = self.columns.index("hil.lateness") if "hil.lateness" in self.columns else None
        self.state = "running"

    def poll(self, final: bool = False) -> None:
        if self.reader is None:
            return
        dropped = self.reader.dropped
        _, rows = self.reader.read()
        if self.reader.dropped != dropped:
            self.decimator.gap()
        if len(rows):
            _, extra = derive(self.columns[:rows.shape[1]], rows)
            rows = np.hstack([rows, extra]) if extra.shape[1] else rows
            if self._lateness_col is not None:
                self.lateness.add(rows[:, self._lateness_col])
            self._last = rows[-1]
            self._track_rtf(rows)
            self._track_counts(rows)
        shown = self.decimator.push(rows if len(rows) else np.empty((0, len(self.columns))), final)
        if len(shown):
            self.store.append(shown)

    def _track_counts(self, rows: np.ndarray) -> None:
        """The newest known count of misses and of lost samples (a run's last row has no sample timing)."""
        for name in ("hil.misses", "plant.lost"):
            if name in self.columns:
                x = rows[:, self.columns.index(name)]
                x = x[np.isfinite(x)]
                if len(x):
                    self.counts[name.split(".")[1]] = int(x[-1])

    def _track_rtf(self, rows: np.ndarray) -> None:
        t, wall = float(rows[-1, 0]), float(rows[-1, self.columns.index("wall")])
        t0, w0 = self._rtf
        if t0 is None:
            self._rtf = (float(rows[0, 0]), float(rows[0, self.columns.index("wall")]))
        elif wall - w0 >= 1.0:
            self.rtf = (t - t0) / (wall - w0)
            self._rtf = (t, wall)

    def end(self, msg: dict) -> None:
        self.poll(final=True)
        self.state, self.message, self.exit = msg.get("state", "lost"), msg.get("message", ""), msg.get("exit")

    def request_stop(self) -> tuple[bool, str]:
        """The page's stop control: SIGINT to the run, the same as Ctrl-C."""
        if self.state not in ("loading", "running"):
            return False, f"the run is {self.state}"
        if os.getppid() != self.parent:
            return False, "the run's process is gone"
        os.kill(self.parent, signal.SIGINT)
        self.stop_requested = True
        return True, "SIGINT sent to the run"

    # -- what a page gets -------------------------------------------------------------------
    def status(self, now: float) -> dict:
        last = self._last
        wall = self.columns.index("wall") if "wall" in self.columns else None
        out = {"state": self.state, "message": self.message, "exit": self.exit,
               "stop_requested": self.stop_requested, **self.run,
               "t": float(last[0]) if last is not None else None,
               "rows": self.reader.seen if self.reader else 0, "rtf": self.rtf,
               "target_rtf": self.describe.get("target_rtf"),
               "age_s": (time.monotonic() - float(last[wall])) if last is not None and wall is not None else None,
               "dropped_rows": self.reader.dropped if self.reader else 0}
        if self.reader is not None and self._lateness_col is not None:
            out["lateness"] = self.lateness.report(now, force=self.state != "running")
        return out | self.counts

    def hello(self) -> dict:
        return {"type": "hello", "mode": "live", "describe": self.describe, "conventions": self.conventions,
                "columns": [c for c in self.columns if c != "wall"], "status": self.status(time.monotonic())}

    def connect(self, send) -> _Client:
        client = _Client(send)
        self.clients.append(client)
        return client

    def disconnect(self, client: _Client) -> None:
        if client in self.clients:
            self.clients.remove(client)

    def subscribe(self, client: _Client, names: list[str], window: float, seq: int) -> None:
        index = {n: i for i, n in enumerate(self.columns)}
        client.columns = [index[n] for n in dict.fromkeys(names) if n in index and n != "wall"]
        client.seq = int(seq)
        last_t = float(self._last[0]) if self._last is not None else 0.0
        client.cursor = self.store.index_at(last_t - max(0.0, float(window))) if self.reader else 0

    def push(self, now: float, final: bool = False) -> None:
        """A frame to every page that is ready for one (final: to every page, outcome included)."""
        for client in list(self.clients):
            if client.pending is not None and not client.pending.done():
                client.dropped += 1  # still sending the previous frame: this one is skipped
                continue
            frame = self.frame(client, now)
            if frame is None and not final:
                continue
            client.pending = client.send(frame or {"type": "rows", "seq": client.seq, "status": self.status(now)})
            client.last_sent = now

    def frame(self, client: _Client, now: float) -> dict | None:
        status = self.status(now)
        status["dropped_frames"] = client.dropped
        rows = np.empty((0, len(self.columns)))
        if self.reader is not None and client.seq >= 0:
            start, rows = self.store.since(client.cursor)
            client.cursor = self.store.count
        if not len(rows) and now - client.last_sent < STATUS_PERIOD:
            return None
        cols = {self.columns[i]: to_json_list(rows[:, i]) for i in client.columns}
        return {"type": "rows", "seq": client.seq, "time": to_json_list(rows[:, 0]) if len(rows) else [],
                "cols": cols, "status": status}
