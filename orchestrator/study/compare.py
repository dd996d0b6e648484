"""``cosim compare``: the paper's comparison on the FMUs through the master.

Every requested scenario runs the requested modes (default all: AB, ABFO, ABFORO, the
oracle and the composite mode; DESIGN.md section 6) from the shipped system file, each run's start values from
:func:`.experiment.run_values`; runs go to parallel processes when the machine has
cores to spare. Writes DIR/results.json, DIR/report.md and the figures (PNG) in the
spirit of the paper's Figs. 5-15.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from pathlib import Path
from typing import Sequence

from orchestrator.cosim import signals
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.outputs import OutputLock, check_writable, partial_path

from .experiment import MODES, PROBE, RECORD, REFERENCES, SCENARIOS, STEP, STOP_TIME, evaluate_claims, metrics, \
    run_values, window_for
from .report import write_report, write_summary

PLOT_EVERY = 10  # keep every 10th sample (10 ms) for the figures

_progress = None  # shared step counter of the runs' processes


def run_one(system: str, scenario: str, reference: str, mode: str, overrides: dict, backend: str,
            stop_time: float, nominal: dict | None = None) -> dict:
    """One row of the comparison: its metrics and the series the figures need."""
    from orchestrator.cosim.system import run_system

    counter = _progress
    state = {"last": 0}

    def progress(t: float) -> None:
        k = int(t / STEP)
        if counter is not None and k - state["last"] >= 500:
            with counter.get_lock():
                counter.value += k - state["last"]
            state["last"] = k

    values = run_values(scenario, reference, mode, overrides, nominal)
    result, info = run_system(system, stop_time=stop_time, overrides=values,
                              record=RECORD, backend=backend, progress=progress)
    if info["status"] != "completed":  # a signal reached this run: a truncated run is not a result
        signals.check()
    if counter is not None:
        with counter.get_lock():
            counter.value += info["steps"] - state["last"]
    reduced = result[::PLOT_EVERY]
    return {"scenario": scenario, "mode": mode, "metrics": metrics(result, window_for(stop_time)).as_dict(),
            "wall_time_s": info["wall_time_s"], "fmu_sha256": info["fmu_sha256"],
            "series": {n: reduced[n].tolist() for n in reduced.dtype.names}}


def compare(scenarios: Sequence[str] = tuple(SCENARIOS), reference: str | Sequence[str] = "R1",
            overrides: dict | None = None, out: str | Path = "results/compare",
            system: str | Path = "systems/ballscrew.ssp", backend: str = "fmu",
            stop_time: float = STOP_TIME, jobs: int | None = None, show_progress: bool = True,
            nominal: dict | None = None, modes: str | Sequence[str] = "all") -> dict:
    """Run the comparison and write DIR/results.json and the report; returns the results.

    ``reference``: one of R1-R3 (DIR/results.json in DESIGN.md's shape), or ``"all"``, a
    comma-separated text or a sequence of them: every reference's runs share one pool of
    processes, each reference gets DIR/<reference>/ (results.json, report.md, figures) and
    DIR/results.json holds them all under ``"references"``, with DIR/report.md the tables.
    ``nominal``: "controller.var" -> value, the nominal model every row but the oracle is
    told (``cosim compare --set-file DIR/controller.ssv`` from ``cosim identify``).
    ``modes``: ``"all"``, a comma-separated text or a sequence of names from MODES; the
    claims are checked for the modes run (:func:`.experiment.evaluate_claims`)."""
    modes = modes_from(modes)
    for s in scenarios:
        if s not in SCENARIOS:
            raise UsageError(f"unknown scenario {s!r}; use one of {', '.join(SCENARIOS)} or all")
    references = references_from(reference)
    system = str(system)
    if not Path(system).exists():
        raise UsageError(f"system file {system} does not exist; run 'cosim build' first")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; give a folder for the results and the report")
    check_writable(out / "results.json", "--out")
    with OutputLock(out, "--out"):
        return _compare(scenarios, references, modes, overrides, out, system, backend, stop_time, jobs,
                        show_progress, nominal, single=isinstance(reference, str) and reference in REFERENCES)


def references_from(reference: str | Sequence[str]) -> list[str]:
    """"R2", "all", "R1,R3" or a sequence of names -> the references, checked."""
    if isinstance(reference, str):
        reference = list(REFERENCES) if reference == "all" else [r.strip() for r in reference.split(",")]
    unknown = [r for r in reference if r not in REFERENCES]
    if unknown or not reference:
        raise UsageError(f"unknown reference {(unknown or [''])[0]!r}; use one of {', '.join(REFERENCES)} or all")
    return list(dict.fromkeys(reference))


def modes_from(modes: str | Sequence[str]) -> list[str]:
    """"all", "ABFORO,composite" or a sequence of names -> the modes, checked, in MODES order."""
    if isinstance(modes, str):
        modes = list(MODES) if modes == "all" else [m.strip() for m in modes.split(",")]
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise UsageError(f"unknown mode {(unknown or [''])[0]!r}; use some of {', '.join(MODES)} (comma-separated) or all")
    return [m for m in MODES if m in modes]


def _compare(scenarios, references, modes, overrides, out: Path, system: str, backend, stop_time, jobs,
             show_progress, nominal, single: bool) -> dict:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot make the folder --out {out}: {exc.strerror or exc}") from None
    runs = [((r, s, m), (system, s, r, m, overrides or {}, backend, stop_time, nominal or {}))
            for r in references for s in scenarios for m in modes]
    probe = [m for m in ("ABFORO", "composite") if m in modes] if "composite" in modes and PROBE["scenario"] in scenarios \
        else []
    runs += [(("probe", PROBE["scenario"], m), (system, PROBE["scenario"], PROBE["reference"], m,
                                                {**(overrides or {}), **PROBE["overrides"]}, backend, stop_time,
                                                nominal or {})) for m in probe]
    t0 = time.time()
    outcomes = _run_all(runs, jobs, int(round(stop_time / STEP)), f"compare {','.join(references)}",
                        show_progress)
    common = {"window": list(window_for(stop_time)), "stop_time": stop_time, "step": STEP, "backend": backend,
              "system": system, "overrides": overrides or {}, "nominal": nominal or {},
              "wall_time_s": time.time() - t0, "fmu_sha256": next(iter(outcomes.values()))["fmu_sha256"]}
    if probe:  # the composite mode's excitation probe (experiment.PROBE)
        common["probe"] = {"text": PROBE["text"], "scenario": PROBE["scenario"],
                           "modes": {m: outcomes["probe", PROBE["scenario"], m]["metrics"] for m in probe}}
    probe_series = {m: outcomes["probe", PROBE["scenario"], m]["series"] for m in probe}
    per_reference = {}
    for r in references:
        table = {s: {m: outcomes[r, s, m]["metrics"] for m in modes} for s in scenarios}
        per_reference[r] = {"reference": r, "scenarios": table, "checks": evaluate_claims(table, r), **common}
    for r, results in per_reference.items():  # one reference: DIR itself; several: DIR/<reference>/
        folder = out if single else out / r
        folder.mkdir(exist_ok=True)
        _write_json(folder / "results.json", results)
        write_report(folder, results, {(s, m): v["series"] for (rr, s, m), v in outcomes.items() if rr == r},
                     probe_series)
    if single:
        return per_reference[references[0]]
    results = {"references": per_reference, **common}
    _write_json(out / "results.json", results)
    write_summary(out, results)
    return results


def _write_json(path: Path, data: dict) -> None:
    tmp = partial_path(path)
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)  # whole or not at all


def _run_all(runs, jobs: int | None, steps_per_run: int, label: str, show_progress: bool) -> dict:
    """run_one for every (key, args), each in its own process (LocalExecutor),
    with a progress bar fed by a shared step counter."""
    global _progress
    from orchestrator.cosim.errors import CosimError
    from orchestrator.cosim.executors import LocalExecutor

    jobs = jobs or max(1, min(len(runs), (os.cpu_count() or 1)))
    counter = mp.get_context("fork").Value("q", 0)
    _progress = counter  # the runs' processes are forked from here: they inherit it
    bar = None
    if show_progress:
        from tqdm import tqdm
        # disable=None: a bar on a terminal, none in a log file
        bar = tqdm(total=steps_per_run * len(runs), unit="step", unit_scale=True, desc=label, dynamic_ncols=True,
                   disable=None)

    def tick():
        if bar is not None:
            bar.n = counter.value
            bar.refresh()

    outcomes: dict[tuple[str, ...], dict] = {}
    try:
        for k, ok, value in LocalExecutor(jobs).run([(run_one, args) for _, args in runs], tick):
            if not ok:
                signals.check()  # stopped by a signal, not failed
                raise CosimError(f"the {' '.join(runs[k][0])} run failed: {value}")
            outcomes[runs[k][0]] = value
    finally:
        _progress = None
        if bar is not None:
            tick()
            bar.close()
    return outcomes


__all__ = ["compare", "modes_from", "references_from", "run_one"]
