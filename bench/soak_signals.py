"""Soak: every command stopped by SIGINT or SIGTERM at random moments; the rules counted.

    .venv/bin/python bench/soak_signals.py [--trials 200] [--seed 0] [--commands run,compare,...] [--jobs 1]

First each command runs once to the end (its wall time sizes the trials' delays, and its
outputs are "the previous results" every trial starts from). Then each trial copies
those outputs into a fresh folder, starts the command on them with a TMPDIR of its own,
and sends SIGINT or SIGTERM after a delay drawn uniformly from 0.05 s to 90 % of the
command's wall time (start-up, checks, loading, stepping, fits, reports, builds). The
rules, each counted when broken:

- exit status: 130 for SIGINT, 143 for SIGTERM (0 only when the command had finished
  before the signal; before the entry point, in the interpreter's first milliseconds,
  the interpreter's own ending, with nothing written: the signal's default, -2 or -15,
  or a KeyboardInterrupt in Python's start-up, exit 1 or -2 with its traceback, which
  is tallied apart as "before the entry point");
- stderr: no traceback, no "Fatal", and one "cosim:" line saying why it stopped;
- debris: nothing left in TMPDIR, no ``*.partial``, ``*.lock`` or staging folder;
- outputs that lie: every meta.json describes exactly the files beside it (each member
  there, with its size and SHA-256), a CSV member reads with fmpy, and a set whose meta
  is the previous one is byte for byte the previous set; runs.csv has no torn row;
- latency: the time from the signal to the exit, reported per command (the aim is 0.5 s).

Prints a line per broken trial and a tally; exits 1 if any rule was broken. The
machine is shared: latencies are what was measured under the load at the time.
"""
from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import random
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
EXPECTED = {signal.SIGINT: 130, signal.SIGTERM: 143}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rig:
    """A virtual rig for one hil trial (it exits when the master deregisters)."""

    def __init__(self, folder: Path):
        self.url = f"udp://127.0.0.1:{free_port()}"
        self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", self.url, "--once"],
                                     env=dict(ENV, TMPDIR=str(folder)), cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        self.proc.stdout.readline()  # "virtual rig listening on ..."

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def commands(system: str) -> dict:
    """name -> (argv builder(work folder, rig url), the outputs under work/out it writes)."""
    return {
        "run": lambda w, rig: ["run", system, "--stop-time", "20", "--output", w / "out" / "run.csv"],
        "compare": lambda w, rig: ["compare", "--system", system, "--scenario", "S1", "--stop-time", "3", "--jobs",
                                   "2", "--out", w / "out" / "cmp"],
        "sweep": lambda w, rig: ["sweep", system, "--vary", "plant.friction_scale=0.8:1.4", "--mode", "ABFO",
                                 "--samples", "3", "--stop-time", "2", "--jobs", "2", "--out", w / "out" / "sw"],
        "identify": lambda w, rig: ["identify", system, "--backend", "inprocess", "--out", w / "out" / "id"],
        "hil": lambda w, rig: ["hil", system, "--rig", rig, "--stop-time", "4", "--parameter-set", "ABFO", "--output",
                               w / "out" / "hil.csv"],
        "rig": lambda w, rig: ["rig", "--listen", rig, "--log", w / "out" / "rig.csv"],
        "shadow": lambda w, rig: ["shadow", w / "in" / "log.csv", "--system", system, "--out", w / "out" / "sh"],
        "build": lambda w, rig: ["build", "--out", w / "out" / "dist", "--force"],
        "demo-plant": lambda w, rig: ["demo-plant", "--stop-time", "60", "--out", w / "out" / "demo"],
    }


def launch(name: str, argv: list, work: Path) -> tuple[subprocess.Popen, Rig | None]:
    rig = Rig(work / "tmp") if name == "hil" else None
    url = rig.url if rig else f"udp://127.0.0.1:{free_port()}"
    args = [str(a) for a in argv(work, url)]
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", *args], env=dict(ENV, TMPDIR=str(work / "tmp")),
                         cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return p, rig


