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
from ctypes import byref
from pathlib import Path
from typing import Any, Sequence

from . import signals
from .components import Component, VariableInfo
from .errors import CosimError, FMIError, FMIUsageError, UsageError

__all__ = ["FMUComponent", "FMU3Component", "FMURefs", "fmi_version", "variables_of", "check_guid"]

log = logging.getLogger(__name__)


def _protect_fmpy() -> None:
    import fmpy

    signals.protect(Path(fmpy.__file__).parent)

_OK, _WARNING, _DISCARD, _ERROR, _FATAL = range(5)


class FMURefs:
    """Value references of some variables, with the C arrays to pass them (made once)."""

    __slots__ = ("names", "real_pos", "int_pos", "real_vr", "real_val", "int_vr", "int_val", "n", "all_real")

    def __init__(self, names: Sequence[str], vr: dict[str, int], types: dict[str, str]):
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


#: FMI 3.0 types as the master names them (FMI 2.0's): the exchange is in float64 and int32
GENERIC_TYPES = {"Float64": "Real", "Int32": "Integer"}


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
    """One instance of an FMU file (FMI 2.0 co-simulation; FMI 3.0: :class:`FMU3Component`).

    Parameters
    ----------
    name : str
        Instance name in the system (e.g. ``"plant"``).
    path : str or Path
        The ``.fmu`` file.
    """

    FMI_VERSION = "2.0"

    def __new__(cls, name: str, path: str | Path):
        if cls is FMUComponent and fmi_version(path).startswith("3."):
            cls = FMU3Component
        return super().__new__(cls)

    def __init__(self, name: str, path: str | Path):
        from fmpy import read_model_description

        _protect_fmpy()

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
        if md.fmiVersion != self.FMI_VERSION or md.coSimulation is None:
            raise UsageError(f"{name}: {self.path} is not an FMI {self.FMI_VERSION} co-simulation FMU "
                             f"(FMI {md.fmiVersion})")
        self.model_description = md
        self.model_identifier = md.coSimulation.modelIdentifier
        check_guid(self.path, md, name)
        # fmpy reads FMI 3.0's canGetAndSetFMUState / canSerializeFMUState into these too
        self.can_get_state = bool(md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate)
        self.variables = variables_of(md)
        exchanged = [v for v in md.modelVariables if v.causality != "independent"]
        self._vr = {v.name: v.valueReference for v in exchanged}
        self._types = {v.name: GENERIC_TYPES.get(v.type, v.type) for v in exchanged}
        try:
            self._dir = Path(tempfile.mkdtemp(prefix=f"fmu_{self.model_identifier}_"))
            signals.protect(self._dir)  # no exception from a signal inside this FMU's own Python code
            self._open(md)
        except BaseException:
            self.close()
            raise

    def _open(self, md) -> None:
        """Extract, load and instantiate (logging on), and bind the hot C functions."""
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave

        try:
            extract(str(self.path), self._dir)
            self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(self._dir),
                                  modelIdentifier=self.model_identifier, instanceName=self.name)
        except Exception as exc:  # fmpy raises plain Exception (no binary for this platform, ...)
            raise UsageError(f"{self.name}: {self.path.name} cannot be loaded here: {exc}") from None
        self._callbacks = self._make_callbacks()
        n = len(self.messages)
        try:
            self._fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception:
            raise FMIError(self.name, "fmi2Instantiate", _FATAL, self._said(n),
                           text=f"instantiating {self.path.name} failed") from None
        self._instantiated = True
        dll = self._fmu.dll
        self._c = self._fmu.component
        self._get_real, self._set_real = dll.fmi2GetReal, dll.fmi2SetReal
        self._get_integer, self._set_integer = dll.fmi2GetInteger, dll.fmi2SetInteger
        self._do_step = dll.fmi2DoStep

    # -- logging -------------------------------------------------------------------
    def _make_callbacks(self):
        from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)

        # Not fmpy.logging.addLoggerProxy: it formats the printf-style message in C, but
        # keeps the Python logger in one global, so with several instances every message
        # would go to the last one created. The message is taken as it comes instead;
        # pythonfmu FMUs pass no format arguments, so only "%%" needs undoing.
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._on_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return cb

    def _on_log(self, env, instance_name, status, category, message) -> None:
        text = message.decode("utf-8", "replace").replace("%%", "%") if message else ""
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

    # -- Component -------------------------------------------------------------------
    def set_start_values(self, values: dict[str, Any]) -> None:
        self.check_names(list(values), ("parameter", "input"))
        reals = {k: v for k, v in values.items() if self._types[k] == "Real"}
        ints = {k: v for k, v in values.items() if self._types[k] != "Real"}
        for k, v in ints.items():
            if self._types[k] not in ("Integer", "Enumeration"):
                raise UsageError(f"{self.name}.{k} is a {self._types[k]}; only Real and Integer start values are set")
            if float(v) != int(float(v)):
                raise UsageError(f"{self.name}.{k} is an integer; got {v}")
        if reals:
            self._call("fmi2SetReal", self._fmu.setReal, [self._vr[k] for k in reals],
                       [float(v) for v in reals.values()], error=FMIUsageError)
        if ints:
            self._call("fmi2SetInteger", self._fmu.setInteger, [self._vr[k] for k in ints],
                       [int(float(v)) for v in ints.values()], error=FMIUsageError)

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        self._call("fmi2SetupExperiment", self._fmu.setupExperiment, None, start_time, stop_time, error=FMIUsageError)
        self._call("fmi2EnterInitializationMode", self._fmu.enterInitializationMode, error=FMIUsageError)
        self._initialized = True
        self._call("fmi2ExitInitializationMode", self._fmu.exitInitializationMode, error=FMIUsageError)

    def refs(self, names: Sequence[str]) -> FMURefs:
        self.check_names(names)
        return FMURefs(names, self._vr, self._types)

    def get(self, refs: FMURefs) -> list[float]:
        n, e = len(self.messages), self._errors
        if refs.all_real:
            status = self._get_real(self._c, refs.real_vr, refs.n, refs.real_val)
            if status > _WARNING or self._errors != e:
                raise self._fail("fmi2GetReal", status, n)
            return refs.real_val[:]
        out = [0.0] * refs.n
        if refs.real_pos:
            self._check("fmi2GetReal", self._get_real(self._c, refs.real_vr, len(refs.real_pos), refs.real_val), n, e)
            for i, x in zip(refs.real_pos, refs.real_val):
                out[i] = x
        if refs.int_pos:
            self._check("fmi2GetInteger", self._get_integer(self._c, refs.int_vr, len(refs.int_pos), refs.int_val), n, e)
            for i, x in zip(refs.int_pos, refs.int_val):
                out[i] = float(x)
        return out

    def set(self, refs: FMURefs, values: Sequence[float]) -> None:
        n, e = len(self.messages), self._errors
        if refs.all_real:
            buf = refs.real_val
            buf[:] = values
            status = self._set_real(self._c, refs.real_vr, refs.n, buf)
            if status > _WARNING or self._errors != e:
                raise self._fail("fmi2SetReal", status, n)
            return
        if refs.real_pos:
            buf = refs.real_val
            for k, i in enumerate(refs.real_pos):
                buf[k] = values[i]
            self._check("fmi2SetReal", self._set_real(self._c, refs.real_vr, len(refs.real_pos), buf), n, e)
        if refs.int_pos:
            buf = refs.int_val
            for k, i in enumerate(refs.int_pos):
                buf[k] = int(values[i])
            self._check("fmi2SetInteger", self._set_integer(self._c, refs.int_vr, len(refs.int_pos), buf), n, e)

    def do_step(self, t: float, dt: float) -> None:
        n, e = len(self.messages), self._errors
        status = self._do_step(self._c, t, dt, 1)
        if status > _WARNING or self._errors != e:
            raise self._fail("fmi2DoStep", status, n, detail=f"(t = {t:.9g} s, h = {dt:g} s)")

    # -- state -------------------------------------------------------------------------
    def get_state(self) -> bytes:
        """The FMU's complete state, serialized (bytes: can be stored, or loaded into another instance)."""
        if not self.can_get_state:
            raise CosimError(f"component {self.name!r} ({self.path.name}) cannot save its state")
        state = self._call("fmi2GetFMUstate", self._fmu.getFMUstate)
        try:
            return self._call("fmi2SerializeFMUstate", self._fmu.serializeFMUstate, state)
        finally:
            self._call("fmi2FreeFMUstate", self._fmu.freeFMUstate, state)

    def set_state(self, state: bytes) -> None:
        if not self.can_get_state:
            raise CosimError(f"component {self.name!r} ({self.path.name}) cannot restore a state")
        handle = self._call("fmi2DeSerializeFMUstate", self._fmu.deSerializeFMUstate, bytes(state))
        try:
            self._call("fmi2SetFMUstate", self._fmu.setFMUstate, handle)
        finally:
            self._call("fmi2FreeFMUstate", self._fmu.freeFMUstate, handle)
        self._initialized = True

    # -- reset -------------------------------------------------------------------------
    def reset(self) -> None:
        """fmi2Reset: back to the instantiated state (every variable at its start value);
        then :meth:`set_start_values` and :meth:`initialize` again."""
        self._initialized = False
        self._call("fmi2Reset", self._fmu.reset)

    # -- clean-up ----------------------------------------------------------------------
    def _free_instance(self, fmu) -> None:
        fmu.fmi2FreeInstance(fmu.component)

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
                        self._free_instance(fmu)
                    fmu.freeLibrary()
        finally:
            self._instantiated = self._initialized = False
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None

    def __enter__(self) -> "FMUComponent":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a last resort; call close()
        try:
            self.close()
        except Exception:
            pass


