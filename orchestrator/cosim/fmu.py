"""An FMI 2.0 or 3.0 co-simulation FMU as a master :class:`~orchestrator.cosim.components.Component`.

fmpy loads the FMU (``FMU2Slave``); the hot calls (get, set, do_step) go straight to
the FMU's C functions with value-reference arrays prepared once by :meth:`refs`.
``FMUComponent(name, path)`` of an FMI 3.0 FMU gives an :class:`FMU3Component` (same
interface, fmpy's ``FMU3Slave``), so a system mixes the two versions freely.

Errors: every message the FMU logs is collected (the FMU is instantiated with logging
on: pythonfmu FMUs drop all messages otherwise, errors included). A call that fails,
or logs a message with status error or fatal, raises :class:`.errors.FMIError` with the
function, the status and the FMU's own messages, or :class:`.errors.FMIUsageError` (also
a UsageError) for a bad start value or parameter (found at set or at initialization).
Warnings go to the ``logging`` module.

Life cycle: the FMU is extracted into a private temporary folder; :meth:`close`
terminates and frees the instance and removes the folder, and is also called when
construction or initialization fails, so no folder is left behind. After a fatal
status only the instance is freed (FMI 2.0: no other call is allowed; pythonfmu's
instance can crash the process when called again).
"""
from __future__ import annotations

import logging
import shutil
import tempfile
from ctypes import c_double
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from . import signals
from .components import Component, VariableInfo
from .errors import CosimError, FMIError, FMIUsageError, UsageError

__all__ = ["FMUComponent", "FMU3Component", "FMURefs", "FmiApi", "FMI2", "FMI3", "fmi_version", "variables_of",
           "check_guid"]

log = logging.getLogger(__name__)

_OK, _WARNING, _DISCARD, _ERROR, _FATAL = range(5)


class FMURefs:
    """Value references of some variables, with the C arrays and call arguments to pass them (made once)."""

    __slots__ = ("names", "real_pos", "int_pos", "real_vr", "real_val", "int_vr", "int_val", "n", "all_real",
                 "real_args", "int_args", "real_view", "real_pack")

    def __init__(self, names: Sequence[str], vr: dict[str, int], types: dict[str, str], component: int = 0,
                 sized: bool = False):
        import struct
        from ctypes import c_size_t, c_void_p

        from fmpy.fmi2 import fmi2Integer, fmi2Real, fmi2ValueReference

        self.names = tuple(names)
        self.n = len(self.names)
        self.real_pos = [i for i, n in enumerate(self.names) if types[n] == "Real"]
        self.int_pos = [i for i, n in enumerate(self.names) if types[n] in ("Integer", "Enumeration")]
        other = [n for n in self.names if types[n] not in ("Real", "Integer", "Enumeration")]
        if other:
            raise UsageError(f"{other[0]!r} is a {types[other[0]]} variable; only Real and Integer are exchanged")
        nr, ni = len(self.real_pos), len(self.int_pos)
        self.real_vr = (fmi2ValueReference * nr)(*(vr[self.names[i]] for i in self.real_pos))
        self.real_val = (fmi2Real * nr)()
        self.int_vr = (fmi2ValueReference * ni)(*(vr[self.names[i]] for i in self.int_pos))
        self.int_val = (fmi2Integer * ni)()
        self.all_real = ni == 0  # the common case: one fmi2GetReal/SetReal, no reordering
        # the hot calls' arguments as ready C values, so ctypes converts nothing per call;
        # FMI 3.0's getters and setters take the number of values too
        c, n_real, n_int = c_void_p(component), c_size_t(nr), c_size_t(ni)
        self.real_args = (c, self.real_vr, n_real, self.real_val) + ((n_real,) if sized else ())
        self.int_args = (c, self.int_vr, n_int, self.int_val) + ((n_int,) if sized else ())
        self.real_view = memoryview(self.real_val).cast("B").cast("d")  # .tolist(): the values in one C call
        self.real_pack = struct.Struct(f"={nr}d")  # .pack_into(view, 0, *values): set them in one C call


