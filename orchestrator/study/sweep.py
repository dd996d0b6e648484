"""``cosim sweep``: a Monte Carlo or grid study of the comparison under plant variations.

A study is the shipped comparison (orchestrator.study.experiment: references, modes,
the oracle rule, the window) over many plants: each varied parameter
(``--vary plant.friction_scale=0.8:1.4``, or ``=a,b,c`` for given levels) is drawn
per sample, Latin hypercube by default (``--design lhs|mc|grid``, seeded: the study
file records the seed and every value, so it reruns identically), and every sample
runs once per mode and reference, a full co-simulation through the master (the FMUs by
default). A study is described on the command line or in a TOML file (``--study
study.toml`` with the same keys; an option given on the command line wins over the
file). Every value of every sample is checked before the first run starts, and so are
the study's size limits (:data:`LIMITS`).

DIR/runs.csv holds one row per run (run, sample, mode, reference, the varied values,
status, rms_error, max_error, rms_u, wall_time_s, message), appended whole as runs
finish (one write and an fsync per row). Ctrl-C keeps what finished, and rows of runs
stopped by the signal say ``interrupted``; a rerun with the same study resumes: runs
completed in runs.csv are not run again, and a torn or damaged row (a crash in the
middle of a write) is dropped and its run done again. DIR/summary.png shows the
distribution of the RMS error per mode (the paper's ranking under uncertainty),
DIR/report.md the table of medians and percentiles, DIR/summary.json the numbers and
DIR/meta.json the state of the study they describe (completed, or interrupted or
failed with the runs so far, then without the figure); DIR/study.json is the study.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from orchestrator.cosim import signals
from orchestrator.cosim.errors import CosimError, UsageError
from orchestrator.cosim.executors import ExecutorSpec, Outcome, Progress, Task, parse_executor, stopped
from orchestrator.cosim.inputs import SEED_RANGE, read_input
from orchestrator.cosim.outputs import OutputFolder, check_writable_folder

from .experiment import MODES, REFERENCES, STOP_TIME, run_values, window_for
from .streams import RunSink

__all__ = ["Study", "parse_vary", "sweep", "sweep_run", "study_from_args", "RunsTable", "LIMITS"]

log = logging.getLogger("cosim")

FIELDS = ("run", "sample", "mode", "reference", "status", "rms_error", "max_error", "rms_u", "wall_time_s", "message")
METRICS = ("rms_error", "max_error", "rms_u", "wall_time_s")
STATUSES = ("completed", "failed", "interrupted")
RECORD = ["trajectory.q_d", "plant.q_true", "controller.u"]
#: a study's size: samples, runs (samples x modes x references), and simulated seconds in all
LIMITS = {"samples": 100_000, "runs": 100_000, "simulated_s": 1e7}
DESIGNS = ("lhs", "mc", "grid")


@dataclass
class Study:
    system: str
    vary: dict[str, list[float]]  # "comp.var" -> [low, high] (a range) or [a, b, c, ...] with levels=True
    levels: dict[str, bool] = field(default_factory=dict)  # True: the values are levels, not a range
    modes: list[str] = field(default_factory=lambda: ["AB", "ABFO", "ABFORO"])
    references: list[str] = field(default_factory=lambda: ["R1"])
    design: str = "lhs"  # lhs, mc, grid
    samples: int = 20
    grid_levels: int = 3
    seed: int = 0
    stop_time: float = STOP_TIME
    backend: str = "fmu"

    def check(self) -> None:
        """The study's own fields and size (no file is read)."""
        bad = [m for m in self.modes if m not in MODES]
        if bad or not self.modes:
            raise UsageError(f"--mode {(bad or [''])[0]!r}: use some of {', '.join(MODES)}")
        bad = [r for r in self.references if r not in REFERENCES]
        if bad or not self.references:
            raise UsageError(f"--reference {(bad or [''])[0]!r}: use some of {', '.join(REFERENCES)}")
        if self.design not in DESIGNS:
            raise UsageError(f"--design {self.design!r}: use lhs, mc or grid")
        if not self.vary:
            raise UsageError("nothing to vary: give --vary comp.var=LOW:HIGH (or =a,b,c)")
        if self.samples < 1 or self.grid_levels < 2:
            raise UsageError("--samples must be at least 1 and --levels at least 2")
        if self.backend not in ("fmu", "inprocess"):
            raise UsageError(f"backend {self.backend!r}: use fmu or inprocess")
        if not SEED_RANGE[0] <= self.seed <= SEED_RANGE[1]:
            raise UsageError(f"--seed {self.seed} is not in [{SEED_RANGE[0]}, {SEED_RANGE[1]}]")
        self._check_size()

    def _check_size(self) -> None:
        n = self.sample_count()
        runs = n * len(self.modes) * len(self.references)
        for what, value, limit in (("samples", n, LIMITS["samples"]), ("runs", runs, LIMITS["runs"]),
                                   ("simulated seconds", runs * self.stop_time, LIMITS["simulated_s"])):
            if value > limit:
                raise UsageError(f"the study has {value:.4g} {what}, more than the limit of {limit:g}; give fewer "
                                 "samples, levels, modes or references, or a shorter --stop-time")

    def sample_count(self) -> int:
        if self.design != "grid":
            return self.samples
        return math.prod(len(v) if self.levels.get(n) else self.grid_levels for n, v in self.vary.items())

    def check_runs(self) -> None:
        """Every run of the study on the system read in place, before any starts (see :func:`check_study`)."""
        self.check()
        check_study(self)

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]

    def samples_table(self) -> list[dict[str, float]]:
        """The varied values of every sample (deterministic given the seed)."""
        names = list(self.vary)
        if self.design == "grid":
            axes = [self.vary[n] if self.levels.get(n) else list(np.linspace(*self.vary[n], self.grid_levels))
                    for n in names]
            mesh = np.meshgrid(*axes, indexing="ij")
            return [dict(zip(names, map(float, point))) for point in zip(*(m.ravel() for m in mesh))]
        rng = np.random.default_rng(self.seed)
        if self.design == "lhs":
            from scipy.stats import qmc
            unit = qmc.LatinHypercube(d=len(names), seed=rng).random(self.samples)
        else:
            unit = rng.random((self.samples, len(names)))
        rows = []
        for u in unit:
            row = {}
            for n, x in zip(names, u):
                v = self.vary[n]
                row[n] = float(v[min(int(x * len(v)), len(v) - 1)]) if self.levels.get(n) else float(v[0] + x * (v[1] - v[0]))
            rows.append(row)
        return rows


