"""Build one FMU per model of :data:`fmus.models.MODELS` into fmus/dist/.

    python -m fmus.build [--out DIR] [--force] [--standalone] [--fmi-version 2|3] [MODEL_IDENTIFIER ...]

Each ``<ModelIdentifier>.fmu`` carries everything it runs: the generic slave script
(fmus/slaves/model_slave.py for FMI 2.0, model_slave3.py for FMI 3.0, with its
constants filled in), the slave core (fmus/slaves/core.py) and a copy of fmus/models.

- **Default** (FMI 2.0, pythonfmu 0.7.0; or FMI 3.0 with ``--fmi-version 3``, pythonfmu3
  0.3.4): the FMU runs in the Python process that loads it, any CPython 3.11-3.13 with
  numpy; a host without Python needs LD_PRELOAD of libpython and PYTHONPATH.
- **Standalone** (``--standalone``): for hosts without Python (C, C++) on this
  machine, with no environment variables. The FMU's library gets the building CPython's
  libpython as a NEEDED library with its folder as run path (patchelf, from PyPI), and
  resources/build_info.json records that CPython and its environment's site-packages:
  the slave core makes libpython global and puts those site-packages on sys.path
  before anything imports (fmus/slaves/core.py). Such an FMU runs in that CPython's
  version only, and says so clearly in any other; only the linux64 binary is kept.

Isolation: every Python FMU in a process shares ``sys.modules``, so a module name
decides which code runs. The models package is bundled as ``ballscrew_models_<hash>``,
the slave core as ``ballscrew_slave_core_<hash>`` and the slave script as
``<ModelIdentifier>_slave_<hash>`` (``_slave3_`` for FMI 3.0), where ``<hash>``
digests fmus/models, fmus/slaves, this file and the FMI libraries' versions: FMUs built
from different sources never share a module, FMUs built from the same sources share
identical code. The slave also checks at instantiation that a module it finds already
loaded has the same content as its own copy, and fails loudly if not.

The modelDescription.xml the FMI library writes is then corrected with lxml: SI units
with their UnitDefinitions, exact start values, parameter ranges, variability tunable
for the tunable parameters (``param(..., tunable=True)``), honest capability flags and
the exact output dependencies from the models' declarations (``depends_on``); FMI 3.0
also gets its independent variable ``time``. A build is skipped when the FMU's
resources/build_info.json records the same hash and the same kind of build.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib
import json
import platform
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
import threading
import zipfile
from pathlib import Path
from typing import Iterable, Sequence

from . import native as _native

ROOT = Path(__file__).resolve().parent.parent
MODELS_DIR = ROOT / "fmus" / "models"
SLAVES_DIR = ROOT / "fmus" / "slaves"
NATIVE_DIR = ROOT / "fmus" / "native"  # our library's C sources (fmus/native/__init__.py)
#: where each FMI version keeps the library this machine loads
PLATFORM_DIRS = {2: "binaries/linux64/", 3: "binaries/x86_64-linux/"}
PYTHON_RUNTIME = "resources/python_runtime.txt"  # a standalone build's CPython, for our library
TEMPLATES = {2: "model_slave.py", 3: "model_slave3.py"}  # slave script per FMI version, in SLAVES_DIR
CORE = "core.py"  # the slave core, in SLAVES_DIR
FMI_VERSIONS = (2, 3)
#: CPython versions a default build runs in (pyproject.toml: requires-python)
PYTHON_VERSIONS = ("3.11", "3.12", "3.13")
DIST = ROOT / "fmus" / "dist"
BUILD_INFO = "resources/build_info.json"
MODEL_DESCRIPTION = "modelDescription.xml"
HASH_LENGTH = 12
INT32 = (-2**31, 2**31 - 1)

#: CoSimulation capability flags, as the slave behaves (docs/fmus.md)
CAPABILITIES = {
    "needsExecutionTool": "false",
    "canHandleVariableCommunicationStepSize": "true",
    "canInterpolateInputs": "false",
    "maxOutputDerivativeOrder": "0",
    "canRunAsynchronuously": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "true",
    "canGetAndSetFMUstate": "true",
    "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "false",
}
#: FMI 3.0 CoSimulation capability flags (the same behaviour; no event mode, no early return)
CAPABILITIES_3 = {
    "needsExecutionTool": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canGetAndSetFMUState": "true",
    "canSerializeFMUState": "true",
    "providesDirectionalDerivative": "false",
    "providesAdjointDerivatives": "false",
    "canHandleVariableCommunicationStepSize": "true",
    "maxOutputDerivativeOrder": "0",
    "providesIntermediateUpdate": "false",
    "mightReturnEarlyFromDoStep": "false",
    "canReturnEarlyAfterIntermediateUpdate": "false",
    "hasEventMode": "false",
}

# SI base-unit exponents (FMI 2.0 BaseUnit attributes) of the symbols the models use
_SYMBOLS: dict[str, dict[str, int]] = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "A": {"A": 1}, "K": {"K": 1},
    "mol": {"mol": 1}, "cd": {"cd": 1}, "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "W": {"kg": 1, "m": 2, "s": -3},
    "J": {"kg": 1, "m": 2, "s": -2},
    "Hz": {"s": -1},
}
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class BuildError(Exception):
    """The sources cannot be turned into a valid FMU; the message says what and where."""


# -- hashing and staging -------------------------------------------------------------
def _sources(models_dir: Path, slaves_dir: Path = SLAVES_DIR, native_dir: Path = NATIVE_DIR) -> list[tuple[str, Path]]:
    files = [(f"models/{p.relative_to(models_dir).as_posix()}", p) for p in models_dir.rglob("*.py")
             if "__pycache__" not in p.parts]
    files += [(f"slaves/{p.relative_to(slaves_dir).as_posix()}", p) for p in slaves_dir.rglob("*.py")
              if "__pycache__" not in p.parts]
    files += [(f"native/{p.name}", p) for p in native_dir.iterdir() if p.suffix in (".c", ".h", ".py")]
    files.append(("build.py", Path(__file__).resolve()))
    return sorted(files)


def _library_version(name: str) -> str:
    """The installed version of an FMI library (pythonfmu, pythonfmu3), or "none"."""
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "none"


def source_hash(models_dir: Path = MODELS_DIR, slaves_dir: Path = SLAVES_DIR, native_dir: Path = NATIVE_DIR) -> str:
    """Digest of everything an FMU's behaviour depends on (12 hex digits)."""
    libraries = f"pythonfmu {_library_version('pythonfmu')}\0pythonfmu3 {_library_version('pythonfmu3')}\0"
    h = hashlib.sha256(libraries.encode())
    for name, path in _sources(Path(models_dir), Path(slaves_dir), Path(native_dir)):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:HASH_LENGTH]


