"""Does the live scope cost the HIL loop its deadlines? ``cosim hil`` at 1 kHz against the
virtual rig (``cosim rig`` in its own process, DCP over UDP on loopback), measured over
10 s of the loop, three ways:

- ``none``: no ``--scope``;
- ``scope``: ``--scope 0`` with no page open (the tap and the server process only);
- ``pages``: ``--scope 0`` with two pages open in headless chromium (Debian's, driven by
  playwright), drawing at their own pace for the whole run.

Each run's lateness and missed deadlines are read from its own log (``plant.lateness``,
``plant.misses``) over the same window of run time (``--start`` to ``--stop-time``: the
last 10 s of a 20 s run, so that on a loaded machine the pages are surely open; a
``pages`` run whose pages were not ready by then is done again), plus the whole run's
report (``hil.csv.timing.json``). The three ways take turns, ``--repeats`` times, so a
change of the machine's load falls on all of them; the table gives the median of each
and the ratio to ``none``, and, since a shared machine has episodes of tens of ms that
no way causes, how many runs had one (p99 over 10 ms) and the median of the others.
The load average is printed before and after.

    .venv/bin/python bench/scope_timing.py [--repeats 9] [--stop-time 20] [--start 10] [--priority 50]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator.cosim.outputs import meta_path, sibling

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
WAYS = ("none", "scope", "pages")
EPISODE_MS = 10.0  # a run whose p99 is beyond this had one of the machine's stalls


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_rig(tmp: Path) -> tuple[subprocess.Popen, str]:
    listen = f"udp://127.0.0.1:{free_port()}"
    rig = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", listen, "--once"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    ready, _, _ = select.select([rig.stdout], [], [], 30)
    if not ready or "listening on" not in rig.stdout.readline():
        raise SystemExit("the virtual rig did not start")
    return rig, listen


def run_once(way: str, args, tmp: Path, browser) -> dict:
    rig, url = start_rig(tmp)
    out = tmp / f"hil_{way}.csv"
    for old in (out, sibling(out, "timing.json"), meta_path(out)):
        old.unlink(missing_ok=True)  # the previous repeat's
    cmd = [sys.executable, "-m", "orchestrator", "hil", str(args.system), "--rig", url, "--parameter-set", "ABFO",
           "--stop-time", str(args.stop_time), "--output", str(out), "--priority", str(args.priority)]
    if way != "none":
        cmd += ["--scope", "0"]
    hil = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=open(tmp / f"hil_{way}.err", "w"),
                           text=True)
    pages, ready_at = [], None
    try:
        if way != "none":
            line = hil.stdout.readline()
            page_url = re.search(r"http://\S+", line).group(0)
            if way == "pages":
                pages, ready_at = open_pages(browser, page_url, 2)
        hil.communicate(timeout=args.stop_time + 120)
    finally:
        for context in pages:
            context.close()
        for proc in (hil, rig):
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:  # a rig that missed the master's goodbye
                proc.kill()
                proc.wait(10)
    why = [ln for ln in (tmp / f"hil_{way}.err").read_text().splitlines() if "failed" in ln][-1:]
    return measure(out, args.start) | {"way": way, "exit": hil.returncode, "pages_ready_at": ready_at,
                                       "failure": why[0] if why else None}


def open_pages(browser, url: str, n: int):
    contexts = [browser.new_context(viewport={"width": 1280, "height": 900}) for _ in range(n)]
    pages = [c.new_page() for c in contexts]
    for p in pages:
        p.goto(url)
    for p in pages:
        p.wait_for_function("() => window.scope && window.scope.ready", timeout=60000)
    t = [p.evaluate("() => window.scope.state.status && window.scope.state.status.t") for p in pages]
    return contexts, max((x or 0.0) for x in t)


def measure(csv: Path, start: float) -> dict:
    from fmpy.util import read_csv

    if not csv.exists():
        return {"p99_ms": math.nan, "p50_ms": math.nan, "max_ms": math.nan, "misses": math.nan,
                "run_p99_ms": math.nan, "run_misses": math.nan, "cycle_p99_ms": math.nan, "lost": math.nan}
    log = read_csv(str(csv))
    sel = log["time"] >= start
    if not sel.any():
        sel = log["time"] >= 0
    late = log["plant.lateness"][sel] * 1e3
    misses = log["plant.misses"]
    path = sibling(csv, "timing.json")  # not written when the run failed
    timing = json.loads(path.read_text()) if path.exists() else {
        "lateness_ms": {"p99": math.nan}, "misses": math.nan, "cycle_ms": {"p99": math.nan}}
    return {"p99_ms": float(np.percentile(late, 99)), "p50_ms": float(np.percentile(late, 50)),
            "max_ms": float(late.max()), "misses": int(misses[-1] - misses[sel][0]),
            "run_p99_ms": timing["lateness_ms"]["p99"], "run_misses": timing["misses"],
            "cycle_p99_ms": timing["cycle_ms"]["p99"], "lost": timing.get("lost", 0)}


def tap_cost(columns: int = 40, steps: int = 100_000) -> float:
    """Microseconds a step the loop spends in the tap (a row of ``columns`` and a rig's
    sample timing), net of an empty loop."""
    from orchestrator.scope.live import HIL_COLUMNS, Tap
    from orchestrator.scope.ring import create_memory

    class _Scope:
        memory = create_memory()

        def send(self, message):
            pass

    tap = Tap(_Scope(), HIL_COLUMNS)
    tap.begin([f"c{i}" for i in range(columns)], 0.0, 1.0, 1e-3)
    row = np.arange(columns + 1.0)
    t0 = time.perf_counter()
    for _ in range(steps):
        tap.row(row)
        tap.sample(1e-4, 2e-4, 0)
    spent = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        pass
    return (spent - (time.perf_counter() - t0)) / steps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--stop-time", type=float, default=20.0)
    ap.add_argument("--start", type=float, default=10.0, help="measure from this run time on (s)")
    ap.add_argument("--priority", type=int, default=50, help="cosim hil --priority (0: no SCHED_FIFO)")
    ap.add_argument("--system", default=str(ROOT / "systems" / "ballscrew.ssp"))
    ap.add_argument("--json", help="write the runs and the medians here")
    ap.add_argument("--report", metavar="JSON", help="print the table of an earlier --json and exit")
    args = ap.parse_args()
    if args.report:
        report_from(args.report)
        return
    from playwright.sync_api import sync_playwright

    load0 = os.getloadavg()
    print(f"the tap: {statistics.median(tap_cost() for _ in range(5)):.2f} us a step (40 columns, median of 5; "
          f"load average {load0[0]:.2f})", flush=True)
    runs = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for r in range(args.repeats):
            for way in WAYS[r % 3:] + WAYS[:r % 3]:  # the order turns, so drift in the load falls on all
                res = run_once(way, args, Path(tmp), browser)
                for _ in range(2):
                    if way != "pages" or (res["pages_ready_at"] or 0.0) < args.start:
                        break
                    print(f"  (the pages were ready at t = {res['pages_ready_at']:.1f} s only: again)", flush=True)
                    res = run_once(way, args, Path(tmp), browser)
                runs.append(res)
                print(f"  repeat {r + 1} {way:5s}: p99 {res['p99_ms']:.3f} ms, max {res['max_ms']:.2f} ms, "
                      f"misses {res['misses']} (whole run: p99 {res['run_p99_ms']:.3f} ms, {res['run_misses']} "
                      f"misses), exit {res['exit']}", flush=True)
        browser.close()
    report(runs, args, load0, os.getloadavg())


def report_from(path: str) -> None:
    """The table again from a --json file (python bench/scope_timing.py --report FILE)."""
    import types

    data = json.loads(Path(path).read_text())
    args = types.SimpleNamespace(**data["args"]) if "args" in data else types.SimpleNamespace(
        start=10.0, stop_time=20.0, repeats=len(data["runs"]) // 3, priority=50, json=None)
    report(data["runs"], args, *data["load"])


def report(runs, args, load0, load1) -> None:
    late = [r for r in runs if r["way"] == "pages" and (r["pages_ready_at"] or 0.0) >= args.start]
    if late:
        print(f"\n{len(late)} pages runs left out: their pages were not open by t = {args.start:g} s")
    failed = [r for r in runs if r["exit"] != 0]
    runs = [r for r in runs if r["exit"] == 0 and r not in late]  # a run the rig stopped early is no sample
    if failed:
        print(f"\n{len(failed)} runs failed and are left out: " + "; ".join(
            f"{r['way']} (exit {r['exit']}: {r['failure']})" for r in failed))
    keys = ("p99_ms", "p50_ms", "max_ms", "misses", "run_p99_ms", "run_misses", "cycle_p99_ms")
    med = {w: {k: statistics.median(r[k] for r in runs if r["way"] == w) for k in keys} for w in WAYS}
    calm = {w: [r for r in runs if r["way"] == w and r["p99_ms"] <= EPISODE_MS] for w in WAYS}
    print(f"\ncosim hil at 1 kHz, lateness and misses over t in [{args.start:g}, {args.stop_time:g}] s, "
          f"{args.repeats} repeats, priority {args.priority}; load average {load0[0]:.2f} before, {load1[0]:.2f} "
          f"after ({os.cpu_count()} cores, shared)")
    print(f"{'':6s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'misses':>7s} {'p99/none':>9s}  "
          f"{'cycle p99':>9s}  {'episodes':>8s} {'p99 of the rest':>16s} {'misses':>7s}")
    for w in WAYS:
        m, rest = med[w], calm[w]
        p99_rest = statistics.median(r["p99_ms"] for r in rest) if rest else math.nan
        miss_rest = statistics.median(r["misses"] for r in rest) if rest else math.nan
        n = sum(1 for r in runs if r["way"] == w)
        print(f"{w:6s} {m['p50_ms']:8.3f} {m['p99_ms']:8.3f} {m['max_ms']:8.2f} {m['misses']:7g} "
              f"{m['p99_ms'] / med['none']['p99_ms']:9.3f}  {m['cycle_p99_ms']:9.3f}  {n - len(rest):3d} of {n:<2d} "
              f"{p99_rest:16.3f} {miss_rest:7g}")
    ok = med["pages"]["p99_ms"] <= 1.10 * med["none"]["p99_ms"] and med["pages"]["misses"] <= med["none"]["misses"]
    print(f"\ntwo pages against none (medians): p99 x{med['pages']['p99_ms'] / med['none']['p99_ms']:.3f}, misses "
          f"{med['pages']['misses']:g} against {med['none']['misses']:g}: "
          + ("within 10 % and no extra misses" if ok else "NOT within the target"))
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "medians": med, "load": [load0, load1],
                                               "args": {**vars(args), "json": None}}, indent=2, default=str))


if __name__ == "__main__":
    main()