def check_study(study: Study) -> None:
    """The system exists and every run's values fit it: names, types (an integer varied
    by levels only), ranges and relations of every sample, span and step of each mode and
    reference, all on the system read in place (nothing extracted, nothing started)."""
    from orchestrator.cosim.preview import check_models, preview
    from orchestrator.cosim.system import RunOptions, check_run

    if not Path(study.system).exists():
        raise UsageError(f"system file {study.system} does not exist; run 'cosim build' first")
    seen = preview(study.system, study.backend)
    by_name = {c.name: c for c in seen.components}
    for name in study.vary:
        comp, _, var = name.partition(".")
        if comp in by_name and var in by_name[comp].variables:
            if by_name[comp].variables[var].type != "Real" and not study.levels.get(name):
                raise UsageError(f"--vary {name}: an integer parameter is varied by levels (={name}=a,b,c), not "
                                 "by a range")
    _check_ends(study, seen, by_name)
    table = study.samples_table()
    for reference in study.references:
        for mode in study.modes:
            plan = check_run(study.system, RunOptions(stop_time=study.stop_time, record=RECORD, backend=study.backend,
                                                       overrides=run_values("S1", reference, mode, table[0])),
                             system=seen)
            for k, values in enumerate(table[1:], 1):
                start = {c: dict(v) for c, v in plan.start_values.items()}
                for full, value in values.items():
                    comp, _, var = full.partition(".")
                    by_name[comp].check_value(var, value)
                    start[comp][var] = value
                try:
                    check_models(seen, start, plan.step)
                except UsageError as exc:
                    raise UsageError(f"sample {k} ({_text(values)}): {exc}") from None