#: FMI 3.0 types as the master names them (FMI 2.0's): the exchange is in float64 and int32
GENERIC_TYPES = {"Float64": "Real", "Int32": "Integer"}


@dataclass(frozen=True)
class FmiApi:
    """What differs between FMI 2.0 and 3.0 for :class:`FMUComponent`: names and a few flags
    (as fmpy's wrappers differ in tables, not in twin classes)."""

    version: str
    get_real: str
    set_real: str
    get_integer: str
    set_integer: str
    do_step: str
    free_instance: str
    instantiate: str
    setup: str | None  # FMI 2.0's fmi2SetupExperiment; FMI 3.0 passes the times to EnterInitializationMode
    get_state: str
    set_state: str
    free_state: str
    serialize: str
    deserialize: str
    reset: str
    integer_types: tuple[str, ...]
    sized: bool  # getters and setters take nValues


FMI2 = FmiApi("2.0", "fmi2GetReal", "fmi2SetReal", "fmi2GetInteger", "fmi2SetInteger", "fmi2DoStep",
              "fmi2FreeInstance", "fmi2Instantiate", "fmi2SetupExperiment", "fmi2GetFMUstate", "fmi2SetFMUstate",
              "fmi2FreeFMUstate", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate", "fmi2Reset",
              ("Integer", "Enumeration"), False)
FMI3 = FmiApi("3.0", "fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetInt32", "fmi3SetInt32", "fmi3DoStep",
              "fmi3FreeInstance", "fmi3InstantiateCoSimulation", None, "fmi3GetFMUState", "fmi3SetFMUState",
              "fmi3FreeFMUState", "fmi3SerializeFMUState", "fmi3DeserializeFMUState", "fmi3Reset", ("Integer",),
              True)


def fmi_version(path: str | Path) -> str:
    """The fmiVersion attribute of an FMU file's modelDescription.xml ("" if unreadable)."""
    import re
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf, zf.open("modelDescription.xml") as f:
            head = f.read(4096).decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return ""
    m = re.search(r"<fmiModelDescription\b[^>]*?\bfmiVersion\s*=\s*[\"']([^\"']+)", head)
    return m.group(1) if m else ""