def baseline(name: str, argv, base: Path, system: str) -> float:
    """Run the command to its end once; its outputs are every trial's previous results."""
    for sub in ("out", "in", "tmp"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    if name == "shadow":
        subprocess.run([sys.executable, "-m", "orchestrator", "run", system, "--stop-time", "30", "--record",
                        "plant.q,plant.u_applied,plant.q_dot", "--output", str(base / "in" / "log.csv")], env=ENV,
                       cwd=ROOT, check=True, capture_output=True)
    t0 = time.monotonic()
    p, rig = launch(name, argv, base)
    if name == "rig":
        time.sleep(3.0)
        p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=900)
    if rig:
        rig.stop()
    if p.returncode not in (0, 143):
        raise SystemExit(f"{name}: the baseline run failed: {err.strip()}")
    return max(time.monotonic() - t0, 1.0)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def lies(out: Path, before: dict[str, bytes]) -> list[str]:
    """What the outputs under ``out`` claim that is not so."""
    from fmpy.util import read_csv

    problems = []
    for meta_file in sorted(out.rglob("*meta.json")):
        try:
            meta = json.loads(meta_file.read_text())
        except ValueError:
            problems.append(f"{meta_file.name} is not whole")
            continue
        rel = meta_file.relative_to(out).as_posix()
        folder = meta_file.parent
        members = meta.get("members", {})
        for member, info in members.items():
            path = folder / member
            if not path.is_file() or path.stat().st_size != info.get("bytes"):
                problems.append(f"{rel} names {member}, which is not there as described")
            elif "sha256" in info and sha(path) != info["sha256"]:
                problems.append(f"{rel}: {member} is not the file it describes")
            elif member.endswith(".csv"):
                try:
                    read_csv(str(path))
                except Exception as exc:  # noqa: BLE001
                    problems.append(f"{member} unreadable ({exc})")
        if before.get(rel) == meta_file.read_bytes():  # the previous set: every member as it was
            changed = [m for m in members if (folder / m).read_bytes() != before.get(
                (folder / m).relative_to(out).as_posix())]
            if changed:
                problems.append(f"{rel} is the previous meta but {changed[0]} changed")
        elif meta.get("status") not in ("completed", "interrupted", "failed"):
            problems.append(f"{rel}: status {meta.get('status')!r}")
    runs = out / "sw" / "runs.csv"
    if runs.exists() and not runs.read_bytes().endswith(b"\n"):
        problems.append("runs.csv ends in a torn row")
    return problems


def debris(work: Path) -> list[str]:
    left = [f"tmp/{p.name}" for p in (work / "tmp").iterdir() if not p.name.startswith("rig_")]
    left += [p.relative_to(work).as_posix() for p in (work / "out").rglob("*")
             if p.name.endswith((".partial", ".lock")) or p.name.startswith(".partial-")]
    return left