def _snapshot(models_dir: Path, into: Path) -> tuple[Path, Path, str]:
    """Copy the models and the slave template once, and hash the copy.

    The FMUs of one build are made from this copy, so the hash they carry is the hash of
    the code inside them even if the sources change while the build runs.
    """
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    models = shutil.copytree(models_dir, into / "models", ignore=ignore)
    slaves = shutil.copytree(SLAVES_DIR, into / "slaves", ignore=ignore)
    native = shutil.copytree(NATIVE_DIR, into / "native", ignore=ignore)
    return Path(models), Path(slaves), source_hash(models, slaves, native)


def _slave_script(template: Path, identifier: str, package: str, core: str, build_hash: str) -> str:
    text = template.read_text()
    for name, value in (("MODELS_PACKAGE", package), ("SLAVE_CORE", core), ("MODEL_IDENTIFIER", identifier),
                        ("BUILD_HASH", build_hash)):
        text, n = re.subn(rf"^{name} = .*$", f"{name} = {value!r}", text, count=1, flags=re.MULTILINE)
        if n != 1:
            raise BuildError(f"{SLAVES_DIR / template.name}: no line '{name} = ...' to fill in")
    return f'# Generated by fmus/build.py from fmus/slaves/{template.name} for {identifier}; do not edit.\n' + text