def _check_ends(study: Study, seen, by_name) -> None:
    """Each varied value at its ends (a range's low and high, every level) against the declared range and,
    one at a time on the study's first mode and reference, against the model's params record."""
    from orchestrator.cosim.preview import check_models
    from orchestrator.cosim.system import RunOptions, check_run

    plan = check_run(study.system, RunOptions(stop_time=study.stop_time, record=RECORD, backend=study.backend,
                                              overrides=run_values("S1", study.references[0], study.modes[0])),
                     system=seen)
    for name, values in study.vary.items():
        comp, _, var = name.partition(".")
        if comp not in by_name:
            raise UsageError(f"--vary {name}: no component {comp!r}; components: {', '.join(by_name)}")
        by_name[comp].check_names([var], ("parameter", "input"))
        for value in values:
            try:
                by_name[comp].check_value(var, value)
                check_models(seen, {**plan.start_values, comp: {**plan.start_values.get(comp, {}), var: value}},
                             plan.step)
            except UsageError as exc:
                raise UsageError(f"--vary {name} at {value:g}: {exc}") from None


def _text(values: Mapping[str, float]) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in values.items())


# -- the study from the command line or a file ----------------------------------------------------
def study_from_args(args, default_system: str = "systems/ballscrew.ssp") -> Study:
    """The study of ``cosim sweep``'s options, or of ``--study FILE.toml`` (same keys;
    ``[vary]`` maps "comp.var" to [low, high] or to {levels = [a, b, c]}); an option
    given on the command line wins over the file."""
    data: dict[str, Any] = study_file(Path(args.study)) if args.study else {}
    given = {"system": args.system, "modes": _list(args.mode), "references": _list(args.reference),
             "design": args.design, "samples": args.samples, "grid_levels": args.levels, "seed": args.seed,
             "stop_time": args.stop_time, "backend": args.backend}
    data.update({k: v for k, v in given.items() if v is not None})
    data.setdefault("system", default_system)
    if args.vary:
        vary, levels = parse_vary(args.vary)
        data["vary"] = {**data.get("vary", {}), **vary}
        data["levels"] = {**data.get("levels", {}), **levels}
    if "vary" not in data:
        data["vary"], data["levels"] = {}, {}
    study = Study(**data)
    study.check()
    return study


def _list(text: str | None) -> list[str] | None:
    return None if text is None else [x.strip() for x in text.split(",") if x.strip()]


_TYPES = {"system": str, "modes": list, "references": list, "design": str, "samples": int, "grid_levels": int,
          "seed": int, "stop_time": float, "backend": str}


