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
from typing import Any, BinaryIO

from lxml import etree

from . import signals
from .errors import OutputError, UsageError
from .inputs import archive_limits, check_input_file, read_input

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
    tmp = path.with_name(path.name + ".partial")  # beside it: never outside the folder it goes to
    try:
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
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        tmp.replace(path)  # atomic: a half-written archive never has the final name
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# -- reading -------------------------------------------------------------------------

def check_archive(path: Path | BinaryIO, what: str, where: str | None = None) -> None:
    """Refuse an archive that would expand beyond the limits (inputs.archive_limits), or
    whose members leave it; ``path`` is a file or a file object (an FMU inside an .ssp)."""
    where = where or str(path)
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise UsageError(f"{where} is a damaged {what}: {exc}") from None
    total = sum(i.file_size for i in infos)
    max_bytes, max_files = archive_limits()
    if len(infos) > max_files or total > max_bytes:
        raise UsageError(f"{where}: the {what} would expand to {total / 1024**2:.4g} MiB in {len(infos)} files "
                         f"(limits {max_bytes / 1024**2:g} MiB, {max_files} files); not extracted. If it is "
                         "genuine, unzip it yourself and give the folder, or raise COSIM_MAX_EXTRACTED_BYTES")
    for i in infos:
        name = i.filename
        if name.startswith(("/", "\\")) or ".." in Path(name).parts or ":" in name.split("/")[0]:
            raise UsageError(f"{where}: the {what} holds {name!r}, a path outside the archive; not extracted")


class SystemFiles:
    """Where a system description and the files it names are read from: a folder on
    disk, or an .ssp archive read in place (nothing extracted). Names are relative to
    the .ssd's folder; every file is a regular file within its kind's limit."""

    def __init__(self, where: str, folder: Path | None = None, archive: zipfile.ZipFile | None = None):
        self.where, self.folder, self.archive = where, folder, archive

    @classmethod
    def open(cls, path: str | Path) -> tuple["SystemFiles", str]:
        """The files of a system path (.ssp, SSP folder or .ssd) and the .ssd's name in them."""
        p = Path(path)
        if not p.exists():
            raise UsageError(f"system file {p} does not exist; build it with 'cosim build' or check the path")
        if p.is_dir():
            if not (p / "SystemStructure.ssd").exists():
                raise UsageError(f"{p} has no SystemStructure.ssd")
            return cls(str(p), folder=p), "SystemStructure.ssd"
        if p.suffix.lower() == ".ssd":
            check_input_file(p, "system description")
            return cls(str(p.parent), folder=p.parent), p.name
        check_input_file(p, "system file", "archive")
        if not zipfile.is_zipfile(p):
            raise UsageError(f"{p} is not an SSP archive (not a zip file); give an .ssp, an SSP folder or an .ssd")
        check_archive(p, "SSP archive")
        try:
            files = cls(str(p), archive=zipfile.ZipFile(p))
        except (zipfile.BadZipFile, OSError) as exc:
            raise UsageError(f"{p} is a damaged SSP archive: {exc}") from None
        if not files.exists("SystemStructure.ssd"):
            files.close()
            raise UsageError(f"{p} has no SystemStructure.ssd")
        return files, "SystemStructure.ssd"

    def close(self) -> None:
        if self.archive is not None:
            self.archive.close()

    def path_of(self, name: str) -> str:
        return f"{self.where}/{name}" if self.archive is not None else str(self.folder / name)

    def exists(self, name: str) -> bool:
        if self.archive is not None:
            return _member(self.archive, name) is not None
        return (self.folder / name).exists()

    def read(self, name: str, what: str, kind: str = "document") -> bytes:
        if self.archive is None:
            return read_input(self.folder / name, what, kind)
        info = _member(self.archive, name)
        if info is None:
            raise UsageError(f"{what} {name} is missing from {self.where}")
        try:
            return self.archive.read(info)
        except (zipfile.BadZipFile, OSError, EOFError, RuntimeError) as exc:  # RuntimeError: encrypted
            raise UsageError(f"{self.where} is a damaged SSP archive ({name}: {exc})") from None


