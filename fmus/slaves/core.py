"""What every slave does, whichever FMI version wraps it: load checks and the model's table.

:mod:`fmus.build` copies this file into each FMU as ``ballscrew_slave_core_<hash>.py``
beside the slave script (fmus/slaves/model_slave.py for FMI 2.0, model_slave3.py for
FMI 3.0). The slave script calls :func:`prepare` before it imports anything else, then
defines its class from :class:`SlaveCore` and the FMI library's base class. At import
this module uses the standard library only, and none of its C extensions (hashlib
and traceback are imported where used): in a standalone FMU loaded by a host without
Python, they cannot load before :func:`prepare` has run.

Load checks (:func:`prepare`), in this order, each failing with a :class:`LoadError`
that names the fix:

1. the running CPython is one the FMU was built for (``resources/build_info.json``:
   ``python_versions``; a standalone build records the one Python that built it);
2. standalone builds only (``build_info["standalone"]``): libpython, which the FMU's
   library loaded as a dependency, is made global so that C extensions (math, numpy)
   find its symbols, and the build environment's site-packages go on ``sys.path``;
3. numpy imports.

The message reaches the host's logger (through the FMI library's fatal message for a
failed instantiation) and, for FMI 2.0, also stderr: pythonfmu 0.7.0 drops every
message, errors included, when the host instantiates with logging off.
"""
from __future__ import annotations

import json  # its C accelerator is optional: before prepare() json runs without it
import os
import sys
from pathlib import Path
from typing import Any, NamedTuple

BUILD_INFO = "build_info.json"
STATE_FORMAT = 2
OK, WARNING, DISCARD, ERROR, FATAL = range(5)

_prepared: dict[str, dict] = {}  # resource folder -> its build_info, once checked in this process


class LoadError(Exception):
    """The FMU cannot run in this process; the message says why and what to do.

    pythonfmu logs ``repr(exception)`` for a failed instantiation: the repr is the
    message itself, so the host's logger shows it as written. Our library
    (fmus/native) logs the message alone, without a traceback (``load_refusal``).
    """

    load_refusal = True

    def __repr__(self) -> str:
        return str(self)


# -- load checks -----------------------------------------------------------------------
def prepare(identifier: str, resources: str | None, fmi_version: int) -> None:
    """Check that this FMU can run here, and set up a standalone build's environment.

    ``resources``: the FMU's resources folder. Called at the import of the slave script
    (its folder), before anything else is imported, and again at each instantiation
    with the folder the host gave: FMUs of one build share the script's module, so a
    second FMU finds it imported from the first one's folder. Without a
    ``build_info.json`` there (the source tree, or the build itself) nothing is checked.
    """
    if not resources:
        return
    resources = Path(resources).resolve()
    key = str(resources)
    if key in _prepared:
        return
    try:
        info = json.loads((resources / BUILD_INFO).read_text())
    except (OSError, ValueError):
        return
    try:
        _check_python(identifier, info)
        standalone = info.get("standalone")
        if standalone:
            _standalone_environment(identifier, standalone)
        _check_numpy(identifier, info)
    except LoadError as exc:
        _refuse(fmi_version, str(exc), info)
    _prepared[key] = info


def runs_our_library(info: dict | None) -> bool:
    """The FMU's library on this platform is ours (fmus/native), not the FMI library's."""
    return bool(info and info.get("native")) and sys.platform.startswith("linux")


def check_token(resources: str | None, token: str | None, identifier: str, fmi_version: int) -> None:
    """The GUID (FMI 3.0: instantiationToken) the host passed is this build's (our library
    passes it; pythonfmu's does not, and nothing is checked then)."""
    info = _prepared.get(str(Path(resources).resolve())) if resources else None
    built = (info or {}).get("guid")
    if token is None or not built or token == built:
        return
    name = "GUID" if fmi_version == 2 else "instantiationToken"
    _refuse(fmi_version, f"{identifier}: instantiated with the {name} {token!r}, but this FMU's is {built!r}: the "
                         "host read the modelDescription.xml of another build of it; load this FMU's "
                         "modelDescription.xml again", info)


def _refuse(fmi_version: int, message: str, info: dict | None = None):
    """Raise the LoadError; with pythonfmu's FMI 2.0 library also on stderr (it drops
    the fatal message when the host instantiates with logging off; ours does not)."""
    if fmi_version == 2 and not runs_our_library(info):
        _to_stderr(message)
    raise LoadError(message) from None