def _take_modules(names: Iterable[str]) -> dict:
    """Remove the modules (and submodules) of these names from sys.modules; returns them."""
    names = tuple(names)
    return {m: sys.modules.pop(m) for m in list(sys.modules)
            if m in names or m.startswith(tuple(n + "." for n in names))}


@contextlib.contextmanager
def _private_modules(names: Sequence[str]):
    """The build imports its own copies; modules of these names loaded before (e.g. by
    an FMU running in this process) are put aside meanwhile and restored after."""
    saved = _take_modules(names)
    try:
        yield
    finally:
        _take_modules(names)
        sys.modules.update(saved)


# -- units -----------------------------------------------------------------------------
def _unit_exponents(unit: str) -> dict[str, int]:
    """'N.m.s/rad2' -> {'kg': 1, 'm': 2, 's': -1, 'rad': -2}; '1' -> {}."""
    num, _, den = unit.partition("/")
    exps: dict[str, int] = {}
    for part, sign in ((num, 1), (den.strip("()"), -1)):
        for factor in filter(None, part.split(".")):
            if factor == "1":
                continue
            m = re.fullmatch(r"([A-Za-z]+)(-?\d+)?", factor)
            if m is None or m.group(1) not in _SYMBOLS:
                raise BuildError(f"unit {unit!r}: unknown factor {factor!r}; known: {', '.join(_SYMBOLS)}")
            power = sign * int(m.group(2) or 1)
            for base, e in _SYMBOLS[m.group(1)].items():
                exps[base] = exps.get(base, 0) + e * power
    return {b: exps[b] for b in _BASE_ORDER if exps.get(b)}


def _is_dimensionless(unit: str) -> bool:
    return unit in ("", "1")


# -- modelDescription ------------------------------------------------------------------
def default_experiment(model_class) -> dict[str, str]:
    """The benchmark's run (:mod:`fmus.models.paper`: STOP_TIME, STEP) as the FMU's
    DefaultExperiment, read from the models package the FMU bundles."""
    paper = importlib.import_module(f"{model_class.__module__.rpartition('.')[0]}.paper")
    return {"startTime": "0.0", "stopTime": repr(float(paper.STOP_TIME)), "stepSize": repr(float(paper.STEP))}


def _fix_model_description(xml: bytes, model_class, build_hash: str) -> bytes:
    """pythonfmu's modelDescription made exact and honest (lxml, no string templates)."""
    from lxml import etree

    root = etree.fromstring(xml, etree.XMLParser(remove_blank_text=True))
    variables = model_class.variables()
    names = [v.name for v in variables]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise BuildError(f"{model_class.identifier}: variable name(s) {', '.join(dup)} used twice "
                         "(e.g. a parameter and an input); FMI names must be unique")
    svs = root.find("ModelVariables").findall("ScalarVariable")
    if [sv.get("name") for sv in svs] != names:
        raise BuildError(f"{model_class.identifier}: the slave registered other variables than the model declares")
    root.set("description", model_class.description)
    root.set("generationTool", f"ballscrew-cosim fmus/build.py (source hash {build_hash}) with {root.get('generationTool')}")
    cs = root.find("CoSimulation")
    for k, v in CAPABILITIES.items():
        cs.set(k, v)
    units = _fix_variables(variables, [(sv[0], sv) for sv in svs], model_class.Params.flat_params())
    _write_units(root, cs, units)
    if root.find("DefaultExperiment") is None:
        anchor = root.find("LogCategories")
        if anchor is None:
            anchor = root.find("UnitDefinitions") if root.find("UnitDefinitions") is not None else cs
        anchor.addnext(etree.Element("DefaultExperiment", default_experiment(model_class)))
    _write_structure(root.find("ModelStructure"), model_class, variables)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _fix_variables(variables, elements, flat_params) -> list[str]:
    """Exact start values (pythonfmu rounds to 16 digits), SI units, parameter ranges and
    descriptions; returns the units used. An output's start is what it reads before
    initialization (initial="exact"); after it, its value is the model's.

    ``elements``: per variable (the element with start and unit, the one with the
    description): FMI 2.0's ``<Real>`` in its ``<ScalarVariable>``, FMI 3.0's ``<Float64>`` twice.
    """
    units: list[str] = []
    for v, (typ, sv) in zip(variables, elements):
        typ.set("start", repr(float(v.start)) if v.type == "Real" else str(int(v.start)))
        if v.type == "Real" and not _is_dimensionless(v.unit):
            typ.set("unit", v.unit)
            if v.unit not in units:
                units.append(v.unit)
        if v.causality == "parameter":
            spec = flat_params[v.name].spec
            if v.type == "Real":
                fmt = lambda x: repr(float(x))  # noqa: E731
            else:  # fmi2Integer / Int32 is 32-bit: a wider bound is no bound
                fmt = lambda x: str(min(max(int(x), INT32[0]), INT32[1]))  # noqa: E731
            if spec.ge is not None:
                typ.set("min", fmt(spec.ge))
            if spec.le is not None:
                typ.set("max", fmt(spec.le))
        if v.description:
            sv.set("description", v.description)
    return units