def _member(archive: zipfile.ZipFile, name: str) -> zipfile.ZipInfo | None:
    clean = Path(name).as_posix()
    while clean.startswith("./"):
        clean = clean[2:]
    try:
        return archive.getinfo(clean)
    except KeyError:
        return None


def describe_system(path: str | Path) -> SystemDescription:
    """The system's description read in place (an archive is not extracted)."""
    files, ssd = SystemFiles.open(path)
    try:
        desc = parse_ssd(files, ssd)
    finally:
        files.close()
    desc.from_archive = files.archive is not None
    return desc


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
        files, ssd = SystemFiles.open(p)  # checked: exists, regular, bounded, not a bomb
        archive = files.archive is not None
        files.close()
        if not archive:
            return parse_ssd(SystemFiles(files.where, folder=files.folder), ssd)
        try:
            with signals.deferred():  # the folder and its name together: a signal waits until close() can find it
                self._tmp = tempfile.mkdtemp(prefix="cosim_ssp_")
            with zipfile.ZipFile(p) as z:
                z.extractall(self._tmp)
            if not (Path(self._tmp) / ssd).exists():
                raise UsageError(f"{p} has no SystemStructure.ssd")
            desc = parse_ssd(SystemFiles(str(p), folder=Path(self._tmp)), ssd)
        except (zipfile.BadZipFile, EOFError) as exc:
            self.close()
            raise UsageError(f"{p} is a damaged SSP archive: {exc}") from None
        except OSError as exc:
            self.close()
            raise OutputError(f"cannot extract {p} into {tempfile.gettempdir()}: {exc.strerror or exc}; free some "
                              "space there or point TMPDIR at a folder with room") from None
        except BaseException:  # bad input, Ctrl-C or SIGTERM while extracting: leave nothing behind
            self.close()
            raise
        desc.from_archive = True
        return desc

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._tmp is not None:
            with signals.deferred():  # a signal waits until the folder is gone (the soak found one left)
                shutil.rmtree(self._tmp, ignore_errors=True)
                self._tmp = None


_PARSER = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False)


def _parse(data: bytes, where: str, what: str) -> etree._Element:
    try:
        return etree.fromstring(data, _PARSER)
    except etree.XMLSyntaxError as exc:
        reason = " ".join(str(exc).split())  # lxml's messages can hold a newline: one line
        raise UsageError(f"{where} is not a valid {what}: {reason}") from None


def read_ssv(path: Path) -> ParameterSet:
    path = Path(path)
    return _ssv(read_input(path, "SSV parameter file"), str(path), path.stem)


def _ssv(data: bytes, where: str, stem: str) -> ParameterSet:
    root = _parse(data, where, "SSV parameter file")
    if root.tag != _q("ssv", "ParameterSet"):
        raise UsageError(f"{where} is not an SSV parameter set (root element {etree.QName(root).localname})")
    ps = _parameter_set(root, where)
    ps.name = root.get("name") or stem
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


def _mapping(binding, files: SystemFiles, where: str) -> dict[str, list[str]] | None:
    """A binding's ParameterMapping (a .ssm file or inline) as source -> targets, or None."""
    m = binding.find("ssd:ParameterMapping", NS)
    if m is None:
        return None
    if m.get("source") is not None:
        src = m.get("source")
        if not files.exists(src):
            raise UsageError(f"{where} maps its parameters with {src}, which is not in the system")
        m = _parse(files.read(src, "SSM parameter mapping"), files.path_of(src), "SSM parameter mapping")
    else:
        m = m.find("ssm:ParameterMapping", NS)
    targets: dict[str, list[str]] = {}
    for entry in m.iterfind("ssm:MappingEntry", NS) if m is not None else ():
        targets.setdefault(entry.get("source"), []).append(entry.get("target"))
    return targets