class FMUComponent(Component):
    """One instance of an FMU file: FMI 2.0 co-simulation, or 3.0 (:class:`FMU3Component`).

    Parameters
    ----------
    name : str
        Instance name in the system (e.g. ``"plant"``).
    path : str or Path
        The ``.fmu`` file.
    """

    API: FmiApi = FMI2

    def __new__(cls, name: str, path: str | Path):
        if cls is FMUComponent and fmi_version(path).startswith("3."):
            cls = FMU3Component
        return super().__new__(cls)

    def __init__(self, name: str, path: str | Path):
        from fmpy import read_model_description

        self.name = name
        self.path = Path(path)
        self.messages: list[tuple[int, str | None, str]] = []  # (status, category, message), all of them
        self._errors = 0  # messages with status >= error so far
        self._fmu: Any = None
        self._dir: Path | None = None
        self._instantiated = self._initialized = self._fatal = False
        if not self.path.is_file():
            raise UsageError(f"{name}: FMU file {self.path} does not exist")
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:
            raise UsageError(f"{name}: {self.path} is not a readable FMU: {exc}") from None
        if md.fmiVersion != self.API.version or md.coSimulation is None:
            raise UsageError(f"{name}: {self.path} is not an FMI {self.API.version} co-simulation FMU "
                             f"(FMI {md.fmiVersion})")
        self.model_description = md
        self.model_identifier = md.coSimulation.modelIdentifier
        self.runs_python = check_guid(self.path, md, name)  # one of ours: its calls need the GIL anyway
        # fmpy reads FMI 3.0's canGetAndSetFMUState / canSerializeFMUState into these too
        self.can_get_state = bool(md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate)
        self.variables = variables_of(md)
        exchanged = [v for v in md.modelVariables if v.causality != "independent"]
        self._vr = {v.name: v.valueReference for v in exchanged}
        self._types = {v.name: GENERIC_TYPES.get(v.type, v.type) for v in exchanged}
        _protect_fmpy()
        try:
            with signals.deferred():  # the folder and its name together: a signal waits until close() can find it
                self._dir = Path(tempfile.mkdtemp(prefix=f"fmu_{self.model_identifier}_"))
                signals.protect(self._dir)  # no exception from a signal inside this FMU's own Python code
            self._open(md)
        except BaseException:
            self.close()
            raise

    def _open(self, md) -> None:
        """Extract, load and instantiate (logging on), and bind the hot C functions."""
        from fmpy import extract

        try:
            extract(str(self.path), self._dir)
            self._fmu = self._slave(md)
        except Exception as exc:  # fmpy raises plain Exception (no binary for this platform, ...)
            raise UsageError(f"{self.name}: {self.path.name} cannot be loaded here: {exc}") from None
        n = len(self.messages)
        try:
            self._instantiate()
        except Exception:
            raise FMIError(self.name, self.API.instantiate, _FATAL, self._said(n),
                           text=f"instantiating {self.path.name} failed") from None
        self._instantiated = True
        self._c = self._fmu.component
        self._bind_hot_calls()

    def _slave(self, md):
        from fmpy.fmi2 import FMU2Slave

        return FMU2Slave(guid=md.guid, unzipDirectory=str(self._dir), modelIdentifier=self.model_identifier,
                         instanceName=self.name)

    def _instantiate(self) -> None:
        self._callbacks = self._make_callbacks()
        self._fmu.instantiate(callbacks=self._callbacks, loggingOn=True)

    def _bind_hot_calls(self) -> None:
        """get/set/do_step as C calls with their arguments ready (FMURefs). For our FMUs
        (they run Python, so every call takes the GIL) the call keeps the GIL instead of
        releasing it and taking it back; other FMUs are called as fmpy calls them."""
        import ctypes
        from ctypes import c_int, c_void_p

        api = self.API
        loader = ctypes.PyDLL if self.runs_python else ctypes.CDLL
        dll = loader(str(self._fmu.dll._name), handle=self._fmu.dll._handle)  # the loaded library, not again
        self._get_real, self._set_real = getattr(dll, api.get_real), getattr(dll, api.set_real)
        self._get_integer, self._set_integer = getattr(dll, api.get_integer), getattr(dll, api.set_integer)
        for f in (self._get_real, self._set_real, self._get_integer, self._set_integer):
            f.restype = c_int  # arguments: C values made once (no argtypes, nothing to convert)
        self._do_step = getattr(dll, api.do_step)
        self._do_step.restype = c_int  # no argtypes either: the instance and the tail made once,
        self._step_head = c_void_p(self._c)  # the two times as c_double per call
        self._step_tail = self._step_arguments()

    def _step_arguments(self) -> tuple:
        from ctypes import c_int

        return (c_int(1),)  # noSetFMUStatePriorToCurrentPoint

    # -- logging -------------------------------------------------------------------
    def _make_callbacks(self):
        from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)

        # Not fmpy.logging.addLoggerProxy: it formats the printf-style message in C, but
        # keeps the Python logger in one global, so with several instances every message
        # would go to the last one created. The message is taken as it comes instead;
        # these FMUs pass no format arguments, so only "%%" needs undoing.
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._on_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return cb

    def _on_log(self, env, instance_name, status, category, message) -> None:
        self._keep(status, category, message.decode("utf-8", "replace").replace("%%", "%") if message else "")

    def _keep(self, status: int, category: bytes | None, text: str) -> None:
        cat = category.decode("utf-8", "replace") if category else None
        self.messages.append((status, cat, text))
        if status >= _ERROR:
            self._errors += 1
        elif status == _WARNING:
            log.warning("%s: %s", self.name, text)

    def _said(self, n: int) -> list[str]:
        """The warnings and errors logged since messages[n]."""
        return [m for s, _, m in self.messages[n:] if s >= _WARNING]

    def _fail(self, function: str, status: int, n: int, error: type[FMIError] = FMIError,
              detail: str = "") -> FMIError:
        """The exception for a failed call: its status (or "logged an error": pythonfmu's
        setters and exitInitializationMode cannot return an error status), then the messages."""
        if status >= _FATAL:
            self._fatal = True
        return error(self.name, function, status, self._said(n), detail)

    def _call(self, what: str, fn, *args, error: type[FMIError] = FMIError):
        """An fmpy call; raises ``error`` with the FMU's messages if it fails or logs an error."""
        from fmpy.fmi1 import FMICallException

        if self._fatal:
            raise CosimError(f"{self.name}: the FMU reported a fatal error before; it cannot be used any more")
        n, e = len(self.messages), self._errors
        try:
            result = fn(*args)
        except FMICallException as exc:
            raise self._fail(what, exc.status, n, error) from None
        if self._errors != e:
            raise self._fail(what, _OK, n, error)
        return result

    def _check(self, function: str, status: int, n: int, e: int, detail: str = "") -> None:
        if status > _WARNING or self._errors != e:
            raise self._fail(function, status, n, detail=detail)

    def _fmpy(self, c_name: str):
        """fmpy's method for an FMI function ("fmi2SetReal" -> setReal, "fmi3GetFMUState" -> getFMUState)."""
        name = c_name[4:]
        return getattr(self._fmu, name[0].lower() + name[1:])

    # -- Component -------------------------------------------------------------------
    def set_start_values(self, values: dict[str, Any]) -> None:
        self.check_names(list(values), ("parameter", "input"))
        api = self.API
        reals = {k: v for k, v in values.items() if self._types[k] == "Real"}
        ints = {k: v for k, v in values.items() if self._types[k] != "Real"}
        for k, v in ints.items():
            if self._types[k] not in api.integer_types:
                raise UsageError(f"{self.name}.{k} is a {self._types[k]}; only Real and Integer start values are set")
            if float(v) != int(float(v)):
                raise UsageError(f"{self.name}.{k} is an integer; got {v}")
        if reals:
            self._call(api.set_real, self._fmpy(api.set_real), [self._vr[k] for k in reals],
                       [float(v) for v in reals.values()], error=FMIUsageError)
        if ints:
            self._call(api.set_integer, self._fmpy(api.set_integer), [self._vr[k] for k in ints],
                       [int(float(v)) for v in ints.values()], error=FMIUsageError)

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        prefix = self.API.instantiate[:4]
        if self.API.setup:
            self._call(self.API.setup, self._fmu.setupExperiment, None, start_time, stop_time, error=FMIUsageError)
            self._call(f"{prefix}EnterInitializationMode", self._fmu.enterInitializationMode, error=FMIUsageError)
        else:
            self._call(f"{prefix}EnterInitializationMode", self._fmu.enterInitializationMode, None, start_time,
                       stop_time, error=FMIUsageError)
        self._initialized = True
        self._call(f"{prefix}ExitInitializationMode", self._fmu.exitInitializationMode, error=FMIUsageError)

    def refs(self, names: Sequence[str]) -> FMURefs:
        self.check_names(names)
        return FMURefs(names, self._vr, self._types, self._c, self.API.sized)

    def get(self, refs: FMURefs) -> list[float]:
        n, e = len(self.messages), self._errors
        if refs.all_real:
            status = self._get_real(*refs.real_args)
            if status > _WARNING or self._errors != e:
                raise self._fail(self.API.get_real, status, n)
            return refs.real_view.tolist()
        out = [0.0] * refs.n
        if refs.real_pos:
            self._check(self.API.get_real, self._get_real(*refs.real_args), n, e)
            for i, x in zip(refs.real_pos, refs.real_val):
                out[i] = x
        if refs.int_pos:
            self._check(self.API.get_integer, self._get_integer(*refs.int_args), n, e)
            for i, x in zip(refs.int_pos, refs.int_val):
                out[i] = float(x)
        return out

    def set(self, refs: FMURefs, values: Sequence[float]) -> None:
        n, e = len(self.messages), self._errors
        if refs.all_real:
            refs.real_pack.pack_into(refs.real_view, 0, *values)
            status = self._set_real(*refs.real_args)
            if status > _WARNING or self._errors != e:
                raise self._fail(self.API.set_real, status, n)
            return
        if refs.real_pos:
            buf = refs.real_val
            for k, i in enumerate(refs.real_pos):
                buf[k] = values[i]
            self._check(self.API.set_real, self._set_real(*refs.real_args), n, e)
        if refs.int_pos:
            buf = refs.int_val
            for k, i in enumerate(refs.int_pos):
                buf[k] = int(values[i])
            self._check(self.API.set_integer, self._set_integer(*refs.int_args), n, e)

    def do_step(self, t: float, dt: float) -> None:
        n, e = len(self.messages), self._errors
        status = self._do_step(self._step_head, c_double(t), c_double(dt), *self._step_tail)
        if status > _WARNING or self._errors != e:
            raise self._fail(self.API.do_step, status, n, detail=f"(t = {t:.9g} s, h = {dt:g} s)")
        self._after_step(t, dt)

    def _after_step(self, t: float, dt: float) -> None:
        """FMI 3.0: a step may ask to terminate or return early."""

    # -- state -------------------------------------------------------------------------
    def get_state(self) -> bytes:
        """The FMU's complete state, serialized (bytes: can be stored, or loaded into another instance)."""
        if not self.can_get_state:
            raise CosimError(f"component {self.name!r} ({self.path.name}) cannot save its state")
        api = self.API
        state = self._call(api.get_state, self._fmpy(api.get_state))
        try:
            return self._call(api.serialize, self._fmpy(api.serialize), state)
        finally:
            self._call(api.free_state, self._fmpy(api.free_state), state)

    def set_state(self, state: bytes) -> None:
        if not self.can_get_state:
            raise CosimError(f"component {self.name!r} ({self.path.name}) cannot restore a state")
        api = self.API
        handle = self._call(api.deserialize, self._fmpy(api.deserialize), bytes(state))
        try:
            self._call(api.set_state, self._fmpy(api.set_state), handle)
        finally:
            self._call(api.free_state, self._fmpy(api.free_state), handle)
        self._initialized = True

    # -- reset -------------------------------------------------------------------------
    def reset(self) -> None:
        """fmi2Reset / fmi3Reset: back to the instantiated state (every variable at its start
        value); then :meth:`set_start_values` and :meth:`initialize` again."""
        self._initialized = False
        self._call(self.API.reset, self._fmu.reset)

    # -- clean-up ----------------------------------------------------------------------
    def close(self) -> None:
        """Terminate, free the instance, unload and remove the extracted files; safe to call twice."""
        fmu, self._fmu = self._fmu, None
        try:
            if fmu is not None:
                try:
                    if self._instantiated and self._initialized and not self._fatal:
                        fmu.terminate()
                except Exception:  # closing must not mask the error that led here
                    pass
                finally:
                    if self._instantiated:
                        getattr(fmu, self.API.free_instance)(fmu.component)
                    fmu.freeLibrary()
        finally:
            self._instantiated = self._initialized = False
            if self._dir is not None:
                with signals.deferred():  # a signal waits until the extracted FMU is gone (the soak found one left)
                    shutil.rmtree(self._dir, ignore_errors=True)
                    self._dir = None

    def __enter__(self) -> "FMUComponent":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a last resort; call close()
        try:
            self.close()
        except BaseException:  # noqa: BLE001 - nothing may leave a finalizer (a signal's Stopped neither:
            pass  # it is recorded, and the front door says it and exits with its status)


