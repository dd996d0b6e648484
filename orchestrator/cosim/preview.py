"""A system seen before anything starts: read in place, nothing extracted, nothing loaded.

:func:`preview` reads a system file (an .ssp archive in place, an SSP folder or a bare
.ssd) and the model description of every component (from inside the archive), and
gives :class:`PreviewComponent` s: the variables, types, causalities, output
dependencies and declared ranges of each component, which the master's own planning
accepts (connections, algebraic loops, recorded names) but which cannot run. Checking a
run on them (:func:`orchestrator.cosim.system.check_run`) finds every bad name, value,
step and span before a temporary folder, a worker or an output exists.

For the components whose model is one of this project's (:data:`fmus.models.MODELS`),
:func:`check_models` also builds the model's params record from the start values, so
the ranges and relations declared with ``param(...)`` (and a step too long for the
model's sub-steps) are checked where they are declared.
"""
from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Mapping, Sequence

from fmus.models import MODELS
from fmus.models.errors import ModelError

from .components import Component, VariableInfo
from .errors import CosimError, UsageError
from .ssp import SystemDescription, SystemFiles, check_archive, parse_ssd

__all__ = ["PreviewComponent", "SystemPreview", "preview", "check_models"]


class PreviewComponent(Component):
    """A component's declared variables, without the component: the master can plan on
    it (refs are the names), but it cannot be initialized or stepped."""

    def __init__(self, name: str, variables: dict[str, VariableInfo], identifier: str, fmi_version: str):
        self.name = name
        self.variables = variables
        self.identifier = identifier
        self.fmi_version = fmi_version

    def refs(self, names: Sequence[str]) -> tuple[str, ...]:
        self.check_names(names)
        return tuple(names)

    def _cannot(self, *args) -> Any:
        raise CosimError(f"component {self.name!r} is a preview of the system file; load it to run it")

    set_start_values = initialize = get = set = do_step = _cannot


@dataclass
class SystemPreview:
    path: str
    description: SystemDescription
    components: list[Component]
    identifiers: dict[str, str]  # component -> model identifier


def preview(path: str | Path, backend: str = "fmu",
            replace: Mapping[str, Callable[[str], Component]] | None = None) -> SystemPreview:
    """The system at ``path`` with a preview of each component (``replace``: made by its
    factory instead, and never initialized here)."""
    if backend not in ("fmu", "inprocess"):
        raise UsageError(f"unknown backend {backend!r}; use fmu or inprocess")
    replace = replace or {}
    files, ssd = SystemFiles.open(path)
    try:
        desc = parse_ssd(files, ssd)
        unknown = [name for name in replace if name not in {c.name for c in desc.components}]
        if unknown:
            raise UsageError(f"the system {path} has no component {unknown[0]!r} to replace")
        comps: list[Component] = []
        identifiers = {}
        for c in desc.components:
            if c.name in replace:
                comps.append(replace[c.name](c.name))
                continue
            comp = _preview_component(files, c.name, c.source, backend)
            comps.append(comp)
            identifiers[c.name] = comp.identifier
    finally:
        files.close()
    desc.from_archive = files.archive is not None
    return SystemPreview(str(path), desc, comps, identifiers)


def _preview_component(files: SystemFiles, name: str, source: str, backend: str) -> PreviewComponent:
    from fmpy import platform, platform_tuple, read_model_description

    from .fmu import check_guid, variables_of

    label = PurePosixPath(source).name
    if files.archive is not None and (PurePosixPath(source).is_absolute() or ".." in PurePosixPath(source).parts):
        raise UsageError(f"component {name}: its source {source} points outside the system {files.where}; "
                         "sources must be inside it")
    if not files.exists(source):
        raise UsageError(f"component {name}: {source} is missing from {files.where}")
    data = files.read(source, f"component {name}'s FMU", "archive")
    where = files.path_of(source)
    check_archive(io.BytesIO(data), "FMU", where)
    try:
        md = read_model_description(io.BytesIO(data), validate=False)
    except Exception as exc:  # fmpy raises plain Exception (or lxml's) for a broken description
        raise UsageError(f"{name}: {where} is not a readable FMU: {' '.join(str(exc).split())}") from None
    if md.coSimulation is None:
        raise UsageError(f"{name}: {where} is not a co-simulation FMU")
    identifier = md.coSimulation.modelIdentifier
    if backend == "fmu":
        binary = (f"binaries/{platform}/{identifier}.so" if md.fmiVersion.startswith("2")
                  else f"binaries/{platform_tuple}/{identifier}.so")
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            if binary not in z.namelist():
                raise UsageError(f"{name}: {label} cannot be loaded here: it has no {binary} (an FMU built for "
                                 "another platform, or damaged); rebuild it with 'cosim build --force'")
        check_guid(io.BytesIO(data), md, name, label=label)
    return PreviewComponent(name, variables_of(md), identifier, md.fmiVersion)


def check_models(system: SystemPreview, start_values: Mapping[str, Mapping[str, Any]], step: float) -> None:
    """Our own models' params records from the start values: every range and relation
    declared with ``param(...)``, and the step against the model's sub-step limit."""
    for comp in system.components:
        if not isinstance(comp, PreviewComponent) or comp.identifier not in MODELS:
            continue
        record = MODELS[comp.identifier].Params
        flat = record.flat_params()
        values = {k: v for k, v in start_values.get(comp.name, {}).items() if k in flat}
        try:
            record.from_flat(values).check_step(step)
        except ModelError as exc:
            raise UsageError(f"{comp.name}: {exc}") from None

