"""The two load-sensitive HIL bounds of tests/test_hil.py, measured quiet and with a core busy.

    .venv/bin/python bench/hil_bounds.py                 # 10 runs quiet, 10 busy: ~10 min, prints a table
    .venv/bin/python bench/hil_bounds.py --runs 3 --json results/hil_bounds.json

Each condition runs --runs times what the two tests run, as they run it (separate processes,
DCP over UDP on loopback, the CLI's real-time priority):

- *clean*: the virtual rig (``cosim rig``, a port the system chooses) and ``cosim hil`` for
  10 s (S1, R1, ABFO: test_hil_over_udp_tracks_like_the_simulation), then ``cosim shadow``
  on its log. Measured: the shadow's velocity residual over the rig's velocity (RMS ratio:
  the test's bound), the longest run of consecutive missed deadlines (what the machine's own
  jitter makes: test_replies_later_than_the_deadline's max_misses must stay above it), and
  the timing behind them (misses, lost samples, cycle time and lateness p99 and max).
- *late*: the same with the rig's fault ``delay=2ms@1`` and ``plant.max_misses=100``
  (test_replies_later_than_the_deadline): where the run stopped (the test wants 1.0-1.5 s).

Conditions: *quiet* (nothing of this script's besides the runs; other users of the machine are
not under its control: their load average is printed) and *busy* (one process spinning in a
loop at normal priority for the whole condition, the "other core saturated").
The table gives min, median and max per condition, and, over all clean runs, the
correlation of the residual ratio with each timing figure (which of them explains it).
"""
from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator.cosim.outputs import sibling

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
COSIM = [sys.executable, "-m", "orchestrator"]


def build(folder: Path) -> Path:
    """A fresh build of the shipped system (no leftover FMUs)."""
    from fmus.build import build_all
    from orchestrator.study.systems import build_system

    build_all(folder / "dist")
    return build_system(folder / "dist", folder / "ballscrew.ssp")


