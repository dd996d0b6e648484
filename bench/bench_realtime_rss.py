"""Peak memory of ``cosim run --realtime`` against the span: flat, not growing with the steps.

    .venv/bin/python bench/bench_realtime_rss.py [--spans 30 300] [--repeats 3] [--rtf 1e6] [--backend fmu]

Each run is its own ``cosim run SYSTEM --realtime RTF --stop-time SPAN --output run.csv``
process; its peak resident set (ru_maxrss of that child, from wait4) is taken. The spans
alternate over the repeats (so a drift of the machine's load hits both alike); prints
each peak, the medians and their ratio, and exits 1 if the longest span's median peak
is more than 5 % above the shortest's. RTF 1e6 paces every step (deadline, lateness)
but waits for nothing: 300 s of simulated time is 300 000 steps of the pacer.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def peak_kb(system: str, span: float, rtf: float, backend: str, folder: Path) -> int:
    out = folder / f"run_{span:g}.csv"
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", system, "--realtime", str(rtf), "--stop-time",
                          str(span), "--output", str(out), "--backend", backend], cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    err = p.stderr.read().decode()
    p.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"the run of {span:g} s failed: {err.strip()}")
    out.unlink(missing_ok=True)
    return usage.ru_maxrss


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default=str(ROOT / "systems" / "ballscrew.ssp"))
    ap.add_argument("--spans", type=float, nargs="+", default=[30.0, 300.0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rtf", type=float, default=1e6)
    ap.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu")
    args = ap.parse_args()
    peaks: dict[float, list[int]] = {s: [] for s in args.spans}
    with tempfile.TemporaryDirectory() as d:
        for r in range(args.repeats):
            for span in (args.spans if r % 2 == 0 else args.spans[::-1]):
                kb = peak_kb(args.system, span, args.rtf, args.backend, Path(d))
                peaks[span].append(kb)
                print(f"repeat {r + 1}: {span:g} s simulated, peak RSS {kb / 1024:.1f} MiB", flush=True)
    medians = {s: statistics.median(v) for s, v in peaks.items()}
    short, long = min(args.spans), max(args.spans)
    ratio = medians[long] / medians[short]
    print(f"median peak RSS: " + ", ".join(f"{s:g} s {m / 1024:.1f} MiB" for s, m in medians.items())
          + f"; {long:g} s / {short:g} s = {ratio:.4f} (within 5 %: {'yes' if ratio <= 1.05 else 'NO'})")
    return 0 if ratio <= 1.05 else 1


if __name__ == "__main__":
    sys.exit(main())
