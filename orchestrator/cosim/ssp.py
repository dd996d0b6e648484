"""SSP 1.0 system files: write and read with lxml.

What the readers we target need (checked against their sources): libcosim reads
component-level ``ParameterBindings`` (an .ssv file per binding, names relative to the
component, the path relative to the .ssd's folder), connectors with a type child
(``ssc:Real``), and the fixed step from an OSP annotation on ``DefaultExperiment``;
fmpy.ssp reads connectors and connections and takes parameters as a separate set.

A component may carry several named parameter sets (variants): the first is the
default, the others are selected by name (``cosim run --parameter-set S2``; libcosim's
``parameterSetName``). The shipped system carries S1-S4 on the plant, R1-R3 on the
trajectory and the modes on the controller.

The system itself may carry parameters (:class:`SystemParameters`): a system-level
``ParameterBinding`` whose ``ParameterMapping`` maps each of its values to the
hierarchical names of component parameters (SSP 1.0: ``controller.J``), so that one
value sets several (the shipped system's ``nominal`` set: the nominal model the
controller and the estimator share). They apply after the components' default sets and
before the selected ones; ``--set nominal.J=0.3`` sets every target. libcosim and
fmpy.ssp read the file and ignore them (their components' default sets hold the same
values).
"""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lxml import etree

from .errors import UsageError

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
}
FMU_TYPE = "application/x-fmu-sharedlibrary"
OSP_ANNOTATION = "com.opensimulationplatform"


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


@dataclass
class Connector:
    name: str
    kind: str  # input | output | parameter
    type: str = "Real"


@dataclass
class ParameterSet:
    name: str
    values: dict[str, Any]  # variable -> value (relative to the component)
    source: str | None = None  # the .ssv path inside the SSP, if any
    types: dict[str, str] = field(default_factory=dict)  # variable -> Real | Integer (default: Real)


@dataclass
class ComponentDescription:
    name: str
    source: str
    connectors: list[Connector] = field(default_factory=list)
    parameter_sets: list[ParameterSet] = field(default_factory=list)


@dataclass
class SystemParameters:
    """Parameters of the system, each bound to one or more component parameters."""

    name: str                           # also the prefix of an override: NAME.PARAM=value
    values: dict[str, Any]              # PARAM -> value
    targets: dict[str, list[str]]       # PARAM -> ["component.variable", ...]
    source: str | None = None           # the .ssv inside the system
    mapping: str | None = None          # the .ssm inside the system
    types: dict[str, str] = field(default_factory=dict)

    def expand(self, values: dict[str, Any]) -> dict[str, Any]:
        """{"J": 0.3} -> {"controller.J": 0.3, "estimator.J": 0.3}; a UsageError for a name it lacks."""
        out: dict[str, Any] = {}
        for param, value in values.items():
            if param not in self.targets:
                raise UsageError(f"--set {self.name}.{param}: the system's {self.name} set has no {param}; "
                                 f"known: {', '.join(self.targets)}")
            out.update({target: value for target in self.targets[param]})
        return out


@dataclass
class SystemDescription:
    name: str
    components: list[ComponentDescription]
    connections: list[tuple[str, str, str, str]]
    start_time: float = 0.0
    stop_time: float | None = None
    step: float | None = None
    root: Path | None = None  # the folder the sources are relative to
    from_archive: bool = False  # an .ssp archive: every source must be inside it
    system_parameters: list[SystemParameters] = field(default_factory=list)

    def expand(self, values: dict[str, Any]) -> dict[str, Any]:
        """"comp.var" -> value with the system's own parameters ("nominal.J") put on their targets."""
        sets = {sp.name: sp for sp in self.system_parameters}
        out: dict[str, Any] = {}
        for full, value in values.items():
            head, _, param = full.partition(".")
            out.update(sets[head].expand({param: value}) if head in sets else {full: value})
        return out

    def parameter_set_names(self) -> list[str]:
        seen: list[str] = []
        for c in self.components:
            for s in c.parameter_sets:
                if s.name not in seen:
                    seen.append(s.name)
        return seen

    def start_values(self, selected: list[str] | None = None) -> dict[str, dict[str, Any]]:
        """Per component: the default (first) set, then each selected set it has, in order."""
        selected = selected or []
        unknown = [s for s in selected if s not in self.parameter_set_names()]
        if unknown:
            raise UsageError(f"no parameter set {unknown[0]!r} in {self.name!r}; "
                             f"available: {', '.join(self.parameter_set_names())}")
        out = {c.name: dict(c.parameter_sets[0].values) if c.parameter_sets else {} for c in self.components}
        for sp in self.system_parameters:
            for full, value in sp.expand(sp.values).items():
                comp, _, var = full.partition(".")
                out.setdefault(comp, {})[var] = value
        for c in self.components:
            for name in selected:
                for s in c.parameter_sets:
                    if s.name == name:
                        out[c.name].update(s.values)
        return out