def start_rig(log: Path, *args: str) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([*COSIM, "rig", "--listen", "udp://127.0.0.1:0", "--log", str(log), "--once", *args],
                         env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([p.stdout], [], [], 60)
    line = p.stdout.readline() if ready else ""
    if "listening on " not in line:
        p.kill()
        raise SystemExit(f"hil_bounds: the rig did not start: {line}{p.stderr.read()}")
    return p, line.split("listening on ", 1)[1].split(" (")[0]


def longest_miss_streak(misses: np.ndarray, until: float | None = None, t: np.ndarray | None = None) -> int:
    """The longest run of rows in which the cumulative miss count rose by one each row."""
    rose = np.diff(misses) > 0
    if until is not None:
        rose = rose[t[1:] < until]
    best = run = 0
    for r in rose:
        run = run + 1 if r else 0
        best = max(best, run)
    return best


def one_run(system: Path, work: Path, late: bool) -> dict:
    """One rig + hil (+ shadow for a clean run); the figures of the table."""
    from fmpy.util import read_csv

    work.mkdir(parents=True, exist_ok=True)
    rig, url = start_rig(work / "rig.csv", *(["--fault", "delay=2ms@1"] if late else []))
    out = work / "hil.csv"
    extra = ["--stop-time", "5", "--set", "plant.max_misses=100"] if late else ["--stop-time", "10"]
    try:
        r = subprocess.run([*COSIM, "hil", str(system), "--rig", url, "--output", str(out), "--parameter-set",
                            "ABFO", *extra], env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=300)
    finally:
        try:
            rig.wait(20)
        except subprocess.TimeoutExpired:
            rig.kill()
    rows = read_csv(str(out))
    timing_file = sibling(out, "timing.json")  # written when the run completes
    timing = json.loads(timing_file.read_text()) if timing_file.exists() else {}
    nan = {"p99": float("nan"), "max": float("nan")}
    figures = {"status": r.returncode, "stopped_at_s": float(rows["time"][-1]),
               "streak_before_1s": longest_miss_streak(rows["plant.misses"], 1.0, rows["time"]),
               "streak": longest_miss_streak(rows["plant.misses"]), "misses": int(rows["plant.misses"][-1]),
               "lost": int(rows["plant.lost"][-1]), "cycle_p99_ms": timing.get("cycle_ms", nan)["p99"],
               "cycle_max_ms": timing.get("cycle_ms", nan)["max"],
               "lateness_p99_ms": timing.get("lateness_ms", nan)["p99"],
               "lateness_max_ms": timing.get("lateness_ms", nan)["max"],
               "fifo_granted": "SCHED_FIFO refused" not in r.stderr,
               "message": (r.stderr.strip().splitlines() or [""])[-1] if r.returncode else ""}
    if not late:
        s = subprocess.run([*COSIM, "shadow", str(out), "--system", str(system), "--out", str(work / "shadow")],
                           env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=300)
        if s.returncode != 0:
            raise SystemExit(f"hil_bounds: cosim shadow failed: {s.stderr}")
        report = json.loads((work / "shadow" / "shadow.json").read_text())
        figures["residual_ratio"] = report["velocity_residual_rms_rad_s"] / report["rig_velocity_rms_rad_s"]
        figures["position_residual_rms_rad"] = report["residual_rms_rad"]
    return figures


def condition(name: str, system: Path, work: Path, runs: int) -> dict:
    """--runs clean and late runs, with a busy loop on a core when name == "busy"."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if name == "busy" else None
    load = []
    try:
        clean, late = [], []
        for k in range(runs):
            load.append(os.getloadavg()[0])
            clean.append(one_run(system, work / f"{name}_clean_{k}", late=False))
            late.append(one_run(system, work / f"{name}_late_{k}", late=True))
            c, lt = clean[-1], late[-1]
            print(f"  {name} {k + 1}/{runs}: residual {c['residual_ratio']:.3f}, streak {c['streak']}, misses "
                  f"{c['misses']}, lost {c['lost']}, cycle p99 {c['cycle_p99_ms']:.2f} ms; late run stopped at "
                  f"{lt['stopped_at_s']:.3f} s (streak before 1 s: {lt['streak_before_1s']})", flush=True)
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()
    return {"clean": clean, "late": late, "load_average": load}


def spread(values) -> str:
    v = [float(x) for x in values]
    return f"{min(v):8.3f} {statistics.median(v):8.3f} {max(v):8.3f}"


def table(results: dict) -> str:
    """min / median / max per condition, and the residual's correlation with the timing."""
    rows = [("velocity residual / rig velocity (RMS)", "clean", "residual_ratio"),
            ("longest miss streak, 10 s clean run", "clean", "streak"),
            ("missed deadlines, 10 s clean run", "clean", "misses"),
            ("lost samples, 10 s clean run", "clean", "lost"),
            ("cycle time p99 (ms)", "clean", "cycle_p99_ms"), ("cycle time max (ms)", "clean", "cycle_max_ms"),
            ("lateness p99 (ms)", "clean", "lateness_p99_ms"), ("lateness max (ms)", "clean", "lateness_max_ms"),
            ("late run: longest streak before the fault", "late", "streak_before_1s"),
            ("late run: stopped at (s)", "late", "stopped_at_s")]
    names = list(results)
    lines = [f"{'':44s}" + "".join(f"{n:>27s}" for n in names),
             f"{'':44s}" + "".join(f"{'min   median      max':>27s}" for _ in names)]
    for label, kind, key in rows:
        lines.append(f"{label:44s}" + "".join(f"{spread(r[kind][i][key] for i in range(len(r[kind]))):>27s}"
                                              for r in results.values()))
    lines.append(f"{'clean runs that failed (of each condition)':44s}"
                 + "".join(f"{sum(c['status'] != 0 for c in r['clean']):>27d}" for r in results.values()))
    lines.append(f"{'load average (1 min) during the runs':44s}"
                 + "".join(f"{spread(r['load_average']):>27s}" for r in results.values()))
    clean = [c for r in results.values() for c in r["clean"]]
    ratio = np.array([c["residual_ratio"] for c in clean])
    lines.append("")
    lines.append("correlation of the residual ratio with, over all clean runs:")
    for key in ("misses", "streak", "lost", "cycle_p99_ms", "cycle_max_ms", "lateness_p99_ms", "lateness_max_ms"):
        x = np.array([c[key] for c in clean], dtype=float)
        ok = np.isfinite(x)  # a run that failed wrote no timing file
        rho = float(np.corrcoef(ratio[ok], x[ok])[0, 1]) if np.std(x[ok]) > 0 and np.std(ratio) > 0 else float("nan")
        lines.append(f"  {key:18s} {rho:+.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="runs per condition (default 10)")
    ap.add_argument("--conditions", default="quiet,busy", help="comma-separated: quiet, busy")
    ap.add_argument("--json", help="also write every run's figures here")
    args = ap.parse_args(argv)
    conditions = args.conditions.split(",")
    if args.runs < 1 or not set(conditions) <= {"quiet", "busy"}:
        print("hil_bounds: --runs must be >= 1 and --conditions some of quiet, busy", file=sys.stderr)
        return 2
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start; {args.runs} runs each")
    with tempfile.TemporaryDirectory(prefix="hil_bounds_") as tmp:
        system = build(Path(tmp) / "build")
        results = {c: condition(c, system, Path(tmp), args.runs) for c in conditions}
    print()
    print(table(results))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