# -- FMI 3.0 ------------------------------------------------------------------------------
class FMU3Component(FMUComponent):
    """An FMI 3.0 co-simulation FMU: :class:`FMUComponent` with FMI 3.0's table and the few
    calls whose arguments differ (fmpy's ``FMU3Slave``, its logger, fmi3DoStep's out-arguments).

    The master sees the same names, causalities and types as for FMI 2.0 (Float64 as
    "Real", Int32 as "Integer"); the independent variable ``time`` is not exchanged. The
    FMU runs in Step Mode without event mode or early return; a step that asks to
    terminate or returns early is an error here.
    """

    API = FMI3

    def _slave(self, md):
        from fmpy.fmi3 import FMU3Slave

        return FMU3Slave(guid=md.guid, unzipDirectory=str(self._dir), modelIdentifier=self.model_identifier,
                         instanceName=self.name)

    def _instantiate(self) -> None:
        self._fmu.instantiate(loggingOn=True, logMessage=self._on_log3)

    def _on_log3(self, env, status, category, message) -> None:
        self._keep(status, category, message.decode("utf-8", "replace") if message else "")  # not a printf format

    def _step_arguments(self) -> tuple:
        from ctypes import c_bool, pointer

        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        self._event, self._terminate, self._early = fmi3Boolean(), fmi3Boolean(), fmi3Boolean()
        self._last = fmi3Float64()
        # noSetFMUStatePriorToCurrentPoint False: a state may be set back; then the out-arguments
        return (c_bool(False), *(pointer(x) for x in (self._event, self._terminate, self._early, self._last)))

    def _after_step(self, t: float, dt: float) -> None:
        if self._terminate.value or self._early.value:
            raise CosimError(f"{self.name}: fmi3DoStep(t = {t:.9g} s, h = {dt:g} s) "
                             f"{'asked to terminate' if self._terminate.value else 'returned early'}")