def _embedded() -> bool:
    """Python initialized by a host program (a C master, or the FMU's own library), not by
    a python executable: its sys.executable is empty or a guess from PATH."""
    return not getattr(sys, "orig_argv", None)


def _python_command() -> str:
    """The command that runs this Python (for a pip command in a message)."""
    if sys.executable and not _embedded():
        return sys.executable
    return f"{sys.prefix}/bin/python{sys.version_info.major}.{sys.version_info.minor}"


def _running_python() -> str:
    """E.g. "Python 3.12.1 at /usr/bin/python3", or "... embedded in this program (prefix ...)"."""
    name = "Python" if sys.implementation.name == "cpython" else sys.implementation.name
    if _embedded():
        return f"{name} {sys.version.split()[0]} embedded in this program (prefix {sys.prefix})"
    return f"{name} {sys.version.split()[0]} at {sys.executable}"


def _check_python(identifier: str, info: dict) -> None:
    versions = info.get("python_versions") or []
    running = f"{sys.version_info.major}.{sys.version_info.minor}"
    if sys.implementation.name == "cpython" and running in versions:
        return
    standalone = info.get("standalone")
    if standalone:
        raise LoadError(
            f"{identifier}: this is a standalone FMU, built for the CPython {standalone['python']} at "
            f"{standalone['prefix']}, and it was loaded by {_running_python()}. A standalone FMU runs only in "
            "a host without Python of its own (it brings that CPython) or in that same CPython. For a Python "
            "host, use the default build (python -m fmus.build); or rebuild with --standalone in this Python.")
    raise LoadError(
        f"{identifier}: this FMU runs in CPython {', '.join(versions)}; it was loaded by {_running_python()}. "
        "Load it from one of those (e.g. a virtual environment with numpy), or rebuild it with the Python "
        "that will load it (python -m fmus.build).")


def _standalone_environment(identifier: str, standalone: dict) -> None:
    """Make the build's libpython global and put the build environment's packages on sys.path.

    A host that dlopens the FMU's library with RTLD_LOCAL (fmpy, fmusim, most C
    masters) loads libpython, a dependency of that library, privately: the C
    extensions Python imports later (math, numpy) do not see its symbols ("undefined
    symbol: PyFloat_Type"). Loading libpython once more with RTLD_GLOBAL | RTLD_NOLOAD
    makes the copy already there global. The standard library offers dlopen with
    chosen flags in one place, the extension-module loader: it opens the library with
    ``sys.getdlopenflags()``, then fails for want of a ``PyInit_`` function, which is
    expected and harmless. ctypes is no alternative: it is such an extension itself.
    """
    libpython = standalone.get("libpython")
    if libpython and os.path.exists(libpython) and hasattr(os, "RTLD_NOLOAD"):
        from importlib.machinery import ExtensionFileLoader
        from importlib.util import spec_from_loader

        name = "_ballscrew_libpython_global"
        flags = sys.getdlopenflags()
        sys.setdlopenflags(os.RTLD_NOW | os.RTLD_GLOBAL | os.RTLD_NOLOAD)
        try:
            loader = ExtensionFileLoader(name, libpython)
            loader.create_module(spec_from_loader(name, loader, origin=libpython))
        except ImportError:
            pass  # "does not define module export function": the library is global now
        finally:
            sys.setdlopenflags(flags)
    # before the host interpreter's own site-packages, as in the build environment
    missing = [p for p in standalone.get("site_packages", []) if p not in sys.path]
    if missing:
        first_site = next((k for k, p in enumerate(sys.path) if p.rstrip("/").endswith(("site-packages",
                                                                                          "dist-packages"))),
                          len(sys.path))
        sys.path[first_site:first_site] = [p for p in missing if os.path.isdir(p)]


def _check_numpy(identifier: str, info: dict) -> None:
    try:
        import numpy  # noqa: F401
    except ImportError as exc:
        standalone = info.get("standalone")
        if standalone:
            fix = (f"The standalone build looks for it in {', '.join(standalone.get('site_packages', []))} "
                   "(the environment that built the FMU): reinstall numpy there, or rebuild the FMU "
                   "(python -m fmus.build --standalone) from an environment that has it.")
        else:
            fix = (f"Install numpy into that environment ({_python_command()} -m pip install numpy); a host "
                   "without a Python of its own needs a standalone build (python -m fmus.build --standalone), "
                   "which brings the CPython and the numpy of the environment that built it.")
        raise LoadError(f"{identifier}: numpy cannot be imported in the Python that runs this FMU "
                        f"({_running_python()}): {exc}. {fix}") from None