def _system_parameters(system, files: SystemFiles, where: str, names: set[str]) -> list[SystemParameters]:
    """The system-level parameter bindings (values on component parameters' hierarchical names)."""
    out = []
    for b in system.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        src = b.get("source")
        if src is not None:
            if not files.exists(src):
                raise UsageError(f"{where}: the system binds {src}, which is not in the system")
            ps = _ssv(files.read(src, "SSV parameter file"), files.path_of(src), Path(src).stem)
        else:
            inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
            if inline is None:
                continue
            ps = _parameter_set(inline, f"{where}: the system")
        mapped = _mapping(b, files, f"{where}: the system's binding {src or 'inline'}") or {k: [k] for k in ps.values}
        targets = {}  # as SSP says, a name that matches no component's variable is ignored
        for param in ps.values:
            found = [t for t in mapped.get(param, []) if t.partition(".")[0] in names and t.partition(".")[2]]
            if found:
                targets[param] = found
        out.append(SystemParameters(ps.name, {k: ps.values[k] for k in targets}, targets, src, None))
    return out


def read_ssd(ssd: Path) -> SystemDescription:
    """An .ssd file on disk; the .ssv files it binds are read from its folder."""
    ssd = Path(ssd)
    return parse_ssd(SystemFiles(str(ssd.parent), folder=ssd.parent), ssd.name)


def parse_ssd(files: SystemFiles, ssd_name: str) -> SystemDescription:
    """The system description ``ssd_name`` of ``files`` (with the .ssv files it binds)."""
    where = files.path_of(ssd_name)
    root = _parse(files.read(ssd_name, "system description"), where, "SSP system description")
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise UsageError(f"{where} is not an SSP system description (root element {etree.QName(root).localname})")
    system = root.find("ssd:System", NS)
    if system is None:
        raise UsageError(f"{where} has no ssd:System element")
    components = [_component(c, files, where) for c in system.iterfind("ssd:Elements/ssd:Component", NS)]
    names = {c.name for c in components}
    connections = _connections(system, names, where)
    system_parameters = _system_parameters(system, files, where, names)
    exp = root.find("ssd:DefaultExperiment", NS)
    step_el = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", NS)
    return SystemDescription(
        name=root.get("name") or system.get("name") or Path(ssd_name).stem,
        components=components,
        connections=connections,
        system_parameters=system_parameters,
        start_time=_float(exp, "startTime", 0.0),
        stop_time=_float(exp, "stopTime"),
        step=_float(step_el, "baseStepSize"),
        root=files.folder,
    )


def _component(c, files: SystemFiles, where: str) -> ComponentDescription:
    name, source = c.get("name"), c.get("source")
    if not name or not source:
        raise UsageError(f"{where}: a component has no name or no source")
    comp = ComponentDescription(name, source)
    for k in c.iterfind("ssd:Connectors/ssd:Connector", NS):
        typed = next(iter(k), None)
        comp.connectors.append(Connector(k.get("name"), k.get("kind"),
                                         etree.QName(typed).localname if typed is not None else "Real"))
    for b in c.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        src = b.get("source")
        if src is not None:
            if not files.exists(src):
                raise UsageError(f"{where}: component {name} binds {src}, which is not in the system")
            ps = _ssv(files.read(src, "SSV parameter file"), files.path_of(src), Path(src).stem)
            ps.source = src
        else:
            inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
            if inline is None:
                continue
            ps = _parameter_set(inline, f"{where}: component {name}")
        comp.parameter_sets.append(ps)
    return comp


def _connections(system, names: set[str], where: str) -> list[tuple[str, str, str, str]]:
    connections = []
    for k in system.iterfind("ssd:Connections/ssd:Connection", NS):
        ends = (k.get("startElement"), k.get("startConnector"), k.get("endElement"), k.get("endConnector"))
        if None in ends:
            raise UsageError(f"{where}: a connection lacks startElement/startConnector/endElement/endConnector")
        for e in (ends[0], ends[2]):
            if e not in names:
                raise UsageError(f"{where}: connection {ends[0]}.{ends[1]} -> {ends[2]}.{ends[3]} names "
                                 f"no component {e!r}")
        connections.append(ends)
    return connections