def _start(v) -> Any:
    if v.start is None:
        return None
    kind = GENERIC_TYPES.get(v.type, v.type)
    if kind == "Real":
        return float(v.start)
    if kind in ("Integer", "Enumeration"):
        return int(v.start)
    if v.type == "Boolean":
        return v.start in (True, "true", "1")
    return v.start


def variables_of(md) -> dict[str, VariableInfo]:
    """The variables a master exchanges (all but FMI 3.0's ``time``), as the master names
    them, with their declared output dependencies and ranges, from a model description."""
    deps = {u.variable.name: (None if u.dependencies is None else tuple(d.name for d in u.dependencies))
            for u in md.outputs}
    return {v.name: VariableInfo(v.name, v.causality, GENERIC_TYPES.get(v.type, v.type), v.unit or "", _start(v),
                                 deps.get(v.name), v.description or "", _bound(getattr(v, "min", None)),
                                 _bound(getattr(v, "max", None)))
            for v in md.modelVariables if v.causality != "independent"}


def _bound(text) -> float | None:
    try:
        return None if text is None else float(text)
    except (TypeError, ValueError):
        return None


def _protect_fmpy() -> None:
    import fmpy

    signals.protect(Path(fmpy.__file__).parent)


def check_guid(path, md, name: str, label: str | None = None) -> bool:
    """Our FMUs record the GUID their code was built with: a modelDescription that does not
    match it belongs to another build (an archive put together from two). True for one of
    ours (it runs Python). ``path``: the FMU file or a file object of it (``label`` names it)."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            built = json.loads(z.read("resources/build_info.json")).get("guid")
    except (KeyError, ValueError, OSError, zipfile.BadZipFile):
        return False  # not one of ours: nothing recorded to check against
    token = md.guid if md.fmiVersion.startswith("2") else getattr(md, "instantiationToken", md.guid)
    if built and token != built:
        raise UsageError(f"{name}: {label or Path(path).name}'s modelDescription has the GUID {token}, but its code was built "
                         f"with {built}: the FMU mixes two builds; rebuild it (cosim build --force)")
    return True


# a signal never raises inside a callback an FMU's C library makes (ctypes would swallow it)
signals.protect(FMUComponent._on_log)
signals.protect(FMU3Component._on_log3)
