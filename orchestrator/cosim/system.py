"""Loading and running a system file: what ``cosim run`` does, as functions.

:func:`check_run` checks a run before anything starts (the system read in place, see
:mod:`.preview`: every name, value, step, span and output); :func:`open_system` loads an
SSP system (archive, folder or .ssd) into components (FMUs or the same models in
process) with their start values; :func:`run_system` does both and runs the system with
the master, and returns the recorded structured array (time first) and a dict of the
run's metadata. A run's options are one record, :class:`RunOptions`. With an output,
the run's set (the data, ``<output>.meta.json``, ``<output>.timing.json`` for a
session's report) is published as :mod:`.outputs` describes. Examples are in
:mod:`orchestrator.api`.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import math
import platform
import signal
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from . import signals
from .components import Component, ModelComponent
from .errors import CosimError, OutputError, UsageError
from .inputs import check_input_file
from .master import DEFAULT_MAX_STEPS, Connection, Master
from .outputs import OutputFile, check_writable, meta_path
from .preview import SystemPreview, check_models, preview
from .ssp import SSPArchive, SystemDescription, check_archive

OUTPUT_SUFFIXES = (".csv", ".mat")


def parse_assignment(text: str) -> tuple[str, str, float]:
    """``"plant.J=0.3"`` -> ("plant", "J", 0.3); a clear UsageError otherwise."""
    if "=" not in text:
        raise UsageError(f"--set {text!r}: expected component.variable=value")
    name, raw = text.split("=", 1)
    name = name.strip()
    if "." not in name:
        raise UsageError(f"--set {text!r}: {name!r} is not component.variable")
    comp, var = name.split(".", 1)
    try:
        value = float(raw)
    except ValueError:
        raise UsageError(f"--set {text!r}: {raw.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"--set {text!r}: the value must be a finite number, not {raw.strip()}")
    return comp, var, value


def overrides_from(items: Sequence[str] | None) -> dict[str, float]:
    """``--set comp.var=value`` items -> {"comp.var": value} (one clear error each)."""
    out = {}
    for text in items or []:
        comp, var, value = parse_assignment(text)
        out[f"{comp}.{var}"] = value
    return out


def values_from_set_files(items: Sequence[str] | None) -> dict[str, Any]:
    """``--set-file [COMP=]FILE.ssv`` items -> {"comp.var": value}; the component is the
    file's stem when not given (``controller.ssv`` -> controller)."""
    from .ssp import read_ssv

    out: dict[str, Any] = {}
    for text in items or []:
        comp, sep, path = text.partition("=")
        if not sep:
            comp, path = Path(text).stem, text
        path = Path(path)
        check_input_file(path, "--set-file")
        for var, value in read_ssv(path).values.items():
            out[f"{comp}.{var}"] = value
    return out


def exit_status(info: dict) -> int:
    """The command's exit status for a run's info: 0 completed, 130 stopped by SIGINT
    (Ctrl-C), 143 by SIGTERM."""
    if info["status"] != "interrupted":
        return 0
    return 143 if info.get("signal") == "SIGTERM" else 130


@dataclass(frozen=True)
class RunOptions:
    """How to run a system file: ``cosim run``'s options, with the command line's defaults.

    ``stop_time`` and ``step`` in s (default: the system's DefaultExperiment, else 1 s
    and 1 ms); ``overrides``: "comp.var" -> value, after the default and the selected
    ``parameter_sets``; ``record``: "comp.var" names (default: every output);
    ``output``: a CSV (streamed) or a .mat, published as a set (:mod:`.outputs`);
    ``realtime``: a real-time factor; ``progress(t)``: called after every step;
    ``sink(rows)``: every recorded row once, in blocks (time first); ``keep=False``:
    memory independent of the run's length (``result`` then holds the last rows; the
    rest went to the file and the sink); ``replace``: see :func:`open_system`;
    ``session(system, step)``: a context manager around initialization and stepping
    (the hardware adapter's real-time set-up and timing report), whose dict goes to
    ``info["hardware"]`` and ``<output>.timing.json``; ``max_steps``: a longer run is
    refused before it starts, with its estimate; ``tap``: the live scope's
    (:mod:`orchestrator.scope`), see :meth:`.master.Master.run`.
    """

    stop_time: float | None = None
    step: float | None = None
    algorithm: str = "gauss-seidel"
    parameter_sets: Sequence[str] = ()
    overrides: Mapping[str, Any] = field(default_factory=dict)
    record: Sequence[str] | None = None
    output: str | Path | None = None
    realtime: float | None = None
    backend: str = "fmu"
    progress: Callable[[float], None] | None = None
    sink: Callable[[np.ndarray], None] | None = None
    keep: bool = True
    replace: Mapping[str, Callable[[str], Component]] = field(default_factory=dict)
    session: Callable | None = None
    max_steps: int = DEFAULT_MAX_STEPS
    tap: Any = None

    @property
    def out(self) -> Path | None:
        return Path(self.output) if self.output is not None else None

    @property
    def mat(self) -> bool:
        return self.out is not None and self.out.suffix.lower() == ".mat"