def _write_units(root, cs, units: list[str]) -> None:
    """UnitDefinitions (after CoSimulation, before LogCategories: the schema's order)."""
    from lxml import etree

    old = root.find("UnitDefinitions")
    if old is not None:
        root.remove(old)
    if units:
        unit_defs = etree.Element("UnitDefinitions")
        for u in sorted(units):
            base = etree.SubElement(etree.SubElement(unit_defs, "Unit", name=u), "BaseUnit")
            for k, e in _unit_exponents(u).items():
                base.set(k, str(e))
        cs.addnext(unit_defs)


def _write_structure(structure, model_class, variables) -> None:
    """ModelStructure: every output with its exact direct dependencies; InitialUnknowns
    holds outputs with initial approx/calculated (none: they are all initial="exact")."""
    from lxml import etree

    structure.clear()
    index = {v.name: i + 1 for i, v in enumerate(variables)}
    outputs = [v for v in variables if v.causality == "output"]
    if outputs:
        node = etree.SubElement(structure, "Outputs")
        for v in outputs:
            deps = " ".join(str(index[d]) for d in sorted(v.depends_on, key=index.get))
            etree.SubElement(node, "Unknown", index=str(index[v.name]), dependencies=deps)


def _fix_model_description3(xml: bytes, model_class, build_hash: str) -> bytes:
    """pythonfmu3's FMI 3.0 modelDescription made exact and honest, as for FMI 2.0, plus
    the independent variable ``time`` (value reference ``len(variables)``)."""
    from lxml import etree

    root = etree.fromstring(xml, etree.XMLParser(remove_blank_text=True))
    variables = model_class.variables()
    model_variables = root.find("ModelVariables")
    mvs = list(model_variables)
    if [(mv.get("name"), int(mv.get("valueReference"))) for mv in mvs] != [(v.name, i) for i, v in
                                                                           enumerate(variables)]:
        raise BuildError(f"{model_class.identifier}: the slave registered other variables, or other value "
                         "references, than the model declares")
    root.set("description", model_class.description)
    tool = root.get("generationTool")
    root.set("generationTool", f"ballscrew-cosim fmus/build.py (source hash {build_hash}) with {tool}")
    cs = root.find("CoSimulation")
    for k, v in CAPABILITIES_3.items():
        cs.set(k, v)
    units = _fix_variables(variables, [(mv, mv) for mv in mvs], model_class.Params.flat_params())
    etree.SubElement(model_variables, "Float64", name="time", valueReference=str(len(variables)),
                     causality="independent", variability="continuous", description="simulation time")
    _write_units(root, cs, units)
    if root.find("DefaultExperiment") is None:
        model_variables.addprevious(etree.Element("DefaultExperiment", default_experiment(model_class)))
    structure = root.find("ModelStructure")
    structure.clear()  # every output with its exact direct dependencies (value references)
    for i, v in enumerate(variables):
        if v.causality == "output":
            deps = " ".join(str(variables.index(d)) for d in _inputs_of(v, variables))
            etree.SubElement(structure, "Output", valueReference=str(i), dependencies=deps)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _inputs_of(output, variables) -> list:
    """The input variables an output depends on directly, in table order."""
    return [v for v in variables if v.name in output.depends_on]


