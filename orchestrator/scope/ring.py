"""A single-producer ring of rows in shared memory: the run's loop writes, the scope's
server process reads. Neither waits for the other.

The memory is an anonymous file (``memfd``) that both processes map; the server gets
its descriptor when it starts. Layout: a header of 8 int64 words (``[0]`` the magic,
``[1]`` rows published, ``[2]`` columns, ``[3]`` capacity in rows), then ``capacity x
columns`` float64.

The producer writes row ``k`` into slot ``k % capacity`` and then stores ``k + 1`` in
the header (one aligned 8-byte store: the publication). It never takes a lock, never
allocates and never blocks, whatever the reader does. The reader copies the slots after
the count it has seen, then reads the count again: a row the producer may have
overwritten meanwhile (older than the new count minus the capacity) is discarded and
counted as dropped. A reader that falls behind by more than the capacity loses rows for
its display, never the loop's time. The publication relies on the stores of one thread
becoming visible in program order (x86-64's total store order); on a weakly ordered CPU
the newest row a reader copies may, rarely, be stale: the ring feeds a display only.
"""
from __future__ import annotations

import mmap
import os

import numpy as np

__all__ = ["RingWriter", "RingReader", "create_memory", "BUDGET_BYTES"]

MAGIC = 0x53434F5045  # "SCOPE"
HEADER_WORDS = 8
BUDGET_BYTES = 8 << 20  # shared memory for rows: ~20 s of 50 columns at 1 kHz


def create_memory() -> int:
    """A new anonymous shared file (empty: sized when the columns are known)."""
    return os.memfd_create("cosim-scope", os.MFD_CLOEXEC)


def capacity_for(columns: int, budget: int = BUDGET_BYTES) -> int:
    return max(256, min(1 << 20, budget // (8 * max(1, columns))))


def _views(mem, columns: int, capacity: int):
    header = np.frombuffer(mem, dtype=np.int64, count=HEADER_WORDS)
    rows = np.frombuffer(mem, dtype=np.float64, count=capacity * columns,
                         offset=HEADER_WORDS * 8).reshape(capacity, columns)
    return header, rows


class _Mapped:
    _mem: mmap.mmap

    def close(self) -> None:
        self._header = self._rows = None
        try:
            self._mem.close()
        except BufferError:  # a view is still referenced: the mapping goes with it
            pass


class RingWriter(_Mapped):
    """The producer's end (the loop's process): fill :meth:`slot`, then :meth:`publish`
    it; a row can be completed between the two (the HIL sample's timing)."""

    def __init__(self, fd: int, columns: int, capacity: int | None = None):
        self.columns = columns
        self.capacity = capacity or capacity_for(columns)
        size = HEADER_WORDS * 8 + self.capacity * columns * 8
        os.ftruncate(fd, size)
        self._mem = mmap.mmap(fd, size)
        self._header, self._rows = _views(self._mem, columns, self.capacity)
        self._header[1:4] = (0, columns, self.capacity)
        self._header[0] = MAGIC
        self.staged = 0  # index of the row being filled (published rows: 0 .. staged - 1)

    def slot(self) -> np.ndarray:
        """The slot of the row being filled (a view: write into it)."""
        return self._rows[self.staged % self.capacity]

    def publish(self) -> None:
        """The staged row is complete: make it visible, start the next one."""
        self.staged += 1
        self._header[1] = self.staged


class RingReader(_Mapped):
    """The consumer's end (the server's process): rows since the last read, oldest first."""

    def __init__(self, fd: int):
        size = os.fstat(fd).st_size
        self._mem = mmap.mmap(fd, size, prot=mmap.PROT_READ)
        header = np.frombuffer(self._mem, dtype=np.int64, count=HEADER_WORDS)
        if int(header[0]) != MAGIC:
            raise ValueError("not a scope ring")
        self.columns, self.capacity = int(header[2]), int(header[3])
        self._header, self._rows = _views(self._mem, self.columns, self.capacity)
        self.seen = 0      # rows read (or dropped) so far
        self.dropped = 0   # rows overwritten before they were read

    def read(self) -> tuple[int, np.ndarray]:
        """(global index of the first row, the rows published since the last read)."""
        end = int(self._header[1])
        start = max(self.seen, end - self.capacity)
        if end <= start:
            return end, np.empty((0, self.columns))
        slots = np.arange(start, end) % self.capacity
        rows = self._rows[slots]  # a copy (fancy indexing)
        valid = min(end, max(start, int(self._header[1]) - self.capacity + 1))  # older slots: overwritten now?
        self.dropped += valid - self.seen
        self.seen = end
        return valid, rows[valid - start:]
