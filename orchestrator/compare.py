"""``cosim compare``: the paper's comparison on the FMUs through the master.

Every requested scenario runs AB, ABFO, ABFORO and the oracle (DESIGN.md section 6)
from the shipped system file with its parameter sets; runs go to parallel processes
when the machine has cores to spare. Writes DIR/results.json, DIR/report.md and the
figures (PNG) in the spirit of the paper's Figs. 5-15.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Sequence

import numpy as np

from .benchmark import MODES as MODE_SETS
from .benchmark import RECORD, SCENARIO_TEXT, SCENARIOS, STEP, STOP_TIME, WINDOW, metrics, oracle_parameters
from .errors import UsageError

MODES = tuple(MODE_SETS)
PLOT_EVERY = 10  # keep every 10th sample (10 ms) for the figures

# the paper's claims as sized in DESIGN.md section 6: (scenario, mode, versus, factor)
CHECKS = [(s, "ABFO", "AB", 0.5) for s in ("S1", "S2", "S3")] + [
    ("S1", "ABFORO", "ABFO", 1.05), ("S4", "ABFORO", "ABFO", 0.7)]

_progress = None  # shared step counter in worker processes


def _init_worker(counter) -> None:
    global _progress
    _progress = counter


def _parameter_sets(scenario: str, reference: str, mode: str) -> list[str]:
    return [scenario, reference, f"oracle-{scenario}" if mode == "oracle" else mode]


def run_overrides(scenario: str, mode: str, overrides: dict) -> dict:
    """The overrides of one run. The oracle's nominal model follows the plant's true
    friction, including any plant override the user gave (explicit controller
    overrides still win)."""
    if mode != "oracle":
        return dict(overrides)
    plant = {k.split(".", 1)[1]: v for k, v in {**SCENARIOS[scenario], **overrides}.items()
             if k.startswith("plant.")}
    return {**oracle_parameters(plant), **overrides}


def run_one(system: str, scenario: str, reference: str, mode: str, overrides: dict, backend: str,
            stop_time: float) -> dict:
    from .api import run_system

    counter = _progress
    state = {"last": 0}

    def progress(t: float) -> None:
        k = int(t / STEP)
        if counter is not None and k - state["last"] >= 500:
            with counter.get_lock():
                counter.value += k - state["last"]
            state["last"] = k

    result, info = run_system(system, stop_time=stop_time, parameter_sets=_parameter_sets(scenario, reference, mode),
                              overrides=run_overrides(scenario, mode, overrides), record=RECORD, backend=backend,
                              progress=progress)
    if info["status"] != "completed":  # Ctrl-C reached this run: a truncated run is not a result
        raise KeyboardInterrupt(f"{scenario} {mode} stopped at t = {info['stop_reached']:g} s")
    if counter is not None:
        with counter.get_lock():
            counter.value += info["steps"] - state["last"]
    m = metrics(result, (min(WINDOW[0], stop_time / 2), stop_time)).as_dict()
    reduced = result[::PLOT_EVERY]
    return {"scenario": scenario, "mode": mode, "metrics": m, "wall_time_s": info["wall_time_s"],
            "fmu_sha256": info["fmu_sha256"], "series": {n: reduced[n].tolist() for n in reduced.dtype.names}}


def compare(scenarios: Sequence[str] = ("S1", "S2", "S3", "S4"), reference: str = "R1",
            overrides: dict | None = None, out: str | Path = "results/compare",
            system: str | Path = "systems/ballscrew.ssp", backend: str = "fmu",
            stop_time: float = STOP_TIME, jobs: int | None = None, show_progress: bool = True) -> dict:
    for s in scenarios:
        if s not in SCENARIOS:
            raise UsageError(f"unknown scenario {s!r}; use one of {', '.join(SCENARIOS)} or all")
    if reference not in ("R1", "R2", "R3"):
        raise UsageError(f"unknown reference {reference!r}; use R1, R2 or R3")
    system = str(system)
    if not Path(system).exists():
        raise UsageError(f"system file {system} does not exist; run 'cosim build' first")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [(s, m) for s in scenarios for m in MODES]
    jobs = jobs or max(1, min(len(runs), (os.cpu_count() or 1)))
    n_steps = int(round(stop_time / STEP))
    total = n_steps * len(runs)
    ctx = mp.get_context("fork")  # children leave with os._exit: no pythonfmu exit abort
    counter = ctx.Value("q", 0)
    outcomes: dict[tuple[str, str], dict] = {}
    bar = None
    if show_progress:
        from tqdm import tqdm
        # disable=None: a bar on a terminal, none in a log file
        bar = tqdm(total=total, unit="step", unit_scale=True, desc=f"compare {reference}", dynamic_ncols=True,
                   disable=None)
    stop = threading.Event()

    def poll():
        while not stop.is_set():
            if bar is not None:
                bar.n = counter.value
                bar.refresh()
            stop.wait(0.3)

    poller = threading.Thread(target=poll, daemon=True)
    t0 = time.time()
    try:
        if jobs > 1:
            pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker, initargs=(counter,))
            try:
                futures = {pool.submit(run_one, system, s, reference, m, overrides or {}, backend, stop_time): (s, m)
                           for s, m in runs}
                poller.start()  # after the workers are forked: no thread holds a lock across fork
                for f in as_completed(futures):
                    outcomes[futures[f]] = f.result()
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
        else:
            _init_worker(counter)
            poller.start()
            for s, m in runs:
                outcomes[s, m] = run_one(system, s, reference, m, overrides or {}, backend, stop_time)
    finally:
        stop.set()
        if poller.is_alive():
            poller.join()
        if bar is not None:
            bar.n = counter.value
            bar.close()
    results = {
        "reference": reference,
        "window": [min(WINDOW[0], stop_time / 2), stop_time],
        "scenarios": {s: {m: outcomes[s, m]["metrics"] for m in MODES} for s in scenarios},
        "checks": evaluate_checks({s: {m: outcomes[s, m]["metrics"] for m in MODES} for s in scenarios}),
        "stop_time": stop_time, "step": STEP, "backend": backend, "system": system,
        "overrides": overrides or {}, "wall_time_s": time.time() - t0,
        "fmu_sha256": next(iter(outcomes.values()))["fmu_sha256"],
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    from .report import write_report
    write_report(out, results, {k: v["series"] for k, v in outcomes.items()})
    return results


def evaluate_checks(table: dict) -> list[dict]:
    out = []
    for s, mode, versus, factor in CHECKS:
        if s in table:
            a, b = table[s][mode]["rms_error"], table[s][versus]["rms_error"]
            out.append({"scenario": s, "claim": f"{mode} <= {factor:g} x {versus}", "ratio": a / b,
                        "passed": bool(a <= factor * b)})
    for s, rows in table.items():
        best = min(v["rms_error"] for m, v in rows.items() if m != "oracle")
        ratio = rows["oracle"]["rms_error"] / best
        out.append({"scenario": s, "claim": "oracle lowest (within 10 %)", "ratio": ratio, "passed": bool(ratio <= 1.1)})
    return out


def format_table(results: dict) -> str:
    lines = [f"reference {results['reference']}, metrics over t in "
             f"[{results['window'][0]:g}, {results['window'][1]:g}] s (errors in rad, torque in N m)", ""]
    lines.append(f"{'scenario':8s} {'mode':7s} {'rms_error':>11s} {'max_error':>11s} {'rms_u':>8s} {'/AB':>6s} {'/ABFO':>6s}")
    for s, rows in results["scenarios"].items():
        for m, v in rows.items():
            lines.append(f"{s:8s} {m:7s} {v['rms_error']:11.3e} {v['max_error']:11.3e} {v['rms_u']:8.4f} "
                         f"{v['rms_error'] / rows['AB']['rms_error']:6.3f} {v['rms_error'] / rows['ABFO']['rms_error']:6.3f}")
    lines.append("")
    for c in results["checks"]:
        lines.append(f"  [{'pass' if c['passed'] else 'FAIL'}] {c['scenario']}: {c['claim']}  (ratio {c['ratio']:.3f})")
    return "\n".join(lines)


__all__ = ["compare", "format_table", "SCENARIO_TEXT"]