@dataclass
class RunPlan:
    """A run checked before anything started (:func:`check_run`)."""

    system: SystemPreview
    start_values: dict[str, dict[str, Any]]
    start: float
    stop: float
    step: float
    steps: int
    record: list[str]


@dataclass
class LoadedSystem:
    description: SystemDescription
    components: list[Component]
    connections: list[Connection]
    start_values: dict[str, dict[str, Any]]
    fmu_hashes: dict[str, str]
    dropped: list[Connection] = field(default_factory=list)  # to variables a replacement lacks


def _model_identifier(fmu: Path) -> str:
    from fmpy import read_model_description

    try:
        md = read_model_description(str(fmu), validate=False)
    except Exception as exc:
        raise UsageError(f"{fmu} is not a readable FMU: {exc}") from None
    if md.coSimulation is None:
        raise UsageError(f"{fmu} is not a co-simulation FMU")
    return md.coSimulation.modelIdentifier


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_output(output: str | Path | None, what: str = "--output") -> Path | None:
    """A file output that can be written and that names its format (.csv or .mat)."""
    if output is None:
        return None
    out = Path(output)
    check_writable(out, what)
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise UsageError(f"{what} {out}: the name must end in .csv or .mat")
    return out


def check_run(path: str | Path, options: RunOptions | None = None, system: SystemPreview | None = None) -> RunPlan:
    """Check a run of the system file with ``options`` before anything starts: the
    system read in place (nothing extracted or loaded), every name and value against
    what its component declares (and our models' params records), the connections and
    their algebraic loops, the recorded names, the span and step, the real-time factor,
    the output. Raises UsageError (one line); creates nothing. ``system``: the
    system's :func:`.preview.preview` when it is at hand (many runs of one system)."""
    opts = options or RunOptions()
    check_output(opts.output)
    system = system or preview(path, opts.backend, opts.replace)
    desc = system.description
    by_name = {c.name: c for c in system.components}
    start = _start_values(desc, by_name, opts.replace, opts.parameter_sets, opts.overrides, warn=False)
    stop, h = _span(desc, opts.stop_time, opts.step)
    connections, _ = _connections(desc, by_name, opts.replace)
    master = Master(system.components, connections, h, opts.algorithm, max_steps=opts.max_steps)
    n = master.step_count(desc.start_time, stop)
    record = list(opts.record) if opts.record is not None else [
        f"{c.name}.{o}" for c in system.components for o in c.outputs()]
    master.schedule(record)
    check_models(system, start, h)
    if opts.realtime is not None:
        from .realtime import Pacer
        Pacer(opts.realtime, h)
    return RunPlan(system, start, desc.start_time, stop, h, n, record)


def _connections(desc: SystemDescription, by_name, replace) -> tuple[list[Connection], list[Connection]]:
    """The system's connections, and apart those to variables a replacement lacks."""
    connections, dropped = [], []
    for ends in desc.connections:
        conn = Connection(*ends)
        missing = [f"{n}.{v}" for n, v in ((conn.src, conn.src_var), (conn.dst, conn.dst_var))
                   if n in (replace or {}) and v not in by_name[n].variables]
        (dropped if missing else connections).append(conn)
    return connections, dropped


