"""``cosim compare``: the paper's comparison on the FMUs through the master.

Every requested scenario runs the requested modes (default all: AB, ABFO, ABFORO, the
oracle and the composite mode; docs/benchmark.md) from the shipped system file, each run's start values from :func:`.experiment.run_values`;
runs go to parallel processes (an :class:`orchestrator.cosim.executors.Executor`) when
the machine has cores to spare. A comparison is one record, :class:`CompareJob`,
checked whole before anything starts (:meth:`CompareJob.check`). Writes DIR/results.json,
DIR/report.md and the figures (PNG) in the spirit of the paper's Figs. 5-15, as one
output set (DIR/meta.json names them): published when every run completed and every
file is written, else the previous results are left untouched.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from orchestrator.cosim import signals
from orchestrator.cosim.errors import CosimError, OutputError, UsageError
from orchestrator.cosim.executors import Executor, LocalExecutor, Progress, Task, stopped
from orchestrator.cosim.outputs import OutputFolder, check_writable_folder

from .experiment import MODES, PROBE, RECORD, REFERENCES, SCENARIOS, STEP, STOP_TIME, evaluate_claims, run_values, \
    window_for
from .report import write_report, write_summary
from .streams import RunSink, plot_every

PROGRESS_EVERY = 500  # steps between two reports of a run's progress


def run_one(system: str, scenario: str, reference: str, mode: str, overrides: dict, backend: str,
            stop_time: float, nominal: dict | None = None, progress: Progress | None = None) -> dict:
    """One row of the comparison: its metrics and the series the figures need (kept as
    the run goes: memory does not grow with the span)."""
    from orchestrator.cosim.system import run_system

    progress = progress or Progress()
    done = {"steps": 0}

    def on_step(t: float) -> None:
        k = int(round(t / STEP))
        if k - done["steps"] >= PROGRESS_EVERY:
            progress.add(k - done["steps"])
            done["steps"] = k

    steps = int(round(stop_time / STEP))
    sink = RunSink(window_for(stop_time), RECORD, plot_every(steps + 1))
    values = run_values(scenario, reference, mode, overrides, nominal)
    _, info = run_system(system, stop_time=stop_time, overrides=values, record=RECORD, backend=backend,
                         progress=on_step, sink=sink, keep=False)
    stopped(info)  # a signal reached this run: a truncated run is not a result
    progress.add(info["steps"] - done["steps"])
    return {"scenario": scenario, "mode": mode, "metrics": sink.window.metrics().as_dict(),
            "wall_time_s": info["wall_time_s"], "fmu_sha256": info["fmu_sha256"], "series": sink.series()}


@dataclass
class CompareJob:
    """One comparison: which rows, on which system, into which folder.

    ``references``: one of R1-R3 (DIR/results.json in the shape docs/cli.md gives), or
    ``"all"``, a comma-separated text or a sequence of them: every reference's runs
    share one pool of processes, each reference gets DIR/<reference>/ (results.json,
    report.md, figures) and DIR/results.json holds them all under ``"references"``,
    with DIR/report.md the tables. ``nominal``: "controller.var" -> value, the nominal
    model every row but the oracle is told (``--set-file DIR/controller.ssv`` from
    ``cosim identify``). ``modes``: ``"all"``, a comma-separated text or a sequence of
    names from MODES; the claims are checked for the modes run
    (:func:`.experiment.evaluate_claims`). With the composite mode and the probe's
    scenario among the runs, the probe (:data:`.experiment.PROBE`, a reference that
    barely moves) runs too, ABFORO (if selected) and the composite mode.
    """

    scenarios: Sequence[str] = tuple(SCENARIOS)
    references: str | Sequence[str] = "R1"
    overrides: dict = field(default_factory=dict)
    out: Path = Path("results/compare")
    system: str | Path = "systems/ballscrew.ssp"
    backend: str = "fmu"
    stop_time: float = STOP_TIME
    jobs: int | None = None
    nominal: dict = field(default_factory=dict)
    show_progress: bool = True
    modes: str | Sequence[str] = "all"

    @property
    def mode_list(self) -> list[str]:
        return modes_from(self.modes)

    @property
    def probe_modes(self) -> list[str]:
        """The modes the excitation probe runs (none unless the composite mode and the
        probe's scenario are among the runs)."""
        modes = self.mode_list
        if "composite" not in modes or PROBE["scenario"] not in self.scenarios:
            return []
        return [m for m in ("ABFORO", "composite") if m in modes]

    @property
    def single(self) -> bool:
        return isinstance(self.references, str) and self.references in REFERENCES

    @property
    def reference_list(self) -> list[str]:
        return references_from(self.references)

    def runs(self) -> list[tuple[tuple[str, str, str], Task]]:
        """(reference, scenario, mode) and its task, for every row; then the probe's,
        as ("probe", scenario, mode)."""
        rows = [((r, s, m), Task(run_one, (str(self.system), s, r, m, self.overrides, self.backend, self.stop_time,
                                           self.nominal)))
                for r in self.reference_list for s in self.scenarios for m in self.mode_list]
        s, overrides = PROBE["scenario"], {**self.overrides, **PROBE["overrides"]}
        return rows + [(("probe", s, m), Task(run_one, (str(self.system), s, PROBE["reference"], m, overrides,
                                                       self.backend, self.stop_time, self.nominal)))
                       for m in self.probe_modes]

    def check(self, system: bool = True) -> None:
        """Everything before anything starts (one UsageError): the names, the span, the
        output folder and, with ``system``, every run's values on the system read in place."""
        for s in self.scenarios:
            if s not in SCENARIOS:
                raise UsageError(f"unknown scenario {s!r}; use one of {', '.join(SCENARIOS)} or all")
        self.reference_list  # noqa: B018 - checks the names
        self.mode_list  # noqa: B018
        self.out = Path(self.out)
        check_writable_folder(self.out, "--out")
        if self.stop_time < 2 * STEP:
            raise UsageError(f"--stop-time {self.stop_time:g} s is shorter than the two steps a window needs")
        if system:
            self._check_runs()

    def _check_runs(self) -> None:
        from orchestrator.cosim.preview import preview
        from orchestrator.cosim.system import RunOptions, check_run

        if not Path(self.system).exists():
            raise UsageError(f"system file {self.system} does not exist; run 'cosim build' first")
        seen = preview(self.system, self.backend)
        for (r, s, m), task in self.runs():
            values = run_values(s, task.args[2], m, task.args[4], self.nominal)
            check_run(self.system, RunOptions(stop_time=self.stop_time, overrides=values, record=RECORD,
                                              backend=self.backend), system=seen)


def compare(scenarios: Sequence[str] = tuple(SCENARIOS), reference: str | Sequence[str] = "R1",
            overrides: dict | None = None, out: str | Path = "results/compare",
            system: str | Path = "systems/ballscrew.ssp", backend: str = "fmu",
            stop_time: float = STOP_TIME, jobs: int | None = None, show_progress: bool = True,
            nominal: dict | None = None, modes: str | Sequence[str] = "all") -> dict:
    """Run the comparison and write DIR/results.json and the report; returns the results
    (the fields are :class:`CompareJob`'s)."""
    job = CompareJob(list(scenarios), reference, dict(overrides or {}), Path(out), system, backend, stop_time, jobs,
                     dict(nominal or {}), show_progress, modes)
    job.check()
    return run_compare(job)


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
        raise UsageError(f"unknown mode {(unknown or [''])[0]!r}; use some of {', '.join(MODES)} "
                         "(comma-separated) or all")
    return [m for m in MODES if m in modes]


def run_compare(job: CompareJob, executor: Executor | None = None) -> dict:
    """Run a checked job; the output set is published only when it is whole."""
    runs = job.runs()
    t0 = time.time()
    with OutputFolder(job.out, "--out") as outset:
        with executor or LocalExecutor(job.jobs or max(1, min(len(runs), os.cpu_count() or 1))) as ex:
            outcomes = _run_all(ex, runs, job)
        try:
            results = _write(job, outcomes, outset.staging, time.time() - t0)
        except OSError as exc:
            raise OutputError(f"cannot write the results in {job.out}: {exc.strerror or exc}; the previous results "
                              "there are untouched") from None
        outset.publish("completed", command="compare", system=str(job.system), references=job.reference_list,
                       scenarios=list(job.scenarios), modes=job.mode_list, stop_time=job.stop_time)
    return results


def _write(job: CompareJob, outcomes: dict, folder: Path, wall_time: float) -> dict:
    common = {"window": list(window_for(job.stop_time)), "stop_time": job.stop_time, "step": STEP,
              "backend": job.backend, "system": str(job.system), "overrides": job.overrides, "nominal": job.nominal,
              "wall_time_s": wall_time, "fmu_sha256": next(iter(outcomes.values()))["fmu_sha256"]}
    probe = job.probe_modes
    if probe:  # the composite mode's excitation probe (experiment.PROBE)
        common["probe"] = {"text": PROBE["text"], "scenario": PROBE["scenario"],
                           "modes": {m: outcomes["probe", PROBE["scenario"], m]["metrics"] for m in probe}}
    probe_series = {m: outcomes["probe", PROBE["scenario"], m]["series"] for m in probe}
    per_reference = {}
    for r in job.reference_list:
        table = {s: {m: outcomes[r, s, m]["metrics"] for m in job.mode_list} for s in job.scenarios}
        per_reference[r] = {"reference": r, "scenarios": table, "checks": evaluate_claims(table, r), **common}
    for r, results in per_reference.items():  # one reference: DIR itself; several: DIR/<reference>/
        where = folder if job.single else folder / r
        where.mkdir(exist_ok=True)
        (where / "results.json").write_text(json.dumps(results, indent=2))
        write_report(where, results, {(s, m): v["series"] for (rr, s, m), v in outcomes.items() if rr == r},
                     probe_series)
    if job.single:
        return per_reference[job.reference_list[0]]
    results = {"references": per_reference, **common}
    (folder / "results.json").write_text(json.dumps(results, indent=2))
    write_summary(folder, results)
    return results


def _run_all(ex: Executor, runs, job: CompareJob) -> dict[tuple[str, ...], dict]:
    """Every run through the executor, with a progress bar of the steps done."""
    steps_per_run = int(round(job.stop_time / STEP))
    bar = None
    if job.show_progress:
        from tqdm import tqdm
        # disable=None: a bar on a terminal, none in a log file
        bar = tqdm(total=steps_per_run * len(runs), unit="step", unit_scale=True,
                   desc=f"compare {','.join(job.reference_list)}", dynamic_ncols=True, disable=None)

    def on_progress(steps: int) -> None:
        if bar is not None:
            bar.n = steps
            bar.refresh()

    outcomes: dict[tuple[str, ...], dict] = {}
    try:
        for outcome in ex.run([task for _, task in runs], on_progress):
            if not outcome.ok:
                signals.check()  # stopped by a signal, not failed
                raise CosimError(f"the {' '.join(runs[outcome.index][0])} run {outcome.status}: {outcome.value}")
            outcomes[runs[outcome.index][0]] = outcome.value
    finally:
        if bar is not None:
            bar.close()
    return outcomes


__all__ = ["compare", "CompareJob", "run_compare", "modes_from", "references_from", "run_one"]
