"""Recording: rows streamed to CSV in fmpy's layout, and (if asked) kept as a structured array.

The CSV has a quoted header with ``time`` first, like :func:`fmpy.util.write_csv`, so
:func:`fmpy.util.read_csv` and fmpy's plotting read it. Rows are appended in whole
lines with one ``os.write`` per flush (every ``flush_interval`` seconds, 0.05 by default:
small blocks, so that a flush costs a fraction of a millisecond in a real-time loop), so
the file is readable while the run goes on and after it dies or is interrupted.

Rows live in fixed-size blocks: appending never copies what is stored (no growth
spikes in a real-time loop). With ``keep=False`` only the rows not yet written are
held, so memory does not grow with the length of the run; :meth:`Recorder.result` then
has the last block only, and the whole run is in the file (if there is one). A
``sink`` sees every row once, a block at a time (a 2-D array, time first), before the
block is reused: a consumer that keeps statistics or every n-th row (the comparison's
metrics and figures) needs no copy of the run either.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .errors import CosimError

BLOCK = 4096  # rows per block


class Recorder:
    def __init__(self, names: Sequence[str], csv_path: str | Path | None = None,
                 flush_interval: float = 0.05, keep: bool = True, sink: Callable[[np.ndarray], None] | None = None):
        self.names = ["time", *names]
        self.keep = keep  # False: only the rows not yet written (and the last block) are held
        self.sink = sink
        self._sunk = 0       # rows given to the sink
        self._blocks: list[np.ndarray] = [np.empty((BLOCK, len(self.names)))]
        self._row = 0        # next row in the last block
        self._n = 0          # rows appended in all
        self._flushed = 0    # rows written to the file
        self._fd = None
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self.csv_path = Path(csv_path) if csv_path is not None else None
        if self.csv_path is not None:
            self.csv_path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.csv_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
            os.write(self._fd, (",".join(f'"{n}"' for n in self.names) + "\n").encode())

    @property
    def rows(self) -> int:
        return self._n

    def append(self, t: float, values: Sequence[float]) -> np.ndarray:
        """Store one row; returns it (a view: time, then the values), valid until the next append."""
        if self._row == BLOCK:
            self._next_block()
        row = self._blocks[-1][self._row]
        row[0] = t
        row[1:] = values
        self._row += 1
        self._n += 1
        return row

    def _next_block(self) -> None:
        self._feed()
        if not self.keep:
            self.flush()  # everything in the block is in the file: reuse it
            self._row = 0
            return
        self._blocks.append(np.empty_like(self._blocks[-1]))
        self._row = 0

    def maybe_flush(self) -> None:
        """Write the rows so far if ``flush_interval`` has passed (the master calls it after
        the step's calls, in the slack of a real-time cycle)."""
        if self._fd is not None and time.monotonic() - self._last_flush > self._flush_interval:
            self.flush()

    def flush(self) -> None:
        if self._fd is None or self._flushed == self._n:
            return
        lines = []
        for block, start, stop in self._since(self._flushed):
            rows = block[start:stop].tolist()  # Python floats: repr round-trips them
            lines.append("\n".join([",".join(map(repr, r)) for r in rows]))
        data = ("\n".join(lines) + "\n").encode()
        end = os.lseek(self._fd, 0, os.SEEK_END)
        try:
            written = os.write(self._fd, data)
        except OSError as exc:
            self._failed(exc)
        if written < len(data):  # a full disk: keep whole lines only, then say so
            os.ftruncate(self._fd, end + data.rfind(b"\n", 0, written) + 1)
            self._failed(OSError(28, os.strerror(28)))
        self._flushed = self._n
        self._last_flush = time.monotonic()

    def _failed(self, exc: OSError):
        fd, self._fd = self._fd, None  # nothing more is written; what is in the file stays readable
        os.close(fd)
        raise CosimError(f"cannot write {self.csv_path}: {exc.strerror or exc}; the rows written before stay "
                         "readable") from None

    def _since(self, done: int):
        """(block, first row, end row) of the rows from row number ``done`` on, oldest first."""
        first_row = self._n - self._row - (len(self._blocks) - 1) * BLOCK  # global index of blocks[0][0]
        for i, block in enumerate(self._blocks):
            base = first_row + i * BLOCK
            end = BLOCK if i < len(self._blocks) - 1 else self._row
            start = max(0, done - base)
            if start < end:
                yield block, start, end

    def _feed(self) -> None:
        if self.sink is None or self._sunk == self._n:
            return
        for block, start, stop in list(self._since(self._sunk)):
            self.sink(block[start:stop])
        self._sunk = self._n

    def close(self) -> None:
        try:
            self._feed()
            self.flush()
        finally:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    def result(self) -> np.ndarray:
        """The rows kept as a structured array (fields: time, then the names)."""
        parts = [b for b in self._blocks[:-1]] + [self._blocks[-1][:self._row]]
        data = np.concatenate(parts) if len(parts) > 1 else parts[0]
        dtype = np.dtype([(n, np.float64) for n in self.names])
        out = np.empty(len(data), dtype=dtype)
        for i, n in enumerate(self.names):
            out[n] = data[:, i]
        return out