def study_file(path: Path) -> dict[str, Any]:
    """A study TOML file's fields, each of its type (one UsageError naming the first that is not)."""
    import tomllib

    where = f"--study {path}"
    try:
        data = tomllib.loads(read_input(path, "--study").decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{where}: {exc}") from None
    known = {f.name for f in fields(Study)} - {"levels"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise UsageError(f"{where}: unknown key {unknown[0]!r}; the keys are {', '.join(sorted(known))}")
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "vary":
            out["vary"], out["levels"] = _vary_table(value, where)
            continue
        out[key] = _typed(key, value, where)
    return out


def _typed(key: str, value: Any, where: str) -> Any:
    kind = _TYPES[key]
    ok = (isinstance(value, kind) and not isinstance(value, bool)) or (kind is float and isinstance(value, int)
                                                                       and not isinstance(value, bool))
    if kind is list:
        ok = isinstance(value, list) and all(isinstance(x, str) for x in value)
    if not ok:
        what = {str: "a text", int: "a whole number", float: "a number", list: "a list of texts"}[kind]
        raise UsageError(f"{where}: {key} = {value!r} is not {what}")
    if kind is float and not math.isfinite(value):
        raise UsageError(f"{where}: {key} = {value!r} is not a finite number")
    return float(value) if kind is float else value


def _vary_table(table: Any, where: str) -> tuple[dict[str, list[float]], dict[str, bool]]:
    if not isinstance(table, dict):
        raise UsageError(f"{where}: vary must be a table of \"comp.var\" = [low, high] or {{levels = [a, b, c]}}")
    vary, levels = {}, {}
    for name, spec in table.items():
        is_levels = isinstance(spec, dict)
        values = spec.get("levels") if is_levels else spec
        if is_levels and set(spec) != {"levels"}:
            raise UsageError(f"{where}: vary.{name} = {spec!r}: a table of levels has the one key levels")
        if not isinstance(values, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   for v in values):
            raise UsageError(f"{where}: vary.{name} = {spec!r} is not a list of numbers")
        _check_values(f"{where}: vary.{name}", name, [float(v) for v in values], is_levels)
        vary[name], levels[name] = [float(v) for v in values], is_levels
    return vary, levels


def _check_values(where: str, name: str, values: list[float], is_levels: bool) -> None:
    if "." not in name:
        raise UsageError(f"{where}: {name!r} is not comp.var")
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{where}: the values must be finite")
    if is_levels and not values:
        raise UsageError(f"{where}: give at least one level")
    if not is_levels and (len(values) != 2 or not values[0] < values[1]):
        raise UsageError(f"{where}: a range is [low, high] with low < high (levels: {{levels = [a, b, c]}})")


def parse_vary(items: Sequence[str]) -> tuple[dict[str, list[float]], dict[str, bool]]:
    """``plant.friction_scale=0.8:1.4`` (a range) or ``plant.dac_bits=10,12,14`` (levels)."""
    vary, levels = {}, {}
    for text in items or []:
        name, sep, spec = text.partition("=")
        name = name.strip()
        if not sep or "." not in name:
            raise UsageError(f"--vary {text!r}: expected comp.var=LOW:HIGH or comp.var=a,b,c")
        try:
            if ":" in spec:
                values, is_levels = [float(x) for x in spec.split(":")], False
                if len(values) != 2 or not values[0] < values[1]:
                    raise ValueError
            else:
                values, is_levels = [float(x) for x in spec.split(",")], True
        except ValueError:
            raise UsageError(f"--vary {text!r}: LOW:HIGH with LOW < HIGH, or a list of numbers a,b,c") from None
        _check_values(f"--vary {text!r}", name, values, is_levels)
        vary[name], levels[name] = values, is_levels
    return vary, levels


# -- runs.csv -----------------------------------------------------------------------------------------
class RunsTable:
    """DIR/runs.csv: one row per finished run, appended whole (one write, then fsync).

    :meth:`read` keeps only rows that are whole and agree with the plan: a last line
    without its newline (a write cut short by a crash), a row with too few or too many
    fields, a status or a number that does not parse, or varied values other than the
    plan's are dropped (and logged), so their runs are done again."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)

    def read(self, plan: Mapping[int, dict]) -> tuple[dict[int, dict], int]:
        """(the completed runs by number, the rows dropped)."""
        if not self.path.exists():
            return {}, 0
        data = read_input(self.path, "runs.csv", "table")
        lines = data.split(b"\n")
        torn = lines.pop() != b""  # what follows the last newline: nothing, or a torn row
        if not lines:
            return {}, int(torn)
        header = next(csv.reader([lines[0].decode("utf-8", "replace")]))
        if header != self.columns:
            raise UsageError(f"{self.path} has other columns than this study's ({', '.join(header[:6])}, ...); "
                             "give another --out or remove it")
        done, dropped = {}, int(torn)
        for line in lines[1:]:
            row = self._row(line, plan)
            if row is None:
                dropped += 1
            elif row["status"] == "completed":
                done[int(row["run"])] = row
        return done, dropped

    def _row(self, line: bytes, plan: Mapping[int, dict]) -> dict | None:
        try:
            values = next(csv.reader([line.decode("utf-8")]))
        except (UnicodeDecodeError, csv.Error, StopIteration):
            return None
        if len(values) != len(self.columns):
            return None
        row = dict(zip(self.columns, values))
        try:
            planned = plan.get(int(row["run"]))
            if planned is None or row["status"] not in STATUSES:
                return None
            if any(str(planned[k]) != row[k] for k in ("sample", "mode", "reference")):
                return None
            if any(float(row[k]) != planned[k] for k in planned if "." in k):
                return None
            if row["status"] == "completed" and not all(math.isfinite(float(row[k])) for k in METRICS):
                return None
        except (ValueError, KeyError):
            return None
        return row

    def rewrite(self, rows: Sequence[dict]) -> None:
        """The table with only these rows (temporary file, fsync, rename)."""
        tmp = self.path.with_name(self.path.name + ".partial")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore", lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.path)

    def append(self, row: dict) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.columns, extrasaction="ignore", lineterminator="\n")
        if not self.path.exists():
            w.writeheader()
        w.writerow(row)
        data = buf.getvalue().encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)


# -- running the study ------------------------------------------------------------------------------
def sweep_run(system: str, scenario_values: dict, mode: str, reference: str, stop_time: float, backend: str,
              progress: Progress | None = None) -> dict:
    """One run of a study (in whatever process the executor gives it): its metrics."""
    from orchestrator.cosim.system import run_system

    progress = progress or Progress()
    t0 = time.perf_counter()
    sink = RunSink(window_for(stop_time), RECORD)
    _, info = run_system(system, stop_time=stop_time, overrides=run_values("S1", reference, mode, scenario_values),
                         record=RECORD, backend=backend, sink=sink, keep=False,
                         progress=lambda t: progress.add(0))
    stopped(info)
    return {**sink.window.metrics().as_dict(), "wall_time_s": time.perf_counter() - t0}


def sweep(study: Study, out: str | Path, executor: str | ExecutorSpec = "local", jobs: int | None = None,
          show_progress: bool = True) -> dict:
    """Run the study (resuming from DIR/runs.csv); returns its summary. Everything is
    checked first; the executor is opened (a cluster answering, with workers) before
    the output is touched."""
    study.check_runs()
    spec = executor if isinstance(executor, ExecutorSpec) else parse_executor(executor, jobs)
    out = Path(out)
    check_writable_folder(out)
    runs = _plan(study)
    with spec.open() as ex, OutputFolder(out, "--out") as outset:
        table = RunsTable(out / "runs.csv", _columns(runs[0]))
        done = _resume(out, study, runs, table)
        todo = [r for r in runs if r["run"] not in done]
        try:
            interrupted = _execute(ex, todo, study, table, done, show_progress)
        except (signals.Stopped, CosimError) as exc:
            status = "interrupted" if isinstance(exc, signals.Stopped) else "failed"
            _publish(study, outset, runs, done, status, figure=False)
            raise
        return _publish(study, outset, runs, done, "interrupted" if interrupted else "completed", figure=True)


def _plan(study: Study) -> list[dict]:
    runs = []
    for s, values in enumerate(study.samples_table()):
        for reference in study.references:
            for mode in study.modes:
                runs.append({"run": len(runs), "sample": s, "mode": mode, "reference": reference, **values})
    return runs


def _resume(out: Path, study: Study, runs: list[dict], table: RunsTable) -> dict[int, dict]:
    """The runs of this study already completed in DIR/runs.csv (a different study: refused)."""
    meta = out / "study.json"
    if meta.exists():
        try:
            saved = json.loads(read_input(meta, "study.json"))
        except ValueError:
            saved = {}
        if saved.get("digest") != study.digest():
            raise UsageError(f"--out {out} holds another study ({saved.get('digest')}); give another folder or "
                             "remove it")
    else:
        tmp = meta.with_name(meta.name + ".partial")
        tmp.write_text(json.dumps({"digest": study.digest(), "study": asdict(study)}, indent=2))
        tmp.replace(meta)
    done, dropped = table.read({r["run"]: r for r in runs})
    if dropped:
        log.warning("%s: %d torn or damaged row(s) dropped; their runs are done again", table.path, dropped)
    if table.path.exists():
        table.rewrite([done[k] for k in sorted(done)])  # only whole, completed rows
    return done


def _execute(ex, todo: list[dict], study: Study, table: RunsTable, done: dict, show_progress: bool) -> int:
    """Run what is to do; every outcome is a row. Returns how many runs were interrupted."""
    bar = None
    if show_progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="run", desc="sweep", dynamic_ncols=True, disable=None)
    tasks = [Task(sweep_run, (study.system, {k: v for k, v in r.items() if "." in k}, r["mode"], r["reference"],
                              study.stop_time, study.backend)) for r in todo]
    interrupted = 0
    try:
        for outcome in ex.run(tasks):
            row = _row(todo[outcome.index], outcome)
            interrupted += row["status"] == "interrupted"
            if row["status"] != "interrupted":
                done[row["run"]] = row
            table.append(row)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return interrupted


def _row(planned: dict, outcome: Outcome) -> dict:
    row = dict(planned)
    if outcome.ok:
        row.update(status="completed", message="", **outcome.value)
    else:
        row.update(status=outcome.status, message=outcome.value, rms_error="", max_error="", rms_u="", wall_time_s="")
    return row


def _columns(run: dict) -> list[str]:
    varied = [h for h in run if "." in h]
    return list(FIELDS[:4]) + varied + list(FIELDS[4:])


def _publish(study: Study, outset: OutputFolder, runs: list[dict], done: dict, status: str, figure: bool) -> dict:
    """summary.json, report.md and (when the study ran to its end) summary.png, as one set."""
    rows = [done[r["run"]] for r in runs if r["run"] in done]
    summary = _summary(study, runs, rows)
    folder = outset.staging
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    if figure:
        _figure(study, rows, folder / "summary.png")
    (folder / "report.md").write_text(_report(study, summary, figure))
    outset.publish(status, command="sweep", study=study.digest(), runs=len(runs), done=len(rows),
                   completed=summary["completed"], failed=summary["failed"])
    return summary


def _summary(study: Study, runs: list[dict], rows: list[dict]) -> dict:
    table = {}
    for mode in study.modes:
        for reference in study.references:
            e = np.array([float(r["rms_error"]) for r in rows
                          if r["mode"] == mode and r["reference"] == reference and r["status"] == "completed"])
            if len(e):
                table[f"{reference} {mode}"] = {"runs": int(len(e)), "median": float(np.median(e)),
                                                "p10": float(np.percentile(e, 10)), "p90": float(np.percentile(e, 90)),
                                                "max": float(e.max())}
    failed = [r for r in rows if r["status"] == "failed"]
    completed = [r for r in rows if r["status"] == "completed"]
    return {"study": study.digest(), "runs": len(runs), "completed": len(completed), "failed": len(failed),
            "interrupted": len(runs) - len(rows), "table": table, "seed": study.seed}


def _report(study: Study, summary: dict, figure: bool) -> str:
    lines = ["# Sweep", "", f"{summary['runs']} runs ({summary['completed']} completed, {summary['failed']} failed"
             f"{', ' + str(summary['interrupted']) + ' not done' if summary['interrupted'] else ''}) of "
             f"`{study.system}`, {study.design} design, seed {study.seed}, varied: "
             + ", ".join(f"{k} {v}" for k, v in study.vary.items()) + ".", "",
             "| reference, mode | runs | median RMS error [rad] | p10 | p90 | max |", "|---|---|---|---|---|---|"]
    lines += [f"| {k} | {v['runs']} | {v['median']:.3e} | {v['p10']:.3e} | {v['p90']:.3e} | {v['max']:.3e} |"
              for k, v in summary["table"].items()]
    if figure:
        lines += ["", "![distribution of the RMS error per mode](summary.png)", ""]
    else:
        lines += ["", "The study was stopped before its end: these are the runs done so far (no figure; run the "
                  "same command again to resume).", ""]
    return "\n".join(lines)


def _figure(study: Study, rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, data = [], []
    for reference in study.references:
        for mode in study.modes:
            e = [float(r["rms_error"]) for r in rows
                 if r["mode"] == mode and r["reference"] == reference and r["status"] == "completed"]
            if e:
                labels.append(f"{reference}\n{mode}")
                data.append(np.array(e) * 1e3)
    fig, ax = plt.subplots(figsize=(max(4, 1.3 * len(labels)), 4))
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_ylabel("RMS error over the window [mrad]")
    ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