@contextlib.contextmanager
def open_system(path: str | Path, backend: str = "fmu", parameter_sets: Sequence[str] = (),
                overrides: Mapping[str, float] | None = None,
                replace: Mapping[str, Callable[[str], Component]] | None = None) -> Iterator[LoadedSystem]:
    """Load a system file; components are FMUs (``backend="fmu"``) or the same models
    in process (``"inprocess"``). Start values = the default parameter sets, then the
    selected ones, then ``overrides`` ("comp.var" -> value), checked against each
    component's variables before anything runs. Everything loaded is closed on exit.

    ``replace`` swaps components by name for others made by ``factory(name)`` (the
    hardware adapter takes the plant's place): the system's parameter values the
    replacement does not have are left out (they described what was replaced), and so
    are the connections to variables it does not have (listed in ``dropped``); the
    user's overrides must fit the replacement.
    """
    if backend not in ("fmu", "inprocess"):
        raise UsageError(f"unknown backend {backend!r}; use fmu or inprocess")
    replace = replace or {}
    with SSPArchive(path) as desc:
        unknown = [name for name in replace if name not in {c.name for c in desc.components}]
        if unknown:
            raise UsageError(f"the system {path} has no component {unknown[0]!r} to replace")
        comps: list[Component] = []
        hashes: dict[str, str] = {}
        try:
            for c in desc.components:
                signals.check()  # a safe point between two components (never inside an FMU call)
                comps.append(_load(desc, c, path, backend, replace, hashes))
            by_name = {c.name: c for c in comps}
            start = _start_values(desc, by_name, replace, parameter_sets, overrides)
            connections, dropped = _connections(desc, by_name, replace)
            signals.check()
            yield LoadedSystem(desc, comps, connections, start, hashes, dropped)
        finally:
            with signals.deferred():  # every component closed (its folder removed) before a signal stops us
                for comp in comps:
                    with contextlib.suppress(Exception):
                        comp.close()


def _load(desc: SystemDescription, c, path, backend: str, replace, hashes: dict[str, str]) -> Component:
    """One component of the system: its replacement, the model in process, or the FMU."""
    root = desc.root.resolve()
    fmu = (desc.root / c.source).resolve()
    if desc.from_archive and fmu != root and root not in fmu.parents:
        raise UsageError(f"component {c.name}: its source {c.source} points outside the system {path}; "
                         "sources must be inside it")
    if not fmu.exists():
        raise UsageError(f"component {c.name}: {c.source} is missing from {path}")
    if zipfile.is_zipfile(fmu):
        check_archive(fmu, "FMU")
    hashes[c.name] = _sha256(fmu)
    if c.name in replace:
        return replace[c.name](c.name)
    if backend == "inprocess":
        return ModelComponent(c.name, _model_identifier(fmu))
    from .fmu import FMUComponent
    return FMUComponent(c.name, fmu)


def _start_values(desc, by_name, replace, parameter_sets, overrides, warn: bool = True) -> dict[str, dict[str, Any]]:
    """The default sets, the system's own parameters, the selected sets, then the overrides
    (``nominal.J`` on every target of the system's parameter); each checked against its variable."""
    start = desc.start_values(list(parameter_sets))
    overrides = desc.expand(dict(overrides or {}))
    for name in replace or {}:
        start[name] = {k: v for k, v in start.get(name, {}).items() if k in by_name[name].variables}
    for full, value in (overrides or {}).items():
        comp, var = full.split(".", 1) if "." in full else (full, "")
        if comp not in by_name:
            raise UsageError(f"--set {full}: no component {comp!r}; components: {', '.join(by_name)}")
        by_name[comp].check_names([var], ("parameter", "input"))
        start.setdefault(comp, {})[var] = value
    for comp, values in start.items():
        for var, value in values.items():
            if var in by_name[comp].variables:
                by_name[comp].check_value(var, value)
    if warn:
        _warn_if_split(desc, start)
    return start


def _warn_if_split(desc: SystemDescription, start: dict[str, dict[str, Any]]) -> None:
    """One warning when the targets of one system parameter were given different values
    (e.g. controller.J and estimator.J, the one nominal inertia, set apart)."""
    for sp in desc.system_parameters:
        for param, targets in sp.targets.items():
            seen = {t: start.get(t.partition(".")[0], {}).get(t.partition(".")[2]) for t in targets}
            if len({v for v in seen.values() if v is not None}) > 1:
                logging.getLogger("cosim").warning(
                    "%s are one parameter of the system (%s.%s) but differ; set %s.%s to change them together",
                    ", ".join(f"{t} = {v:g}" for t, v in seen.items()), sp.name, param, sp.name, param)


def run_system(path: str | Path, options: RunOptions | None = None, **changes: Any):
    """Run a system file with the fmpy-based master; returns (result, info).

    ``options`` (:class:`RunOptions`), or its fields as keywords (they change the
    record given, or the defaults). Everything is checked before anything starts
    (:func:`check_run`). With an output, the run's set is published when the run ends:
    completed; or stopped by a signal or failed after it recorded something, then
    marked so in its meta.json (status interrupted or failed, the rows recorded so
    far kept); with nothing recorded, the previous output is left untouched.
    """
    opts = dataclasses.replace(options or RunOptions(), **changes)
    plan = check_run(path, opts)
    with OutputFile(opts.out) if opts.out is not None else contextlib.nullcontext() as outset:
        result, info, failure = _execute(path, opts, plan, outset)
        if outset is not None:
            _publish(outset, opts, result, info)
    if failure is not None:
        raise failure
    return result, info


