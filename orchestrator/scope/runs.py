"""Recorded runs for ``cosim scope``: CSVs in fmpy's layout (a quoted header with ``time``
first, one row per communication point), as ``cosim run``, ``cosim hil`` and ``cosim
shadow`` write them, or every such CSV in a results folder.

The page asks for a time range of chosen columns at about the resolution it can draw
(:meth:`Run.window`): a range with few enough rows comes whole, a longer one as the rows
that hold each column's minimum and maximum per bucket (every point is a recorded row,
and the envelope is the one a plot of every row would show: a spike is never lost by
zooming out).
"""
from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.outputs import meta_path, sibling

from .views import derive

__all__ = ["Run", "load_runs", "read_run", "MAX_RUNS"]

MAX_RUNS = 6
MAX_BYTES = 2 << 30  # a CSV beyond 2 GiB is not read into memory


@dataclass
class Run:
    label: str
    path: Path
    columns: list[str]
    data: np.ndarray  # rows x columns, time first
    meta: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)

    def describe(self, edges_ms: list[float]) -> dict:
        t = self.data[:, 0]
        out = {"label": self.label, "path": str(self.path), "columns": self.columns, "rows": len(t),
               "t0": float(t[0]), "t1": float(t[-1]), "meta": _meta_summary(self.meta)}
        lateness = next((n for n in ("plant.lateness",) if n in self.columns), None)
        if lateness is not None:
            edges = self.timing.get("histogram_ms", {}).get("edges") or edges_ms
            x = self.data[:, self.columns.index(lateness)] * 1e3
            x = x[np.isfinite(x)]
            out["lateness"] = {"n": len(x), "edges_ms": list(edges),
                               "counts": np.histogram(x, [-np.inf, *edges, np.inf])[0].tolist(),
                               "p50": float(np.percentile(x, 50)) if len(x) else None,
                               "p99": float(np.percentile(x, 99)) if len(x) else None,
                               "max": float(x.max()) if len(x) else None}
        return out

    def window(self, names: list[str], t0: float, t1: float, points: int) -> dict:
        """Columns ``names`` over [t0, t1] (with the rows just outside, so lines reach the
        edges): whole when there are at most ``points`` rows, else the rows of each
        column's min and max per bucket (at most about ``points`` rows)."""
        index = {n: i for i, n in enumerate(self.columns)}
        cols = [index[n] for n in dict.fromkeys(names) if n in index]
        t = self.data[:, 0]
        i0 = max(0, int(np.searchsorted(t, t0, "left")) - 1)
        i1 = min(len(t), int(np.searchsorted(t, t1, "right")) + 1)
        block = self.data[i0:i1][:, [0, *cols]]
        points = max(16, min(int(points), 20000))
        if len(block) > points:
            block = _envelope(block, max(1, points // (2 * max(1, len(cols)) + 1)))
        return {"time": _json(block[:, 0]), "cols": {self.columns[c]: _json(block[:, 1 + k])
                                                     for k, c in enumerate(cols)}, "whole": len(block) == i1 - i0}


def _envelope(block: np.ndarray, buckets: int) -> np.ndarray:
    """The rows that hold each column's minimum and maximum in each of ``buckets`` equal
    spans, in time order: every point drawn is a recorded row, and the lines drawn through
    them reach every extreme a plot of all rows would."""
    size = max(1, -(-len(block) // buckets))
    values = np.where(np.isfinite(block[:, 1:]), block[:, 1:], np.nan)
    pad = -len(values) % size
    if pad:
        values = np.vstack([values, np.full((pad, values.shape[1]), np.nan)])
    spans = values.reshape(-1, size, values.shape[1])
    lo = np.where(np.isnan(spans), np.inf, spans).argmin(axis=1)
    hi = np.where(np.isnan(spans), -np.inf, spans).argmax(axis=1)
    offsets = (np.arange(len(spans)) * size)[:, None]
    rows = np.unique(np.concatenate([(lo + offsets).ravel(), (hi + offsets).ravel(), offsets.ravel(),
                                     [len(block) - 1]]))
    return block[rows[rows < len(block)]]


def _json(a: np.ndarray) -> list:
    from .stream import to_json_list

    return to_json_list(a)


def _meta_summary(meta: dict) -> dict:
    keys = ("status", "error", "system", "parameter_sets", "steps", "step", "stop_time", "wall_time_s", "signal")
    return {k: meta[k] for k in keys if k in meta}


def load_runs(paths: list[str]) -> list[Run]:
    """The runs named (files, or folders: each run CSV in them), checked, at most MAX_RUNS."""
    files: list[Path] = []
    for text in paths:
        p = Path(text)
        if p.is_dir():
            found = [f for f in sorted(p.glob("*.csv")) if _looks_like_run(f)]
            if not found:
                raise UsageError(f"{p} has no run in it (a CSV whose header starts with \"time\"); give a CSV "
                                 "that cosim run, hil or shadow wrote")
            files += found
        elif p.exists():
            files.append(p)
        else:
            raise UsageError(f"{p} does not exist; give a CSV that cosim run, hil or shadow wrote, or its folder")
    if len(files) > MAX_RUNS:
        raise UsageError(f"{len(files)} runs given; the scope overlays at most {MAX_RUNS}: name the CSVs")
    labels = _labels(files)
    return [read_run(f, label) for f, label in zip(files, labels)]


def _labels(files: list[Path]) -> list[str]:
    names = [f.name for f in files]
    return [f"{f.parent.name}/{f.name}" if names.count(f.name) > 1 else f.name for f in files]


def _looks_like_run(path: Path) -> bool:
    try:
        with open(path, newline="") as f:
            return next(csv.reader(f), [""])[0].strip() == "time"
    except (OSError, UnicodeDecodeError, csv.Error):
        return False


def read_run(path: Path, label: str | None = None) -> Run:
    """One run CSV (UsageError, one line, when it is not one)."""
    if not path.is_file():
        raise UsageError(f"{path} is not a file; give a run CSV")
    if path.stat().st_size > MAX_BYTES:
        raise UsageError(f"{path} is larger than {MAX_BYTES >> 30} GiB; the scope reads runs up to that size")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path} is not a run (not a text CSV: {getattr(exc, 'strerror', None) or exc})") from None
    columns, data = _parse(path, text)
    meta = _read_json(meta_path(path))
    timing = _read_json(sibling(path, "timing.json"))
    extra, values = derive(columns, data)
    if extra:
        columns, data = columns + extra, np.hstack([data, values])
    return Run(label or path.name, path, columns, data, meta, timing)


def _parse(path: Path, text: str) -> tuple[list[str], np.ndarray]:
    header, _, body = text.partition("\n")
    columns = [c.strip() for c in next(csv.reader([header]), [])]
    if not columns or columns[0] != "time" or len(columns) < 2:
        raise UsageError(f"{path} is not a run: its header does not start with \"time\" and a variable "
                         "(a CSV that cosim run, hil or shadow wrote has one)")
    if len(set(columns)) != len(columns):
        raise UsageError(f"{path} is not a run: a column is named twice in its header")
    if body and not body.endswith("\n"):
        body = body[:body.rfind("\n") + 1]  # a torn last line (a run that was killed): whole lines only
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise UsageError(f"{path} is not a run: {' '.join(str(exc).split())[:200]}") from None
    if data.shape[0] < 2 or data.shape[1] != len(columns):
        raise UsageError(f"{path} is not a run: it needs at least two rows of {len(columns)} numbers "
                         f"(it has {data.shape[0]} rows)")
    t = data[:, 0]
    if not np.isfinite(t).all() or (np.diff(t) < 0).any():
        raise UsageError(f"{path} is not a run: its time column is not finite and non-decreasing")
    return columns, data


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        return {}
