"""The output lock under a race: processes taking one lock in a loop, overlaps counted.

    .venv/bin/python bench/bench_lock.py [--processes 3] [--acquisitions 10000] [--broken]

Each process takes ``orchestrator.cosim.outputs.OutputLock`` on one target over and
over (waiting for it) and, while it holds it, appends "A <pid>" then "R <pid>" to a
shared log opened with O_APPEND (each line one write, so the kernel orders them). A
second holder shows as two "A" lines in a row: :func:`overlaps` counts them. With
``--broken`` the processes use the lock as it was before (the file removed before the
lock is released, no check of what the path names after the lock is granted): the
overlaps this finds are what the fix removed. Prints the acquisitions, the overlaps
and the time; exits 1 if the real lock overlapped.
"""
from __future__ import annotations

import argparse
import fcntl
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def overlaps(log: bytes) -> int:
    """Times a second process entered before the holder left (two entries in a row)."""
    count, holder = 0, None
    for line in log.decode().splitlines():
        kind, pid = line.split()
        if kind == "A":
            if holder is not None:
                count += 1
            holder = pid
        elif holder == pid:
            holder = None
    return count


class BrokenLock:
    """The lock as it was: unlink, then release; no check of the path after flock."""

    def __init__(self, target: Path):
        self.path = target.with_name(target.name + ".lock")

    def __enter__(self):
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        try:
            os.unlink(self.path)
        except OSError:
            pass
        os.close(self.fd)


def worker(target: str, log: str, n: int, broken: bool, hold: float) -> None:
    from orchestrator.cosim.outputs import OutputLock

    fd = os.open(log, os.O_WRONLY | os.O_APPEND)
    pid = os.getpid()
    enter, leave = f"A {pid}\n".encode(), f"R {pid}\n".encode()
    for _ in range(n):
        with (BrokenLock(Path(target)) if broken else OutputLock(Path(target), wait=True)):
            os.write(fd, enter)
            time.sleep(hold)  # while held: the others run, and try
            os.write(fd, leave)
    os.close(fd)
    os._exit(0)


def race(processes: int, acquisitions: int, broken: bool = False, hold: float = 0.0) -> tuple[int, int, float]:
    """(acquisitions made, overlaps, seconds); each holds the lock ``hold`` s."""
    with tempfile.TemporaryDirectory() as d:
        target, log = Path(d) / "out.csv", Path(d) / "log"
        log.write_bytes(b"")
        ctx = mp.get_context("fork")
        each = [acquisitions // processes + (k < acquisitions % processes) for k in range(processes)]
        t0 = time.perf_counter()
        procs = [ctx.Process(target=worker, args=(str(target), str(log), n, broken, hold)) for n in each]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        elapsed = time.perf_counter() - t0
        data = log.read_bytes()
        leftovers = [p.name for p in Path(d).iterdir() if p.name.endswith(".lock")]
        if leftovers and not broken:
            raise AssertionError(f"lock files left: {leftovers}")
        return data.count(b"A "), overlaps(data), elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--processes", type=int, default=3)
    ap.add_argument("--acquisitions", type=int, default=10_000)
    ap.add_argument("--hold", type=float, default=0.0, help="seconds each holder keeps the lock (default 0)")
    ap.add_argument("--broken", action="store_true", help="also run the lock as it was (before the fix)")
    args = ap.parse_args()
    n, bad, seconds = race(args.processes, args.acquisitions, hold=args.hold)
    print(f"OutputLock: {args.processes} processes, {n} acquisitions in {seconds:.2f} s, {bad} overlaps")
    if args.broken:
        n2, bad2, seconds2 = race(args.processes, args.acquisitions, broken=True, hold=args.hold)
        print(f"the lock as it was: {n2} acquisitions in {seconds2:.2f} s, {bad2} overlaps")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