def _execute(path, opts: RunOptions, plan: RunPlan, outset: OutputFile | None):
    """Load, initialize and run; returns (result, info, the failure to raise or None).
    Stopped while loading or initializing (nothing recorded) propagates."""
    csv = outset.partial() if outset is not None and not opts.mat else None
    failure, result = None, None
    with open_system(path, opts.backend, opts.parameter_sets, opts.overrides, opts.replace) as system:
        master = Master(system.components, system.connections, plan.step, opts.algorithm, max_steps=opts.max_steps)
        pacer = None
        if opts.realtime is not None:
            from .realtime import Pacer
            pacer = Pacer(opts.realtime, plan.step)
        with (opts.session(system, plan.step) if opts.session else contextlib.nullcontext({})) as extra:
            master.initialize(plan.start, plan.stop, system.start_values)  # bad input: nothing written
            info = _run_info(path, opts, plan, system)
            t0 = time.time()
            try:
                result, stats = master.run(plan.start, plan.stop, opts.record, csv_path=csv, progress=opts.progress,
                                           pacer=pacer, keep=opts.keep or opts.mat, sink=opts.sink, tap=opts.tap)
            except CosimError as exc:  # what was recorded travels with it
                failure, stats, result = exc, exc.stats, exc.result
                info.update({"status": "failed", "error": getattr(stats, "error", None) or str(exc),
                             "wall_time_s": time.time() - t0})
        if extra:
            info["hardware"] = extra
    if failure is None:
        info.update({"status": "interrupted" if stats.interrupted else "completed", "steps": stats.steps,
                     "signal": signal.Signals(stats.signal).name if stats.signal else None,
                     "stop_reached": stats.time if stats.time is not None else plan.start + stats.steps * plan.step,
                     "wall_time_s": stats.wall_time, "realtime": stats.realtime})
    info["rows"] = stats.rows if stats is not None else 0
    return result, info, failure


def _publish(outset: OutputFile, opts: RunOptions, result, info: dict) -> None:
    """The run's set in place, marked with its status; nothing recorded: none at all."""
    if not info.get("rows"):
        return  # the previous output stays as it was
    if opts.mat:
        try:
            write_mat(outset.partial(), result)  # all of it, or what was recorded up to the failure
        except OSError as exc:
            raise OutputError(f"cannot write {opts.out}: {exc.strerror or exc}; the previous {opts.out} (if any) is "
                              "untouched") from None
    if info.get("hardware"):
        path = outset.partial("timing.json")
        try:
            path.write_text(_json(info["hardware"]))
        except OSError as exc:
            raise OutputError(f"cannot write {outset.final('timing.json')}: {exc.strerror or exc}") from None
    outset.publish(info["status"], **{k: v for k, v in info.items() if k != "status"})
    info["files"] = {"data": str(opts.out), "meta": str(meta_path(opts.out))}
    if info.get("hardware"):
        info["files"]["timing"] = str(outset.final("timing.json"))


def _json(data: dict) -> str:
    import json

    return json.dumps(data, indent=2, default=str)


def _span(desc: SystemDescription, stop_time, step) -> tuple[float, float]:
    stop = stop_time if stop_time is not None else (desc.stop_time if desc.stop_time is not None else 1.0)
    h = step if step is not None else (desc.step if desc.step is not None else 1e-3)
    if not (isinstance(stop, (int, float)) and math.isfinite(stop) and stop > desc.start_time):
        raise UsageError(f"stop time {stop} must be a finite number after the start time {desc.start_time}")
    return stop, h


def _run_info(path, opts: RunOptions, plan: RunPlan, system: LoadedSystem) -> dict[str, Any]:
    return {
        "system": str(path), "backend": opts.backend, "algorithm": opts.algorithm, "step": plan.step,
        "start_time": plan.start, "stop_time": plan.stop, "parameter_sets": list(opts.parameter_sets),
        "parameters": system.start_values, "fmu_sha256": system.fmu_hashes,
        "versions": _versions(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def write_mat(path: str | Path, result) -> None:
    """A MATLAB file: ``time`` and one struct per component (``plant.q`` -> ``plant.q``)."""
    from scipy.io import savemat

    data: dict[str, Any] = {"time": result["time"]}
    for name in result.dtype.names[1:]:
        comp, var = name.split(".", 1)
        data.setdefault(comp, {})[var] = result[name]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:  # a file object: savemat adds no .mat to a .mat.partial name
        savemat(f, data, do_compression=True)


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for pkg in ("ballscrew-cosim", "fmpy", "pythonfmu", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out