# -- standalone builds ---------------------------------------------------------------------
def standalone_record() -> dict:
    """What a standalone FMU records of the CPython that builds it (build_info["standalone"]).

    Raises BuildError when this CPython cannot give a standalone FMU (no shared
    libpython) or patchelf is missing.
    """
    import site

    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    libpython = Path(libdir or "") / (soname or "")
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not soname or not libpython.is_file():
        raise BuildError(f"a standalone FMU links the building CPython's shared libpython, and this one "
                         f"({sys.executable}) has none; build with a CPython configured --enable-shared "
                         "(pyenv: PYTHON_CONFIGURE_OPTS=--enable-shared)")
    site_packages = [str(Path(p).resolve()) for p in site.getsitepackages() if Path(p).is_dir()]
    return {"python": platform.python_version(), "prefix": sys.base_prefix, "environment": sys.prefix,
            "executable": sys.executable, "libpython": str(libpython.resolve()), "soname": soname,
            "site_packages": site_packages}


def check_standalone() -> None:
    """A BuildError unless a standalone build can be made here (patchelf)."""
    _patchelf()


def _patchelf() -> str:
    candidates = [Path(sysconfig.get_path("scripts")) / "patchelf", Path(sys.executable).parent / "patchelf"]
    found = next((str(p) for p in candidates if p.is_file()), None) or shutil.which("patchelf")
    if found is None:
        raise BuildError("a standalone build needs patchelf: pip install patchelf "
                         "(it is in the project's dependencies)")
    return found


def _link_libpython(library: bytes, record: dict, work: Path) -> bytes:
    """The FMU's shared library with libpython as a NEEDED library and its folder as run path."""
    so = work / "library.so"
    so.write_bytes(library)
    tool = _patchelf()
    libdir = str(Path(record["libpython"]).parent)
    for args in (["--add-needed", record["soname"]], ["--set-rpath", libdir]):
        run = subprocess.run([tool, *args, str(so)], capture_output=True, text=True)
        if run.returncode != 0:
            raise BuildError(f"patchelf {' '.join(args)} failed: {run.stderr.strip()}")
    needed = subprocess.run([tool, "--print-needed", str(so)], capture_output=True, text=True).stdout.split()
    if record["soname"] not in needed:
        raise BuildError(f"patchelf did not add {record['soname']} to the FMU's library (NEEDED: {needed})")
    return so.read_bytes()


# -- building --------------------------------------------------------------------------
def _recorded(fmu: Path) -> dict | None:
    try:
        with zipfile.ZipFile(fmu) as zf:
            return json.loads(zf.read(BUILD_INFO))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _up_to_date(fmu: Path, build_hash: str, fmi_version: int, standalone: dict | None, native: bool) -> bool:
    info = _recorded(fmu) if fmu.exists() else None
    return (info is not None and info.get("hash") == build_hash and info.get("fmi_version", 2) == fmi_version
            and info.get("standalone") == standalone and bool(info.get("native")) == native)


