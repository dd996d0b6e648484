"""The benchmark suite: measure on this machine, print a table, write bench/results.json.

    make bench            # or: .venv/bin/python bench/run_all.py [--quick] [--repeats 3]

Medians over repeats; every ratio is of two numbers measured in the same run (these
machines are shared and noisy). Sections:

1. real-time factor of the shipped closed loop (4 components, 1 ms) for AB, ABFO,
   ABFORO, through the FMUs and in process; start-up (import, extract, instantiate,
   initialize) apart;
2. against other masters on the same .ssp and span: libcosim (libcosimpy) and
   fmpy.ssp.simulate_ssp;
3. per step: each FMU's set+get+doStep through our FMUComponent and in process, the
   plant's step, the estimator's output and update, the master's own overhead;
4. hardware in the loop: the virtual rig in another process over loopback, cycle time
   and lateness percentiles;
5. sweeps: 20 runs on 1 and 2 local workers; a Dask LocalCluster's overhead per run;
6. our FMU library against pythonfmu's, both built in this run (bench/bench_native.py):
   the per-call table (get, set, do_step through each, and in process) and the
   real-time factor of ``cosim run`` (22 s against 2 s of ABFO and ABFORO) through each,
   FMI 2.0 and 3.0, and in process.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

RESULTS = ROOT / "bench" / "results.json"


def median_of(fn, repeats: int):
    values = [fn() for _ in range(repeats)]
    return statistics.median(values), values


def closed_loop(system: str, repeats: int, span: float) -> dict:
    from orchestrator.cosim.system import run_system

    out = {}
    for backend in ("fmu", "inprocess"):
        for mode in ("AB", "ABFO", "ABFORO"):
            def once():
                t0 = time.perf_counter()
                _, info = run_system(system, stop_time=span, parameter_sets=[mode], backend=backend, record=[],
                                     keep=False)
                total = time.perf_counter() - t0
                return info["wall_time_s"], total - info["wall_time_s"]
            runs = [once() for _ in range(repeats)]
            wall = statistics.median(r[0] for r in runs)
            out[f"{backend} {mode}"] = {"rtf": span / wall, "stepping_s": wall,
                                        "startup_s": statistics.median(r[1] for r in runs)}
    for mode in ("AB", "ABFO", "ABFORO"):
        out[f"fmu/inprocess {mode}"] = out[f"fmu {mode}"]["stepping_s"] / out[f"inprocess {mode}"]["stepping_s"]
    return out


def other_masters(system: str, repeats: int, span: float) -> dict:
    from orchestrator.cosim.ssp import SSPArchive
    from orchestrator.cosim.system import run_system

    n = int(round(span / 1e-3))

    def ours(algorithm):
        t0 = time.perf_counter()
        run_system(system, stop_time=span, algorithm=algorithm, record=[], keep=False)  # default sets: ABFORO
        return time.perf_counter() - t0

    def libcosim():
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

        log_output_level(CosimLogLevel.ERROR)
        t0 = time.perf_counter()
        ex = CosimExecution.from_ssp_file(system)
        ex.step(n)
        wall = time.perf_counter() - t0
        del ex
        return wall

    def fmpy_ssp():
        from fmpy.ssp.simulation import simulate_ssp
        from fmpy.ssp.ssd import Parameter, ParameterSet

        with SSPArchive(system) as desc:
            start = desc.start_values()
        ps = ParameterSet(name="defaults")
        ps.parameters = [Parameter(name=f"{c}.{k}", value=v) for c, vals in start.items() for k, v in vals.items()]
        t0 = time.perf_counter()
        simulate_ssp(system, stop_time=span, step_size=1e-3, parameter_set=ps)
        return time.perf_counter() - t0

    res = {}
    for name, fn in (("ours gauss-seidel", lambda: ours("gauss-seidel")), ("ours jacobi", lambda: ours("jacobi")),
                     ("libcosim", libcosim), ("fmpy.ssp", fmpy_ssp)):
        res[name] = {"wall_s": median_of(fn, repeats)[0]}
    res["ours / libcosim"] = res["ours jacobi"]["wall_s"] / res["libcosim"]["wall_s"]
    res["ours / fmpy.ssp"] = res["ours jacobi"]["wall_s"] / res["fmpy.ssp"]["wall_s"]
    res["note"] = (f"{span:g} s of the default sets (ABFORO), start-up included for all (libcosim and fmpy.ssp "
                   "load the FMUs themselves); ours jacobi is the like-for-like algorithm")
    return res


def per_step(system: str, steps: int) -> dict:
    import numpy as np

    from fmus.models import MODELS, BallScrewPlant
    from fmus.models.estimator import DekfRnnEstimator, EstimatorParams
    from orchestrator.cosim.components import ModelComponent
    from orchestrator.cosim.fmu import FMUComponent
    from orchestrator.cosim.ssp import SSPArchive
    from orchestrator.study.runner import closed_loop_master

    def cost(comp):
        comp.initialize(0.0, None)
        ins, outs = comp.inputs(), comp.outputs()
        ri, ro = (comp.refs(ins) if ins else None), comp.refs(outs)
        values = [0.01] * len(ins)
        t0 = time.perf_counter()
        for k in range(steps):
            if ri is not None:
                comp.set(ri, values)
            comp.get(ro)
            comp.do_step(k * 1e-3, 1e-3)
        return (time.perf_counter() - t0) / steps * 1e6

    res = {}
    with SSPArchive(system) as desc:
        for c in desc.components:
            fmu = FMUComponent(c.name, desc.root / c.source)
            try:
                a = cost(fmu)
            finally:
                fmu.close()
            b = cost(ModelComponent(c.name, fmu.model_identifier))
            res[f"{fmu.model_identifier} us/step"] = {"fmu": a, "inprocess": b, "fmi_overhead": a - b}
    plant = BallScrewPlant()
    t0 = time.perf_counter()
    for k in range(steps):
        plant.update(k * 1e-3, [0.2 * np.sin(k * 1e-3)], 1e-3)
    res["plant update us"] = (time.perf_counter() - t0) / steps * 1e6
    est = DekfRnnEstimator(EstimatorParams.from_flat(learning_delay=0.0))
    x = [0.01, 0.02, 0.1, 0.0] + [0.0] * (len(DekfRnnEstimator.inputs) - 4)  # q, q_dot, u, T_f_hat; regressors
    t0 = time.perf_counter()
    for k in range(steps):
        est.output(k * 1e-3, x)
    t1 = time.perf_counter()
    for k in range(steps):
        est.update(k * 1e-3, x, 1e-3)
    t2 = time.perf_counter()
    res["estimator output us"] = (t1 - t0) / steps * 1e6
    res["estimator update us (dead zone as shipped)"] = (t2 - t1) / steps * 1e6
    master = closed_loop_master()
    master.initialize(0.0, steps * 1e-3, {"controller": {"mode": 2}})
    t0 = time.perf_counter()
    master.run(0.0, steps * 1e-3, [])
    loop = (time.perf_counter() - t0) / steps * 1e6
    models = sum(v["inprocess"] for k, v in res.items() if k.endswith("us/step"))
    res["in-process loop us/step"] = loop
    res["master overhead us/step (loop - components alone)"] = loop - models
    res["note"] = "components alone: each fed constant inputs; the loop: the real closed loop, ABFORO"
    _ = MODELS
    return res


def hil(system: str, span: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as d:
        import socket
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        url = f"udp://127.0.0.1:{port}"
        rig = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", url, "--once"], env=env,
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        rig.stdout.readline()
        out = Path(d) / "hil.csv"
        r = subprocess.run([sys.executable, "-m", "orchestrator", "hil", system, "--rig", url, "--stop-time",
                            str(span), "--parameter-set", "ABFO", "--output", str(out)], env=env, cwd=ROOT,
                           capture_output=True, text=True, timeout=span + 120)
        rig.wait(30)
        if r.returncode != 0:
            return {"error": r.stderr.strip().splitlines()[-1]}
        from orchestrator.cosim.outputs import sibling

        t = json.loads(sibling(out, "timing.json").read_text())
        return {k: t[k] for k in ("samples", "cycle_ms", "lateness_ms", "misses", "lost")}


def sweeps(system: str) -> dict:
    from orchestrator.study.sweep import Study, sweep

    def study(samples, span):
        return Study(system=system, vary={"plant.friction_scale": [0.8, 1.4]}, modes=["ABFO"], samples=samples,
                     stop_time=span, backend="fmu")

    res = {}
    with tempfile.TemporaryDirectory() as d:
        for jobs in (1, 2):
            t0 = time.perf_counter()
            sweep(study(20, 4.0), Path(d) / f"local{jobs}", jobs=jobs, show_progress=False)
            res[f"20 runs of 4 s, {jobs} local worker(s), s"] = time.perf_counter() - t0
        res["2 workers / 1 worker"] = res["20 runs of 4 s, 2 local worker(s), s"] / res["20 runs of 4 s, 1 local worker(s), s"]
        try:
            from distributed import LocalCluster
        except ImportError:
            res["dask"] = "dask.distributed is not installed"
            return res
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            address = cluster.scheduler_address.replace("tcp://", "dask://")
            # once per worker, not per run: its first task imports the project and numpy (reported apart)
            t0 = time.perf_counter()
            sweep(study(2, 0.1), Path(d) / "warm", executor=address, jobs=2, show_progress=False)
            res["dask warm-up (2 runs of 0.1 s: the workers' first imports), s"] = time.perf_counter() - t0
            for label, executor in (("local", "local"), ("dask", address)):
                t0 = time.perf_counter()
                summary = sweep(study(8, 10.0), Path(d) / label, executor=executor, jobs=2, show_progress=False)
                res[f"8 runs of 10 s, {label}, s"] = time.perf_counter() - t0
                assert summary["completed"] == 8
        per_run = (res["8 runs of 10 s, dask, s"] - res["8 runs of 10 s, local, s"]) / 8 * 2  # two at a time
        run_s = res["8 runs of 10 s, local, s"] / 8 * 2
        res["dask overhead per run / a 10 s run"] = per_run / run_s
    return res


def native_layers(repeats: int, quick: bool) -> dict:
    import bench_native

    with tempfile.TemporaryDirectory() as d:
        systems = bench_native.build_systems(Path(d))
        calls = bench_native.per_call(systems, rounds=3 if quick else 15, n=2000 if quick else 5000)
        return {"per call us": calls, "rtf (cosim run, 22 s against 2 s)": bench_native.rtf(systems, repeats)}


def machine() -> dict:
    import importlib.metadata as md

    info = {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
            "load_average": os.getloadavg(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    for pkg in ("numpy", "fmpy", "pythonfmu", "libcosimpy", "dask", "distributed"):
        try:
            info[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            info[pkg] = None
    return info


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="shorter spans and fewer repeats (a smoke test)")
    ap.add_argument("--system", default=str(ROOT / "systems" / "ballscrew.ssp"))
    args = ap.parse_args()
    repeats, span = (1, 2.0) if args.quick else (args.repeats, 20.0)
    results = {"machine": machine(), "repeats": repeats, "span_s": span}
    for name, fn in (("closed loop", lambda: closed_loop(args.system, repeats, span)),
                     ("other masters", lambda: other_masters(args.system, repeats, span)),
                     ("per step", lambda: per_step(args.system, 2000 if args.quick else 10000)),
                     ("hil", lambda: hil(args.system, 2.0 if args.quick else 10.0)),
                     ("sweeps", lambda: sweeps(args.system)),
                     ("native layers", lambda: native_layers(repeats, args.quick))):
        t0 = time.perf_counter()
        results[name] = fn()
        print(f"\n== {name} ({time.perf_counter() - t0:.0f} s)")
        print(json.dumps(results[name], indent=1, default=str))
        sys.stdout.flush()
    RESULTS.write_text(json.dumps(results, indent=1, default=str))
    print(f"\nwrote {RESULTS}")
    sys.stdout.flush()
    os._exit(0)  # pythonfmu's library can abort at interpreter exit (tests/conftest.py)


if __name__ == "__main__":
    main()