# -- FMI 3.0 ------------------------------------------------------------------------------
class FMU3Component(FMUComponent):
    """One instance of an FMI 3.0 co-simulation FMU file: the twin of :class:`FMUComponent`.

    fmpy's ``FMU3Slave`` loads it; the hot calls go straight to ``fmi3GetFloat64`` /
    ``fmi3SetFloat64`` / ``fmi3DoStep`` with the arrays of :meth:`refs`. The master sees
    the same names, causalities and types as for FMI 2.0 (Float64 as "Real", Int32 as
    "Integer"); the independent variable ``time`` is not exchanged. An FMI 3.0 logger
    takes the message as it is (no printf format). The FMU runs in Step Mode without
    event mode or early return; a step that asks to terminate or returns early is an
    error here.
    """

    FMI_VERSION = "3.0"

    def _open(self, md) -> None:
        from fmpy import extract
        from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64

        try:
            extract(str(self.path), self._dir)
            self._fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(self._dir),
                                  modelIdentifier=self.model_identifier, instanceName=self.name)
        except Exception as exc:  # fmpy raises plain Exception (no binary for this platform, ...)
            raise UsageError(f"{self.name}: {self.path.name} cannot be loaded here: {exc}") from None
        n = len(self.messages)
        try:
            self._fmu.instantiate(loggingOn=True, logMessage=self._on_log3)
        except Exception:
            raise FMIError(self.name, "fmi3InstantiateCoSimulation", _FATAL, self._said(n),
                           text=f"instantiating {self.path.name} failed") from None
        self._instantiated = True
        dll = self._fmu.dll
        self._c = self._fmu.component
        self._get_real, self._set_real = dll.fmi3GetFloat64, dll.fmi3SetFloat64
        self._get_integer, self._set_integer = dll.fmi3GetInt32, dll.fmi3SetInt32
        self._do_step = dll.fmi3DoStep
        # fmi3DoStep's out-arguments, made once
        self._event, self._terminate, self._early = fmi3Boolean(), fmi3Boolean(), fmi3Boolean()
        self._last = fmi3Float64()
        self._step_out = (byref(self._event), byref(self._terminate), byref(self._early), byref(self._last))

    def _on_log3(self, env, status, category, message) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        cat = category.decode("utf-8", "replace") if category else None
        self.messages.append((status, cat, text))
        if status >= _ERROR:
            self._errors += 1
        elif status == _WARNING:
            log.warning("%s: %s", self.name, text)

    # -- Component -------------------------------------------------------------------
    def set_start_values(self, values) -> None:
        self.check_names(list(values), ("parameter", "input"))
        reals = {k: v for k, v in values.items() if self._types[k] == "Real"}
        ints = {k: v for k, v in values.items() if self._types[k] != "Real"}
        for k, v in ints.items():
            if self._types[k] != "Integer":
                raise UsageError(f"{self.name}.{k} is a {self._types[k]}; only Float64 and Int32 start values are set")
            if float(v) != int(float(v)):
                raise UsageError(f"{self.name}.{k} is an integer; got {v}")
        if reals:
            self._call("fmi3SetFloat64", self._fmu.setFloat64, [self._vr[k] for k in reals],
                       [float(v) for v in reals.values()], error=FMIUsageError)
        if ints:
            self._call("fmi3SetInt32", self._fmu.setInt32, [self._vr[k] for k in ints],
                       [int(float(v)) for v in ints.values()], error=FMIUsageError)

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        self._call("fmi3EnterInitializationMode", self._fmu.enterInitializationMode, None, start_time, stop_time,
                   error=FMIUsageError)
        self._initialized = True
        self._call("fmi3ExitInitializationMode", self._fmu.exitInitializationMode, error=FMIUsageError)

    def refs(self, names: Sequence[str]) -> FMURefs:
        self.check_names(names)
        return FMURefs(names, self._vr, self._types)  # fmi3ValueReference, Float64, Int32: the same C types

    def get(self, refs: FMURefs) -> list[float]:
        n, e = len(self.messages), self._errors
        if refs.all_real:
            status = self._get_real(self._c, refs.real_vr, refs.n, refs.real_val, refs.n)
            if status > _WARNING or self._errors != e:
                raise self._fail("fmi3GetFloat64", status, n)
            return refs.real_val[:]
        out = [0.0] * refs.n
        nr, ni = len(refs.real_pos), len(refs.int_pos)
        if nr:
            self._check("fmi3GetFloat64", self._get_real(self._c, refs.real_vr, nr, refs.real_val, nr), n, e)
            for i, x in zip(refs.real_pos, refs.real_val):
                out[i] = x
        if ni:
            self._check("fmi3GetInt32", self._get_integer(self._c, refs.int_vr, ni, refs.int_val, ni), n, e)
            for i, x in zip(refs.int_pos, refs.int_val):
                out[i] = float(x)
        return out

    def set(self, refs: FMURefs, values: Sequence[float]) -> None:
        n, e = len(self.messages), self._errors
        if refs.all_real:
            buf = refs.real_val
            buf[:] = values
            status = self._set_real(self._c, refs.real_vr, refs.n, buf, refs.n)
            if status > _WARNING or self._errors != e:
                raise self._fail("fmi3SetFloat64", status, n)
            return
        nr, ni = len(refs.real_pos), len(refs.int_pos)
        if nr:
            buf = refs.real_val
            for k, i in enumerate(refs.real_pos):
                buf[k] = values[i]
            self._check("fmi3SetFloat64", self._set_real(self._c, refs.real_vr, nr, buf, nr), n, e)
        if ni:
            buf = refs.int_val
            for k, i in enumerate(refs.int_pos):
                buf[k] = int(values[i])
            self._check("fmi3SetInt32", self._set_integer(self._c, refs.int_vr, ni, buf, ni), n, e)

    def do_step(self, t: float, dt: float) -> None:
        n, e = len(self.messages), self._errors
        status = self._do_step(self._c, t, dt, False, *self._step_out)  # False: a state may be set back
        if status > _WARNING or self._errors != e:
            raise self._fail("fmi3DoStep", status, n, detail=f"(t = {t:.9g} s, h = {dt:g} s)")
        if self._terminate.value or self._early.value:
            raise CosimError(f"{self.name}: fmi3DoStep(t = {t:.9g} s, h = {dt:g} s) "
                             f"{'asked to terminate' if self._terminate.value else 'returned early'}")

    # -- state -------------------------------------------------------------------------
    def get_state(self) -> bytes:
        if not self.can_get_state:
            raise CosimError(f"component {self.name!r} ({self.path.name}) cannot save its state")
        state = self._call("fmi3GetFMUState", self._fmu.getFMUState)
        try:
            return self._call("fmi3SerializeFMUState", self._fmu.serializeFMUState, state)
        finally:
            self._call("fmi3FreeFMUState", self._fmu.freeFMUState, state)

    def set_state(self, state: bytes) -> None:
        if not self.can_get_state:
            raise CosimError(f"component {self.name!r} ({self.path.name}) cannot restore a state")
        handle = self._call("fmi3DeserializeFMUState", self._fmu.deserializeFMUState, bytes(state))
        try:
            self._call("fmi3SetFMUState", self._fmu.setFMUState, handle)
        finally:
            self._call("fmi3FreeFMUState", self._fmu.freeFMUState, handle)
        self._initialized = True

    # -- reset and clean-up ------------------------------------------------------------
    def reset(self) -> None:
        """fmi3Reset: back to the instantiated state; then start values and initialize again."""
        self._initialized = False
        self._call("fmi3Reset", self._fmu.reset)

    def _free_instance(self, fmu) -> None:
        fmu.fmi3FreeInstance(fmu.component)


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


def check_guid(path, md, name: str, label: str | None = None) -> None:
    """Our FMUs record the GUID their code was built with: a modelDescription that does not
    match it belongs to another build (an archive put together from two). ``path``: the
    FMU file or a file object of it (``label`` names it then)."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            built = json.loads(z.read("resources/build_info.json")).get("guid")
    except (KeyError, ValueError, OSError, zipfile.BadZipFile):
        return  # not one of ours: nothing recorded to check against
    token = md.guid if md.fmiVersion.startswith("2") else getattr(md, "instantiationToken", md.guid)
    if built and token != built:
        raise UsageError(f"{name}: {label or Path(path).name}'s modelDescription has the GUID {token}, but its code was built "
                         f"with {built}: the FMU mixes two builds; rebuild it (cosim build --force)")


# a signal never raises inside a callback an FMU's C library makes (ctypes would swallow it)
signals.protect(FMUComponent._on_log)
signals.protect(FMU3Component._on_log3)