def _to_stderr(message: str) -> None:
    try:
        sys.stderr.write(f"FMU error: {message}\n")
        sys.stderr.flush()
    except Exception:  # no usable stderr: the FMI status is all that is left
        pass


# -- isolation ---------------------------------------------------------------------------
def _digest(path: Path) -> str:
    """Digest of a file, or of the .py files under a folder (names and contents)."""
    import hashlib

    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(path.rglob("*.py"))
    for f in files:
        h.update(f.relative_to(path.parent).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def loaded_digest(module) -> tuple[str, Path, str]:
    """(name, folder it was loaded from, digest), digested once, at its first import.

    Kept on the module object: a later FMU of the same build finds the module loaded
    from another FMU's folder, which may be gone by then.
    """
    path = Path(module.__file__).resolve()
    if path.name == "__init__.py":
        path = path.parent
    if "_fmu_digest" not in vars(module):
        module._fmu_digest = (path.name, path.parent, _digest(path))
    return module._fmu_digest


def check_isolation(resources: str | None, loaded, identifier: str, build_hash: str, fmi_version: int) -> None:
    """Fail loudly if the code running is not the code inside this FMU.

    All Python FMUs in a process share ``sys.modules``: a module of the same name loaded
    by another FMU is used instead of this FMU's copy. Names carry a content hash, so a
    clash means identical code; this checks it, so that a forced or colliding name can
    never run another build's model silently.
    """
    if not resources or not loaded:
        return
    res = Path(resources).resolve()
    for name, folder, digest in loaded:
        mine = res / name
        if folder != res and mine.exists() and _digest(mine) != digest:
            _refuse(fmi_version, (
                f"{identifier} (build {build_hash}): the module {name!r} is already loaded in this "
                f"process from {folder}, with other content than this FMU's copy in {res}. "
                "Python FMUs in one process share modules by name: rebuild the FMUs (python -m fmus.build) "
                "so that the module names carry the content hash of their sources, or run the two FMUs "
                "in separate processes."), _prepared.get(str(res)))


# -- the slave -----------------------------------------------------------------------------
class FmiTable(NamedTuple):
    """What differs between the FMI versions, for :class:`SlaveCore` (as fmpy's wrappers do).

    ``status``: ok .. fatal as the library's ``log`` wants them; ``causality``: by the
    models' names; ``variability``: (tunable, fixed, continuous, discrete);
    ``kinds``: the library's variable class and FMI type name per model type ("Real",
    "Integer"); ``printf_log``: the library hands messages to the host as printf
    formats (FMI 2.0), so a "%" is doubled.
    """

    version: int
    library: Any
    status: tuple
    causality: dict
    variability: tuple
    initial_exact: Any
    kinds: dict
    printf_log: bool


class SlaveCore:
    """Everything of a slave around one ``ModelInstance``, whichever FMI version wraps it.

    The slave script (model_slave.py, model_slave3.py) derives its class from this and
    its FMI library's base class, and sets ``models``, ``errors`` (the bundled models
    package and its errors module), ``fmi`` (its :class:`FmiTable`), ``build_hash``,
    ``identifier`` and ``loaded`` (the modules it runs, for the isolation check); its
    ``__init__`` calls :meth:`_setup`. The library's method names map to the generic
    ones below (get_real / get_float64 -> :meth:`get_reals`, ...).

    Statuses. Under pythonfmu's libraries nothing may raise (an exception becomes Fatal
    and may corrupt the instance) and a setter cannot return a status: an error is
    logged, the instance remembers it, and every later step logs it again and is
    refused (Discard). Under our library (fmus/native) a call that logs an error returns
    Error: a refused setter (a fixed parameter, a NaN input) returns Error and changes
    nothing, so it is not remembered; a failed initialization or step is (every later
    step returns Error), until a reset or a restored state.
    """

    models = None
    errors = None
    fmi: FmiTable
    build_hash = ""
    identifier = ""
    loaded: list = []

    def _setup(self, kwargs: dict, token: str | None, layer: str | None) -> None:
        """The checks (build, isolation, GUID), the model instance and the variables."""
        identifier = kwargs.get("model_identifier") or self.identifier
        version = self.fmi.version
        prepare(identifier, self.resources, fmi_version=version)  # this FMU's own build_info
        check_isolation(self.resources, self.loaded, identifier, self.build_hash, fmi_version=version)
        check_token(self.resources, token, identifier, version)
        self.native = layer == "ballscrew-native"
        self._setup_core(identifier)
        self._warn_pythonfmu(self.fmi.library)
        self._register()

    def _register(self) -> None:
        """Every variable once, in the table's order: its value reference is its index."""
        tunable, fixed, continuous, discrete = self.fmi.variability
        for v in self.instance.variables:
            if v.causality == "parameter":
                variability, initial = (tunable if v.name in self.tunable else fixed), None
            else:
                variability = continuous if v.type == "Real" else discrete
                initial = self.fmi.initial_exact if v.causality == "output" else None
            kind = self.fmi.kinds[v.type][0]
            self.register_variable(kind(v.name, causality=self.fmi.causality[v.causality], variability=variability,
                                        initial=initial, description=v.description, start=v.start))

    def _setup_core(self, identifier: str) -> None:
        model_class = self.models.MODELS[identifier]
        self.modelName = identifier
        self.description = model_class.description
        self.instance = self.models.ModelInstance(model_class)
        self.model_class = model_class
        self.start_time = 0.0
        self.stepped = False  # a step was taken (or a state loaded) since initialization
        self.error: str | None = None  # the first error; do_step refuses while set
        self.kinds = [v.type for v in self.instance.variables]
        self.tunable = frozenset(self.instance.tunable())
        self.reals = frozenset(i for i, k in enumerate(self.kinds) if k == "Real")
        self.integers = frozenset(i for i, k in enumerate(self.kinds) if k == "Integer")
        self.time_vr = len(self.kinds) if self.fmi.version == 3 else None  # FMI 3.0's independent variable
        self._checked: dict[str, set] = {"Real": set(), "Integer": set()}  # value-reference tuples seen valid
        self._reals_ok = self._checked["Real"]
        self._get_many, self._set_many = self.instance.get_many, self.instance.set_many  # the hot paths

    def log(self, msg, status=None, category=None, debug=None):
        status = self.fmi.status[OK] if status is None else status
        if self.fmi.printf_log:  # the library hands messages to the host's logger as printf formats
            super().log(str(msg).replace("%", "%%"), status, category)
        else:
            super().log(str(msg), status, category, bool(debug))

    # -- errors ------------------------------------------------------------------------
    def _fail(self, message: str, sticky: bool = True) -> None:
        self.log(message, self.fmi.status[ERROR])
        if sticky and self.error is None:
            self.error = message

    def _refused(self, message: str) -> None:
        """A value not taken: remembered only where the setter cannot return Error."""
        self._fail(message, sticky=not self.native)

    def _unexpected(self, where: str) -> None:
        import traceback

        self._fail(f"{self.modelName}: internal error in {where}, please report it:\n{traceback.format_exc()}")

    def _warn_pythonfmu(self, module) -> None:
        """The FMI library is shared by name too: say so if another version got loaded."""
        try:
            built = json.loads((Path(self.resources) / BUILD_INFO).read_text())["fmi_library"]
        except (TypeError, OSError, ValueError, KeyError):
            return
        if built != module.__version__:
            self.log(f"{self.modelName}: built with {module.__name__} {built}, running with {module.__name__} "
                     f"{module.__version__} from {Path(module.__file__).parent}, loaded first in this process",
                     self.fmi.status[WARNING])

    # -- variable access ---------------------------------------------------------------
    def get_reals(self, vrs):
        """get_real / get_float64. The fast path: a tuple already seen valid (our library
        passes the same tuple for the same value references); else every check."""
        if vrs.__class__ is tuple and vrs in self._reals_ok:
            try:
                return self._get_many(vrs)
            except Exception:  # say which one, below
                pass
        if self.time_vr is not None and self.time_vr in vrs:
            return [self._now() if vr == self.time_vr else self._get(self.reals, "Real", [vr], float("nan"))[0]
                    for vr in vrs]
        return self._get(self.reals, "Real", vrs, float("nan"))

    def get_integers(self, vrs):
        return self._get(self.integers, "Integer", vrs, 0, int)

    def set_reals(self, vrs, values):
        if vrs.__class__ is tuple and vrs in self._reals_ok:
            try:
                self._set_many(vrs, values)
                return
            except Exception:  # say which one, below
                pass
        self._set(self.reals, "Real", vrs, values)

    def set_integers(self, vrs, values):
        self._set(self.integers, "Integer", vrs, [int(v) for v in values])

    def _now(self) -> float:
        model = self.instance.model
        return model.t if model is not None else self.start_time

    def _get(self, allowed: frozenset, kind: str, vrs, invalid, cast=None):
        """The values of vrs; ``cast`` (e.g. int) where the instance's values need it."""
        if allowed.issuperset(vrs):
            try:
                values = self.instance.get_many(vrs)
                if vrs.__class__ is tuple:
                    self._checked[kind].add(vrs)
                return values if cast is None else [cast(x) for x in values]
            except Exception:  # say which one, and return an invalid value for it rather than raise
                pass
        values = [self._get_one(allowed, kind, vr, invalid) for vr in vrs]
        return values if cast is None else [cast(x) for x in values]

    def _get_one(self, allowed, kind, vr, invalid):
        if vr not in allowed:
            self._fail(f"{self.modelName}: value reference {vr} is not a {self.fmi.kinds[kind][1]} variable")
            return invalid
        name = self.instance.variables[vr].name
        try:
            return self.instance.get(vr)
        except self.errors.ModelError as exc:
            self._fail(f"{self.modelName}: cannot compute {name}: {exc}")
        except Exception:
            self._unexpected(f"getting {name}")
        return invalid

    def _set(self, allowed: frozenset, kind: str, vrs, values) -> None:
        valid = True
        for vr, value in zip(vrs, values):
            if vr not in allowed:
                self._refused(f"{self.modelName}: value reference {vr} is not a {self.fmi.kinds[kind][1]} variable")
                valid = False
                continue
            try:
                self.instance.set(vr, value)
            except self.errors.ModelError as exc:
                self._refused(str(exc))
                valid = False
            except Exception:
                self._unexpected(f"setting {self.instance.variables[vr].name} = {value!r}")
                valid = False
        if valid and vrs.__class__ is tuple:
            self._checked[kind].add(vrs)

    # -- life cycle ----------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.start_time = float(start_time)

    def exit_initialization_mode(self):
        try:
            self.instance.initialize(self.start_time)
            self.stepped = False
        except self.errors.ModelError as exc:
            self._fail(f"initialization failed: {exc}")
        except Exception:
            self._unexpected("exit_initialization_mode")

    def do_step(self, current_time, step_size):
        if self.error is not None:
            self.log(f"{self.modelName}: step at t = {current_time!r} s refused after an earlier error: "
                     f"{self.error}", self.fmi.status[ERROR])
            return False
        if not self.stepped and self.time_vr is not None and self.instance.model is not None \
                and current_time != self.instance.model.t:
            self.start_time = float(current_time)  # pythonfmu3's library does not pass the start time on
            self.exit_initialization_mode()
            if self.error is not None:
                return False
        try:
            self.instance.do_step(current_time, step_size)
        except self.errors.ModelError as exc:
            self._fail(f"{self.modelName}: step at t = {current_time!r} s failed: {exc}")
            return False
        except Exception:
            self._unexpected(f"do_step at t = {current_time!r} s")
            return False
        self.stepped = True
        return True

    # -- state -----------------------------------------------------------------------------
    def _get_fmu_state(self):
        return json.dumps({"format": STATE_FORMAT, "model": self.modelName, "build": self.build_hash,
                           "start_time": self.start_time, "error": self.error,
                           "instance": self.instance.state()})

    def _set_fmu_state(self, state):
        try:
            data = json.loads(state)
            if data.get("format") != STATE_FORMAT or data.get("model") != self.modelName:
                raise self.errors.StateError(
                    f"a state of {data.get('model')!r} (format {data.get('format')}) cannot be loaded "
                    f"into {self.modelName} (format {STATE_FORMAT})")
            self.instance.load_state(data["instance"])
            self.start_time = float(data["start_time"])
            self.error = data["error"]
            self.stepped = True
        except (ValueError, KeyError, TypeError, self.errors.ModelError) as exc:
            self._fail(f"{self.modelName}: cannot restore the FMU state: {exc}")

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return state.encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        return state.decode("utf-8", errors="replace")
