"""Our FMU library (fmus/native) against pythonfmu's, measured in the same run.

    python bench/bench_native.py [--quick] [--repeats N]

1. per call: fmi2GetReal / fmi3GetFloat64 of 3 plant outputs, fmi2SetReal of the plant's
   input, fmi2DoStep of the trajectory (the cheapest step), through FMUComponent for our
   library and pythonfmu's (FMI 2.0 and 3.0), and the same calls in process
   (ModelComponent); rounds interleave the variants, medians over rounds;
2. real-time factor as a user runs it: ``cosim run SYSTEM --parameter-set MODE
   --stop-time 22 --output r.csv`` against the same with ``--stop-time 2``: 20 s of
   simulated time over the difference of the two wall times (start-up cancels, recording
   included), for ABFO and ABFORO, our library and pythonfmu's, FMI 2.0 and 3.0, and in
   process; medians over repeats.

The builds go to a temporary folder: ours with the system's C compiler, pythonfmu's with
CC pointing at a missing compiler (the fallback a machine without one gets).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

LAYERS = ("ours", "pythonfmu")


def build_systems(folder: Path) -> dict[tuple[str, int], Path]:
    """(layer, FMI version) -> a system file of the four FMUs built that way."""
    systems = {}
    for layer in LAYERS:
        for version in (2, 3):
            out = folder / f"{layer}{version}"
            env = dict(os.environ)
            if layer == "pythonfmu":
                env["CC"] = "/nonexistent/cc"
            run = subprocess.run([sys.executable, "-m", "orchestrator", "build", "--force", "--out", str(out / "dist"),
                                  "--system", str(out / "ballscrew.ssp"), "--fmi-version", str(version)],
                                 cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
            if run.returncode != 0:
                raise RuntimeError(f"building {layer} FMI {version} failed:\n{run.stderr}")
            systems[layer, version] = out / "ballscrew.ssp"
    return systems


# -- 1. per call ---------------------------------------------------------------------------------
def _calls(component, n: int) -> dict[str, float]:
    """us per get (3 outputs), set (1 input), over n calls each."""
    outs, ins = component.refs(["q", "q_dot", "q_true"]), component.refs(["u"])
    get, set_ = component.get, component.set
    t0 = time.perf_counter()
    for _ in range(n):
        get(outs)
    t1 = time.perf_counter()
    for k in range(n):
        set_(ins, (0.1 + 1e-9 * (k & 1),))  # a changed value: the input is really set each time
    t2 = time.perf_counter()
    return {"get 3": (t1 - t0) / n * 1e6, "set 1": (t2 - t1) / n * 1e6}


def _steps(component, n: int) -> float:
    t0 = time.perf_counter()
    for k in range(n):
        component.do_step(k * 1e-3, 1e-3)
    return (time.perf_counter() - t0) / n * 1e6


def per_call(systems: dict, rounds: int, n: int) -> dict:
    from orchestrator.cosim.components import ModelComponent
    from orchestrator.cosim.fmu import FMUComponent

    variants = {"in process": lambda ident: ModelComponent(ident, ident)}
    for (layer, version), ssp in systems.items():
        dist = ssp.parent / "dist"
        variants[f"{layer} FMI {version}"] = lambda ident, d=dist: FMUComponent(ident, d / f"{ident}.fmu")
    made = {}
    for name, make in variants.items():
        plant, trajectory = make("BallScrewPlant"), make("Trajectory")
        for c in (plant, trajectory):
            c.initialize(0.0, None)
        made[name] = (plant, trajectory)
    samples: dict[str, dict[str, list[float]]] = {name: {"get 3": [], "set 1": [], "do_step": []} for name in made}
    try:
        for r in range(rounds):
            for name, (plant, trajectory) in made.items():
                for k, v in _calls(plant, n).items():
                    samples[name][k].append(v)
                samples[name]["do_step"].append(_steps(trajectory, n))
    finally:
        for plant, trajectory in made.values():
            for c in (plant, trajectory):
                close = getattr(c, "close", None)
                if close:
                    close()
    table = {name: {k: statistics.median(v) for k, v in calls.items()} for name, calls in samples.items()}
    base = table["in process"]
    for name, calls in table.items():
        if name != "in process":
            calls.update({f"{k} - in process": calls[k] - base[k] for k in base})
    return table


# -- 2. real-time factor -------------------------------------------------------------------------
def _wall(system: Path, mode: str, stop: float, backend: str, out: Path) -> float:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "orchestrator", "run", str(system), "--parameter-set", mode,
                          "--stop-time", str(stop), "--output", str(out), "--backend", backend],
                         cwd=ROOT, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        raise RuntimeError(f"cosim run {system} {mode} failed:\n{run.stderr}")
    return wall


def rtf(systems: dict, repeats: int, short: float = 2.0, long: float = 22.0) -> dict:
    runs = {f"{layer} FMI {version}": (ssp, "fmu") for (layer, version), ssp in systems.items()}
    runs["in process"] = (systems["ours", 2], "inprocess")
    samples: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):  # every variant once per repeat: they share the machine's load
            for name, (ssp, backend) in runs.items():
                for mode in ("ABFO", "ABFORO"):
                    a = _wall(ssp, mode, short, backend, Path(d) / "r.csv")
                    b = _wall(ssp, mode, long, backend, Path(d) / "r.csv")
                    samples.setdefault(f"{name} {mode}", []).append((long - short) / (b - a))
    table = {k: statistics.median(v) for k, v in samples.items()}
    for layer in ("ours FMI 2", "ours FMI 3", "pythonfmu FMI 2", "pythonfmu FMI 3"):
        for mode in ("ABFO", "ABFORO"):
            table[f"FMU / in process, {layer} {mode}"] = table[f"in process {mode}"] / table[f"{layer} {mode}"]
    return table


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer rounds and repeats (a smoke test)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    results = {"load_average_before": os.getloadavg()}
    with tempfile.TemporaryDirectory() as d:
        systems = build_systems(Path(d))
        results["per call us"] = per_call(systems, rounds=3 if args.quick else 15, n=2000 if args.quick else 5000)
        print(json.dumps(results["per call us"], indent=1))
        results["rtf"] = rtf(systems, 1 if args.quick else args.repeats)
        print(json.dumps(results["rtf"], indent=1))
    results["load_average_after"] = os.getloadavg()
    print(json.dumps({k: results[k] for k in ("load_average_before", "load_average_after")}))
    sys.stdout.flush()
    os._exit(0)  # pythonfmu's library can abort at interpreter exit (tests/conftest.py)


if __name__ == "__main__":
    main()