def trial(name: str, argv, base: Path, work: Path, delay: float, sig: int) -> tuple[list[str], float | None, bool]:
    shutil.copytree(base / "out", work / "out")
    shutil.copytree(base / "in", work / "in")
    (work / "tmp").mkdir()
    before = {p.relative_to(work / "out").as_posix(): p.read_bytes() for p in (work / "out").rglob("*") if p.is_file()}
    p, rig = launch(name, argv, work)
    time.sleep(delay)
    finished_first = p.poll() is not None
    t0 = time.monotonic()
    p.send_signal(sig)
    # send_signal looks first and sends nothing to a process that has exited since poll()
    finished_first = finished_first or p.returncode is not None
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        return ["hang"], None, False
    finally:
        if rig:
            rig.stop()
    latency = None if finished_first else time.monotonic() - t0
    problems = []
    early = before_entry(p.returncode, sig, err)
    if early:  # before the entry point: the interpreter's own ending, nothing may exist
        if [q for q in (work / "out").rglob("*") if q.is_file() and q.relative_to(work / "out").as_posix() not in before]:
            problems.append("killed early but left something")
    elif p.returncode != EXPECTED[sig] and not (finished_first and p.returncode == 0):
        problems.append(f"exit {p.returncode}")
    if not early and ("Traceback" in err or "Fatal" in err):
        problems.append("traceback")
    said = [ln for ln in err.splitlines() if ln.startswith("cosim")]
    if p.returncode == EXPECTED[sig] and len([ln for ln in said if "stopped" in ln or "interrupted" in ln]) < 1:
        problems.append("no line saying it stopped")
    problems += [f"debris {d}" for d in debris(work)]
    problems += [f"lie: {x}" for x in lies(work / "out", before)]
    if problems:
        problems.append(f"[after {delay:.2f} s: {err.strip().splitlines()[-1] if err.strip() else 'no message'}]")
    return problems, None if early else latency, early


def before_entry(status: int, sig: int, err: str) -> bool:
    """Whether the signal ended the interpreter before any code of ours ran: the signal's
    default action (-2, -15, nothing said), or Python's own ending of a KeyboardInterrupt
    in its start-up (its ``site``, the ``.pth`` files, runpy finding the module: exit 1 or
    -2 with a traceback in which no frame of ours but ``python -m``'s
    orchestrator/__main__.py appears)."""
    if status == -sig and not err.strip():
        return True
    lines = err.strip().splitlines()
    if status not in (1, -sig) or not lines or lines[-1] != "KeyboardInterrupt":
        return False
    ours = [ln for ln in lines if ln.lstrip().startswith("File ") and str(ROOT) in ln]
    return all(ln.rstrip().endswith("orchestrator/__main__.py\", line 2, in <module>") for ln in ours)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--system", default=str(ROOT / "systems" / "ballscrew.ssp"))
    ap.add_argument("--commands", default=",".join(commands("")))
    args = ap.parse_args()
    table = commands(args.system)
    names = [n for n in args.commands.split(",") if n]
    rng = random.Random(args.seed)
    tally: collections.Counter = collections.Counter()
    latencies: dict[str, list[float]] = collections.defaultdict(list)
    broken = 0
    t_start = time.time()
    with tempfile.TemporaryDirectory(prefix="soak_") as d:
        walls = {}
        for name in names:
            walls[name] = baseline(name, table[name], Path(d) / "base" / name, args.system)
            print(f"baseline {name}: {walls[name]:.1f} s", flush=True)
        for k in range(args.trials):
            name = names[k % len(names)]
            sig = rng.choice([signal.SIGINT, signal.SIGTERM])
            delay = rng.uniform(0.05, 0.9 * walls[name])
            work = Path(d) / f"t{k}"
            problems, latency, early = trial(name, table[name], Path(d) / "base" / name, work, delay, sig)
            shutil.rmtree(work, ignore_errors=True)
            tally[f"{name} {signal.Signals(sig).name}"] += 1
            tally["before the entry point"] += early
            if latency is not None:
                latencies[name].append(latency)
            for p in problems:
                tally[p.split(" (")[0].split(" [")[0]] += 1
            if problems:
                print(f"trial {k} {name} {signal.Signals(sig).name}: {'; '.join(problems)}", flush=True)
            broken += bool(problems)
    print(f"{args.trials} trials in {time.time() - t_start:.0f} s; {broken} broke a rule")
    for name in names:
        v = sorted(latencies[name])
        if v:
            print(f"  {name:10s} signal to exit: median {statistics.median(v) * 1e3:.0f} ms, max {v[-1] * 1e3:.0f} ms, "
                  f"{sum(x > 0.5 for x in v)} of {len(v)} over 0.5 s")
    print("tally:", dict(tally))
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