# -- the library step: ours (fmus/native) where a C compiler is found --------------------------
class _Library:
    """The shared library this build puts into the FMUs for this machine: ours, compiled
    once per build when first needed, or (no compiler) the FMI library's own, said in one line."""

    def __init__(self, fmi_version: int, snapshot: Path):
        self.fmi_version, self.work, self.native_dir = fmi_version, snapshot / "native-build", snapshot / "native"
        self._data: bytes | None = None
        self.record: dict | None = None
        try:
            _native.find_compiler()
            self.wanted = True
        except _native.NativeUnavailable as exc:
            self._fall_back(exc)

    def _fall_back(self, exc: Exception) -> None:
        self.wanted = False
        library = "pythonfmu" if self.fmi_version == 2 else "pythonfmu3"
        print(f"fmus.build: {exc}: the FMUs get {library}'s prebuilt library instead of ours (fmus/native)",
              file=sys.stderr)

    def data(self) -> bytes | None:
        """Our compiled library, or None for the FMI library's."""
        if self.wanted and self._data is None:
            try:
                self._data, self.record = _native.compile_library(self.fmi_version, self.work, self.native_dir)
            except _native.NativeUnavailable as exc:
                self._fall_back(exc)
        return self._data


def _python_runtime(record: dict) -> str:
    """resources/python_runtime.txt of a standalone build: where our library finds its CPython."""
    return f"executable={record['executable']}\nlibpython={record['libpython']}\n"


def build_fmu(identifier: str, out_dir: str | Path = DIST, *, force: bool = False,
              models_dir: str | Path = MODELS_DIR, build_hash: str | None = None,
              standalone: bool = False, fmi_version: int = 2) -> Path:
    """Build ``out_dir/<identifier>.fmu`` (skipped when its recorded hash is current).

    ``models_dir``: the models package to bundle (default fmus/models). ``build_hash``
    overrides the content hash; only tests use it, to provoke a module-name clash.
    ``standalone`` and ``fmi_version``: as for :func:`build_all`.
    """
    return build_all(out_dir, force, [identifier], models_dir=models_dir, build_hash=build_hash,
                     standalone=standalone, fmi_version=fmi_version)[0]