# -- writing -------------------------------------------------------------------------

def ssv_document(name: str, values: dict[str, Any], types: dict[str, str] | None = None) -> bytes:
    """An SSV file; ``types`` gives Real or Integer per variable (else from the value's type)."""
    types = types or {}
    root = etree.Element(_q("ssv", "ParameterSet"), nsmap={"ssv": NS["ssv"], "ssc": NS["ssc"]},
                         version="1.0", name=name)
    params = etree.SubElement(root, _q("ssv", "Parameters"))
    for var, value in values.items():
        p = etree.SubElement(params, _q("ssv", "Parameter"), name=var)
        kind = types.get(var) or ("Integer" if isinstance(value, int) and not isinstance(value, bool) else "Real")
        etree.SubElement(p, _q("ssv", kind), value=repr(int(value)) if kind == "Integer" else repr(float(value)))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssm_document(targets: dict[str, list[str]]) -> bytes:
    """An SSM parameter mapping: each source parameter to each of its targets."""
    root = etree.Element(_q("ssm", "ParameterMapping"), nsmap={"ssm": NS["ssm"]}, version="1.0")
    for source, names in targets.items():
        for target in names:
            etree.SubElement(root, _q("ssm", "MappingEntry"), source=source, target=target)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssd_document(system: SystemDescription) -> bytes:
    root = etree.Element(_q("ssd", "SystemStructureDescription"),
                         nsmap={k: NS[k] for k in ("ssd", "ssc", "ssv", "osp")},
                         version="1.0", name=system.name)
    sys_el = etree.SubElement(root, _q("ssd", "System"), name=system.name)
    if system.system_parameters:
        pb = etree.SubElement(sys_el, _q("ssd", "ParameterBindings"))
        for sp in system.system_parameters:
            b = etree.SubElement(pb, _q("ssd", "ParameterBinding"), source=sp.source)
            etree.SubElement(b, _q("ssd", "ParameterMapping"), source=sp.mapping)
    elements = etree.SubElement(sys_el, _q("ssd", "Elements"))
    for comp in system.components:
        c = etree.SubElement(elements, _q("ssd", "Component"), name=comp.name, type=FMU_TYPE, source=comp.source)
        conns = etree.SubElement(c, _q("ssd", "Connectors"))
        for con in comp.connectors:
            k = etree.SubElement(conns, _q("ssd", "Connector"), name=con.name, kind=con.kind)
            etree.SubElement(k, _q("ssc", con.type))
        if comp.parameter_sets:
            pb = etree.SubElement(c, _q("ssd", "ParameterBindings"))
            for ps in comp.parameter_sets:
                etree.SubElement(pb, _q("ssd", "ParameterBinding"), source=ps.source)
    cons = etree.SubElement(sys_el, _q("ssd", "Connections"))
    for se, sc, ee, ec in system.connections:
        etree.SubElement(cons, _q("ssd", "Connection"), startElement=se, startConnector=sc,
                         endElement=ee, endConnector=ec)
    exp_attrs = {"startTime": repr(float(system.start_time))}
    if system.stop_time is not None:
        exp_attrs["stopTime"] = repr(float(system.stop_time))
    exp = etree.SubElement(root, _q("ssd", "DefaultExperiment"), **exp_attrs)
    if system.step is not None:
        ann = etree.SubElement(exp, _q("ssd", "Annotations"))
        a = etree.SubElement(ann, _q("ssc", "Annotation"), type=OSP_ANNOTATION)
        alg = etree.SubElement(a, _q("osp", "Algorithm"))
        etree.SubElement(alg, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(float(system.step)))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def write_ssp(path: str | Path, system: SystemDescription, files: dict[str, Path]) -> Path:
    """Write an .ssp archive: SystemStructure.ssd, the .ssv files, and ``files``
    (archive name -> local path, e.g. the FMUs under resources/)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".ssp.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd_document(system))
        for comp in system.components:
            for ps in comp.parameter_sets:
                z.writestr(ps.source, ssv_document(ps.name, ps.values, ps.types))
        for sp in system.system_parameters:
            z.writestr(sp.source, ssv_document(sp.name, sp.values, sp.types))
            z.writestr(sp.mapping, ssm_document(sp.targets))
        for arcname, local in files.items():
            z.write(local, arcname)
    tmp.replace(path)  # atomic: a half-written archive never has the final name
    return path


# -- reading -------------------------------------------------------------------------

#: what an archive may expand to before anything is extracted (a zip bomb is refused);
#: COSIM_MAX_EXTRACTED_BYTES and COSIM_MAX_EXTRACTED_FILES raise (or lower) the limits
MAX_EXTRACTED_BYTES = 2 * 1024**3
MAX_FILES = 20_000


def check_archive(path: Path, what: str) -> None:
    """Refuse an archive that would expand beyond the limits, or whose members leave it."""
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise UsageError(f"{path} is a damaged {what}: {exc}") from None
    total = sum(i.file_size for i in infos)
    max_bytes = int(os.environ.get("COSIM_MAX_EXTRACTED_BYTES", MAX_EXTRACTED_BYTES))
    max_files = int(os.environ.get("COSIM_MAX_EXTRACTED_FILES", MAX_FILES))
    if len(infos) > max_files or total > max_bytes:
        raise UsageError(f"{path}: the {what} would expand to {total / 1024**2:.4g} MiB in {len(infos)} files "
                         f"(limits {max_bytes / 1024**2:g} MiB, {max_files} files); not extracted. If it is "
                         "genuine, unzip it yourself and give the folder, or raise COSIM_MAX_EXTRACTED_BYTES")
    for i in infos:
        name = i.filename
        if name.startswith(("/", "\\")) or ".." in Path(name).parts or ":" in name.split("/")[0]:
            raise UsageError(f"{path}: the {what} holds {name!r}, a path outside the archive; not extracted")


class SSPArchive:
    """An .ssp archive, an SSP folder or a bare .ssd, opened for reading.

    Use as a context manager: an archive is extracted to a temporary folder that is
    removed on exit.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._tmp: str | None = None

    def __enter__(self) -> SystemDescription:
        p = self.path
        if not p.exists():
            raise UsageError(f"system file {p} does not exist; build it with 'cosim build' or check the path")
        if p.is_dir():
            ssd = p / "SystemStructure.ssd"
        elif p.suffix.lower() == ".ssd":
            ssd = p
        else:
            if not zipfile.is_zipfile(p):
                raise UsageError(f"{p} is not an SSP archive (not a zip file); give an .ssp, an SSP folder or an .ssd")
            check_archive(p, "SSP archive")
            self._tmp = tempfile.mkdtemp(prefix="cosim_ssp_")
            try:
                with zipfile.ZipFile(p) as z:
                    z.extractall(self._tmp)
            except (zipfile.BadZipFile, OSError) as exc:
                self.close()
                raise UsageError(f"{p} is a damaged SSP archive: {exc}") from None
            except BaseException:  # Ctrl-C or SIGTERM while extracting: leave nothing behind
                self.close()
                raise
            ssd = Path(self._tmp) / "SystemStructure.ssd"
        if not ssd.exists():
            self.close()
            raise UsageError(f"{p} has no SystemStructure.ssd")
        try:
            desc = read_ssd(ssd)
        except BaseException:
            self.close()
            raise
        desc.from_archive = self._tmp is not None
        return desc

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


