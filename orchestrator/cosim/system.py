"""Loading and running a system file: what ``cosim run`` does, as functions.

:func:`open_system` loads an SSP system (archive, folder or .ssd) into components (FMUs
or the same models in process) with their start values; :func:`run_system` runs it with
the master and returns the recorded structured array (time first) and a dict of the
run's metadata (also written beside a CSV output as ``<name>.meta.json``). Examples are
in :mod:`orchestrator.api`.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import platform
import signal
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from . import signals
from .components import Component, ModelComponent
from .errors import UsageError
from .master import DEFAULT_MAX_STEPS, Connection, Master
from .outputs import OutputLock, check_writable, partial_path
from .ssp import SSPArchive, SystemDescription, check_archive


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
        if not path.is_file():
            raise UsageError(f"--set-file {text}: {path} does not exist")
        for var, value in read_ssv(path).values.items():
            out[f"{comp}.{var}"] = value
    return out


def exit_status(info: dict) -> int:
    """The command's exit status for a run's info: 0 completed, 130 stopped by SIGINT
    (Ctrl-C), 143 by SIGTERM."""
    if info["status"] != "interrupted":
        return 0
    return 143 if info.get("signal") == "SIGTERM" else 130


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


@contextlib.contextmanager
def open_system(path: str | Path, backend: str = "fmu", parameter_sets: Sequence[str] = (),
                overrides: dict[str, float] | None = None,
                replace: dict[str, Callable[[str], Component]] | None = None) -> Iterator[LoadedSystem]:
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
            root = desc.root.resolve()
            for c in desc.components:
                signals.check()  # a safe point between two components (never inside an FMU call)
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
                    comps.append(replace[c.name](c.name))
                elif backend == "inprocess":
                    comps.append(ModelComponent(c.name, _model_identifier(fmu)))
                else:
                    from .fmu import FMUComponent
                    comps.append(FMUComponent(c.name, fmu))
            by_name = {c.name: c for c in comps}
            start = _start_values(desc, by_name, replace, parameter_sets, overrides)
            connections, dropped = [], []
            for ends in desc.connections:
                conn = Connection(*ends)
                missing = [f"{n}.{v}" for n, v in ((conn.src, conn.src_var), (conn.dst, conn.dst_var))
                           if n in replace and v not in by_name[n].variables]
                (dropped if missing else connections).append(conn)
            signals.check()
            yield LoadedSystem(desc, comps, connections, start, hashes, dropped)
        finally:
            for comp in comps:
                with contextlib.suppress(Exception):
                    comp.close()


def _start_values(desc, by_name, replace, parameter_sets, overrides) -> dict[str, dict[str, Any]]:
    """The default sets, the selected sets, then the overrides; each checked against its variable."""
    start = desc.start_values(list(parameter_sets))
    for name in replace:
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
    return start


def run_system(path: str | Path, *, stop_time: float | None = None, step: float | None = None,
               algorithm: str = "gauss-seidel", parameter_sets: Sequence[str] = (),
               overrides: dict[str, float] | None = None, record: Sequence[str] | None = None,
               output: str | Path | None = None, realtime: float | None = None,
               backend: str = "fmu", progress=None, replace=None, session=None, keep: bool = True,
               max_steps: int = DEFAULT_MAX_STEPS, tap=None):
    """Run a system file with the fmpy-based master; returns (result, info).

    ``output``: a CSV (streamed to ``<output>.partial``, renamed to ``<output>`` when the
    run ends, however it ends) or a ``.mat``; ``<output>.meta.json`` beside it; one
    writer at a time (``<output>.lock``). ``keep=False`` with a CSV output: the rows go
    to the file only, so memory does not grow with the run (``result`` then holds the
    last rows; read the file for all).

    ``replace``: see :func:`open_system`. ``session(system, step)``: a context manager
    entered around initialization and stepping (the hardware adapter's real-time set-up
    and timing report); the dict it yields goes to ``info["hardware"]``. ``max_steps``:
    a longer run is refused before it starts, with its estimate. ``tap``: see
    :meth:`Master.run` (the live scope).
    """
    out = Path(output) if output is not None else None
    if out is not None:
        check_writable(out, "--output")
        if out.suffix.lower() not in (".csv", ".mat"):
            raise UsageError(f"--output {out}: the name must end in .csv or .mat")
    with OutputLock(out) if out is not None else contextlib.nullcontext():
        try:
            return _run(path, stop_time, step, algorithm, parameter_sets, overrides, record, out, realtime,
                        backend, progress, replace, session, keep, max_steps, tap)
        except signals.Stopped as exc:  # while loading or initializing: nothing recorded
            if out is not None:
                _write_json(out.with_suffix(".meta.json"), {"system": str(path), "status": "interrupted",
                                                            "signal": signal.Signals(exc.signum).name,
                                                            "steps": 0, "phase": "loading"})
            raise
        finally:
            if out is not None:
                _settle(out)


def _settle(out: Path) -> None:
    """This run's file under the final name: the partial one renamed, or none at all
    (a run that recorded no row leaves no file: a header alone is not a result, and
    fmpy's read_csv cannot read it)."""
    part = partial_path(out)
    if part.exists() and (out.suffix.lower() != ".csv" or _has_rows(part)):
        part.replace(out)
        return
    part.unlink(missing_ok=True)
    out.unlink(missing_ok=True)  # nor an older run's file beside this run's meta.json


def _has_rows(csv: Path) -> bool:
    with open(csv, "rb") as f:
        head = f.read(1 << 16)
    first = head.find(b"\n")
    return first >= 0 and len(head) > first + 1


def _run(path, stop_time, step, algorithm, parameter_sets, overrides, record, out, realtime, backend, progress,
         replace, session, keep, max_steps, tap=None):
    mat = out is not None and out.suffix.lower() == ".mat"
    with open_system(path, backend, parameter_sets, overrides, replace) as system:
        desc = system.description
        stop, h = _span(desc, stop_time, step)
        master = Master(system.components, system.connections, h, algorithm, max_steps=max_steps)
        master.step_count(desc.start_time, stop)  # before anything is initialized
        pacer = None
        if realtime is not None:
            from .realtime import Pacer
            pacer = Pacer(realtime, h)
        failure, result, stats = None, None, None
        with (session(system, h) if session else contextlib.nullcontext({})) as extra:
            master.initialize(desc.start_time, stop, system.start_values)  # bad input: nothing written
            signals.check()
            info = _run_info(path, backend, algorithm, h, desc.start_time, stop, parameter_sets, system)
            t0 = time.time()
            try:
                result, stats = master.run(desc.start_time, stop, record,
                                           csv_path=None if mat or out is None else partial_path(out),
                                           progress=progress, pacer=pacer, keep=keep or mat, tap=tap)
            except BaseException as exc:
                failure = exc
                stats = getattr(exc, "stats", None)
                info.update({"status": "failed", "error": getattr(stats, "error", None) or str(exc),
                             "wall_time_s": time.time() - t0})
                result = getattr(exc, "result", None)
        if extra:
            info["hardware"] = extra
        if mat and result is not None:
            write_mat(partial_path(out), result)  # all of it, or what was recorded up to the failure
        if failure is None:
            info.update({"status": "interrupted" if stats.interrupted else "completed", "steps": stats.steps,
                         "signal": signal.Signals(stats.signal).name if stats.signal else None,
                         "stop_reached": desc.start_time + stats.steps * h,
                         "wall_time_s": stats.wall_time, "realtime": stats.realtime})
        if out is not None:
            _write_json(out.with_suffix(".meta.json"), info)
        if failure is not None:
            raise failure
        return result, info


def _span(desc: SystemDescription, stop_time, step) -> tuple[float, float]:
    stop = stop_time if stop_time is not None else (desc.stop_time if desc.stop_time is not None else 1.0)
    h = step if step is not None else (desc.step if desc.step is not None else 1e-3)
    if not (isinstance(stop, (int, float)) and math.isfinite(stop) and stop > desc.start_time):
        raise UsageError(f"stop time {stop} must be a finite number after the start time {desc.start_time}")
    return stop, h


def _is_mat(output) -> bool:
    return output is not None and Path(output).suffix.lower() == ".mat"


def _run_info(path, backend, algorithm, h, start, stop, parameter_sets, system) -> dict[str, Any]:
    return {
        "system": str(path), "backend": backend, "algorithm": algorithm, "step": h,
        "start_time": start, "stop_time": stop, "parameter_sets": list(parameter_sets),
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


def _write_json(path: Path, data: dict) -> None:
    """Whole or not at all (temp + rename); a full disk is said in one line, not raised."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(data, indent=2, default=str))
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        logging.getLogger("cosim").error("cannot write %s: %s", path, exc.strerror or exc)