def build_all(out_dir: str | Path = DIST, force: bool = False, identifiers: Sequence[str] | None = None, *,
              models_dir: str | Path = MODELS_DIR, build_hash: str | None = None,
              standalone: bool = False, fmi_version: int = 2) -> list[Path]:
    """Build ``out_dir/<ModelIdentifier>.fmu`` for every model (or the ones named).

    ``standalone=True``: FMUs for hosts without Python on this machine (see the module
    docstring); ``fmi_version``: 2 (pythonfmu) or 3 (pythonfmu3). Returns the paths, in
    the order of ``MODELS`` (or of ``identifiers``). An FMU whose build_info records the
    same hash and the same kind of build is kept unless ``force``.
    """
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version {fmi_version!r} is not one of {', '.join(map(str, FMI_VERSIONS))}")
    record = standalone_record() if standalone else None
    out_dir = Path(out_dir)
    made = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    snapshot = None
    try:
        with _signals_held():  # the folder and its name together, for the removal below
            snapshot = Path(tempfile.mkdtemp(prefix="ballscrew_fmu_build_"))
        models, slaves, digest = _snapshot(Path(models_dir).resolve(), snapshot)
        build_hash = build_hash or digest
        package = f"ballscrew_models_{build_hash}"
        core = f"ballscrew_slave_core_{build_hash}"
        shutil.copytree(models, snapshot / package)
        shutil.copy2(slaves / CORE, snapshot / f"{core}.py")
        kind = "slave" if fmi_version == 2 else "slave3"
        library = _Library(fmi_version, snapshot)
        if standalone and not library.wanted:
            _patchelf()  # fail before building anything: the FMI library's binary gets libpython linked
        wanted = list(identifiers) if identifiers else None
        with _private_modules([package, core] + [f"{i}_{kind}_{build_hash}" for i in (wanted or [])]):
            sys.path.insert(0, str(snapshot))
            try:
                models = importlib.import_module(package).MODELS
            finally:
                sys.path.remove(str(snapshot))
            wanted = wanted or list(models)
            unknown = [i for i in wanted if i not in models]
            if unknown:
                raise BuildError(f"no model {unknown[0]!r} in {models_dir}; known: {', '.join(models)}")
            paths = []
            for identifier in wanted:
                target = out_dir / f"{identifier}.fmu"
                if force or not _up_to_date(target, build_hash, fmi_version, record, library.wanted):
                    with _private_modules([f"{identifier}_{kind}_{build_hash}"]):
                        _build_one(models[identifier], snapshot, package, core, slaves / TEMPLATES[fmi_version],
                                   build_hash, target, record, library)
                paths.append(target)
        return paths
    except BaseException:
        if made and not any(out_dir.iterdir()):  # a folder this build made and filled with nothing
            out_dir.rmdir()
        raise
    finally:
        if snapshot is not None:
            with _signals_held():
                shutil.rmtree(snapshot, ignore_errors=True)


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM wait, blocked, until the block is done: the build's temporary
    folder is made and named, or removed, whole (the signal soak found a build stopped
    in between that left it). A held signal is delivered as the block ends, to whatever
    handler the process has (the command line's stops the build there)."""
    held = {signal.SIGINT, signal.SIGTERM}
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _build_one(model_class, snapshot: Path, package: str, core: str, template: Path, build_hash: str,
               target: Path, record: dict | None, library: _Library) -> None:
    identifier, fmi_version = model_class.identifier, library.fmi_version
    script_module = f"{identifier}_{'slave' if fmi_version == 2 else 'slave3'}_{build_hash}"
    staging = snapshot / identifier
    staging.mkdir()
    saved_path = list(sys.path)
    try:
        shutil.copytree(snapshot / package, staging / package)
        shutil.copy2(snapshot / f"{core}.py", staging / f"{core}.py")
        script = staging / f"{script_module}.py"
        script.write_text(_slave_script(template, identifier, package, core, build_hash))
        raw = _run_builder(fmi_version, script, staging, [staging / package, staging / f"{core}.py"])
        fmi_library = "pythonfmu" if fmi_version == 2 else "pythonfmu3"
        ours = library.data()
        info = {"model_identifier": identifier, "hash": build_hash, "models_package": package,
                "slave_module": script_module, "slave_core": core, "fmi_version": fmi_version,
                "fmi_library": _library_version(fmi_library), fmi_library: _library_version(fmi_library),
                "native": library.record if ours is not None else None,
                "python_versions": [".".join(record["python"].split(".")[:2])] if record else list(PYTHON_VERSIONS),
                "standalone": record,
                "sources": [name for name, _ in _sources(snapshot / "models", snapshot / "slaves",
                                                         snapshot / "native")]}
        _write_fmu(raw, target, model_class, build_hash, info, ours, staging)
    finally:
        sys.path[:] = saved_path  # the builders leave the staging folder on sys.path


def _run_builder(fmi_version: int, script: Path, staging: Path, project_files: list[Path]) -> Path:
    """The FMI library's FMU (pythonfmu or pythonfmu3), as it builds it."""
    if fmi_version == 2:
        with _installed_builder("pythonfmu") as FmuBuilder:
            return FmuBuilder.build_FMU(script, dest=staging / "out", project_files=project_files,
                                        needsExecutionTool=False, canGetAndSetFMUstate=True,
                                        canSerializeFMUstate=True)
    sys.path.insert(0, str(staging))  # the script imports the models package and the core by name
    with _installed_builder("pythonfmu3") as FmuBuilder:
        return FmuBuilder.build_FMU(script, dest=staging / "out", project_files=project_files,
                                    needsExecutionTool=False, canGetAndSetFMUState=True, canSerializeFMUState=True)


def _write_fmu(raw: Path, target: Path, model_class, build_hash: str, info: dict, ours: bytes | None,
               staging: Path) -> None:
    """``raw`` rewritten into ``target``: the honest modelDescription, build_info, this platform's
    library (ours if compiled; a standalone build keeps this platform only)."""
    fmi_version, record = info["fmi_version"], info["standalone"]
    platform_dir = PLATFORM_DIRS[fmi_version]
    fix = _fix_model_description if fmi_version == 2 else _fix_model_description3
    partial = target.with_name(f".{target.name}.partial")
    try:
        with zipfile.ZipFile(raw) as src, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == MODEL_DESCRIPTION:
                    data = fix(data, model_class, build_hash)
                    info["guid"] = _guid(data)  # the master checks the two agree
                elif item.filename.startswith("binaries/"):
                    if record is not None and not item.filename.startswith(platform_dir):
                        continue  # a standalone FMU is for this machine: no other platforms
                    if item.filename == f"{platform_dir}{model_class.identifier}.so":
                        if ours is not None:
                            data = ours  # finds the recorded CPython itself (python_runtime.txt)
                        elif record is not None:
                            data = _link_libpython(data, record, staging)
                dst.writestr(item.filename, data)
            dst.writestr(BUILD_INFO, json.dumps(info, indent=1))
            if record is not None and ours is not None:
                dst.writestr(PYTHON_RUNTIME, _python_runtime(record))
            if f"{platform_dir}{model_class.identifier}.so" not in dst.namelist():
                library = "pythonfmu" if fmi_version == 2 else "pythonfmu3"
                raise BuildError(f"{model_class.identifier}: {library} put no {platform_dir}"
                                 f"{model_class.identifier}.so into the FMU; reinstall {library}")
        partial.replace(target)
    finally:
        partial.unlink(missing_ok=True)  # only left when the rewrite failed


@contextlib.contextmanager
def _installed_builder(library: str):
    """``library``'s FmuBuilder, copying its files from the installed package.

    pythonfmu's builder copies its own ``*.py`` and ``resources/binaries`` from the folder
    its module was imported from (``builder.HERE``). Every FMU carries a copy of those
    ``*.py`` in its resources and puts that folder on sys.path when it loads, so in a
    process that ran one of our FMUs in process (fmpy) before building, ``import
    pythonfmu`` is the FMU's copy, which has no binaries: the build would silently make
    FMUs without a shared library. HERE is pointed at the installed package for the build.
    """
    from importlib import metadata

    builder = importlib.import_module(f"{library}.builder")
    try:
        installed = Path(metadata.distribution(library).locate_file(library)).resolve()
    except metadata.PackageNotFoundError:
        installed = Path(builder.__file__).resolve().parent
    if not (installed / "resources" / "binaries").is_dir():
        raise BuildError(f"{library} at {installed} has no resources/binaries; reinstall it "
                         f"(python -m pip install --force-reinstall {library})")
    saved = builder.HERE
    builder.HERE = installed
    try:
        yield builder.FmuBuilder
    finally:
        builder.HERE = saved


def _guid(model_description: bytes) -> str:
    from lxml import etree

    root = etree.fromstring(model_description)
    return root.get("guid") or root.get("instantiationToken") or ""


def main(argv: list[str] | None = None) -> int:
    from .models import MODELS

    parser = argparse.ArgumentParser(prog="python -m fmus.build", description=__doc__.split("\n\n")[0])
    parser.add_argument("identifiers", nargs="*", metavar="MODEL_IDENTIFIER", help=f"default: all ({', '.join(MODELS)})")
    parser.add_argument("--out", default=str(DIST), help="output folder (default fmus/dist)")
    parser.add_argument("--force", action="store_true", help="rebuild even when up to date")
    parser.add_argument("--standalone", action="store_true",
                        help="FMUs for hosts without Python on this machine (no LD_PRELOAD, no PYTHONPATH)")
    parser.add_argument("--fmi-version", type=int, choices=FMI_VERSIONS, default=2,
                        help="2: FMI 2.0 (pythonfmu, default); 3: FMI 3.0 (pythonfmu3)")
    args = parser.parse_args(argv)
    unknown = [i for i in args.identifiers if i not in MODELS]
    if unknown:
        print(f"fmus.build: error: unknown model {unknown[0]!r}; known: {', '.join(MODELS)}", file=sys.stderr)
        return 2
    try:
        for path in build_all(args.out, args.force, args.identifiers or None, standalone=args.standalone,
                              fmi_version=args.fmi_version):
            print(path)
    except BuildError as exc:
        print(f"fmus.build: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