def _parse(path: Path, what: str) -> etree._Element:
    try:
        return etree.parse(str(path)).getroot()
    except (etree.XMLSyntaxError, OSError) as exc:
        reason = " ".join(str(exc).split())  # lxml's messages can hold a newline: one line
        raise UsageError(f"{path} is not a valid {what}: {reason}") from None


def read_ssv(path: Path) -> ParameterSet:
    root = _parse(path, "SSV parameter file")
    if root.tag != _q("ssv", "ParameterSet"):
        raise UsageError(f"{path} is not an SSV parameter set (root element {etree.QName(root).localname})")
    ps = _parameter_set(root, str(path))
    ps.name = root.get("name") or path.stem
    return ps


def _parameter_set(element, where: str) -> ParameterSet:
    """An ssv:ParameterSet element (a file's root or inline in an .ssd)."""
    values: dict[str, Any] = {}
    for p in element.iterfind("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        typed = next(iter(p), None)
        if name is None or typed is None or typed.get("value") is None:
            raise UsageError(f"{where}: a parameter has no name or no typed value")
        kind = etree.QName(typed).localname
        raw = typed.get("value")
        try:
            values[name] = {"Real": float, "Integer": int, "Boolean": lambda s: s in ("true", "1")}.get(kind, str)(raw)
        except ValueError:
            raise UsageError(f"{where}: parameter {name} has value {raw!r}, not a {kind}") from None
    return ParameterSet(element.get("name") or "inline", values)


def _float(el, attr: str, default=None):
    v = el.get(attr) if el is not None else None
    if v is None:
        return default
    try:
        return float(v)
    except ValueError:
        raise UsageError(f"{attr}={v!r} is not a number in the system file") from None


def _mapping(binding, base: Path, where: str) -> dict[str, list[str]] | None:
    """A binding's ParameterMapping (a .ssm file or inline) as source -> targets, or None."""
    m = binding.find("ssd:ParameterMapping", NS)
    if m is None:
        return None
    if m.get("source") is not None:
        path = base / m.get("source")
        if not path.exists():
            raise UsageError(f"{where} maps its parameters with {m.get('source')}, which is not in the system")
        m = _parse(path, "SSM parameter mapping")
    else:
        m = m.find("ssm:ParameterMapping", NS)
    targets: dict[str, list[str]] = {}
    for entry in m.iterfind("ssm:MappingEntry", NS) if m is not None else ():
        targets.setdefault(entry.get("source"), []).append(entry.get("target"))
    return targets


def _system_parameters(system, base: Path, ssd: Path, names: set[str]) -> list[SystemParameters]:
    """The system-level parameter bindings (values on component parameters' hierarchical names)."""
    out = []
    for b in system.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        src = b.get("source")
        if src is not None:
            if not (base / src).exists():
                raise UsageError(f"{ssd}: the system binds {src}, which is not in the system")
            ps = read_ssv(base / src)
        else:
            inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
            if inline is None:
                continue
            ps = _parameter_set(inline, f"{ssd}: the system")
        mapped = _mapping(b, base, f"{ssd}: the system's binding {src or 'inline'}") or {k: [k] for k in ps.values}
        targets = {}  # as SSP says, a name that matches no component's variable is ignored
        for param in ps.values:
            found = [t for t in mapped.get(param, []) if t.partition(".")[0] in names and t.partition(".")[2]]
            if found:
                targets[param] = found
        out.append(SystemParameters(ps.name, {k: ps.values[k] for k in targets}, targets, src, None))
    return out


def read_ssd(ssd: Path) -> SystemDescription:
    root = _parse(ssd, "SSP system description")
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise UsageError(f"{ssd} is not an SSP system description (root element {etree.QName(root).localname})")
    system = root.find("ssd:System", NS)
    if system is None:
        raise UsageError(f"{ssd} has no ssd:System element")
    base = ssd.parent
    components = []
    for c in system.iterfind("ssd:Elements/ssd:Component", NS):
        name, source = c.get("name"), c.get("source")
        if not name or not source:
            raise UsageError(f"{ssd}: a component has no name or no source")
        comp = ComponentDescription(name, source)
        for k in c.iterfind("ssd:Connectors/ssd:Connector", NS):
            typed = next(iter(k), None)
            comp.connectors.append(Connector(k.get("name"), k.get("kind"),
                                             etree.QName(typed).localname if typed is not None else "Real"))
        for b in c.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            src = b.get("source")
            if src is not None:
                ssv = base / src
                if not ssv.exists():
                    raise UsageError(f"{ssd}: component {name} binds {src}, which is not in the system")
                ps = read_ssv(ssv)
                ps.source = src
            else:
                inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
                if inline is None:
                    continue
                ps = _parameter_set(inline, f"{ssd}: component {name}")
            comp.parameter_sets.append(ps)
        components.append(comp)
    names = {c.name for c in components}
    connections = []
    for k in system.iterfind("ssd:Connections/ssd:Connection", NS):
        ends = (k.get("startElement"), k.get("startConnector"), k.get("endElement"), k.get("endConnector"))
        if None in ends:
            raise UsageError(f"{ssd}: a connection lacks startElement/startConnector/endElement/endConnector")
        for e in (ends[0], ends[2]):
            if e not in names:
                raise UsageError(f"{ssd}: connection {ends[0]}.{ends[1]} -> {ends[2]}.{ends[3]} names "
                                 f"no component {e!r}")
        connections.append(ends)
    system_parameters = _system_parameters(system, base, ssd, names)
    exp = root.find("ssd:DefaultExperiment", NS)
    step_el = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", NS)
    return SystemDescription(
        name=root.get("name") or system.get("name") or ssd.stem,
        components=components,
        connections=connections,
        system_parameters=system_parameters,
        start_time=_float(exp, "startTime", 0.0),
        stop_time=_float(exp, "stopTime"),
        step=_float(step_el, "baseStepSize"),
        root=base,
    )
