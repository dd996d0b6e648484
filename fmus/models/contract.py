"""The one contract every model implements (in the spirit of python-control's
``update``/``output`` functions and scipy's OdeSolver: the base does the bookkeeping,
a subclass only the math).

A model declares, once, as class attributes:

- ``identifier`` (its FMI model identifier) and ``description``;
- ``Params``: its params record (:mod:`.params`), the source of its parameters;
- ``inputs`` and ``outputs``: tuples of :class:`Variable` with name, SI unit, meaning,
  start value and, for an output, the inputs it depends on directly (``depends_on``);
- optionally ``interface``: an :class:`Interface` it offers (e.g. the plant's, which the
  hardware adapter offers too); the class is checked to declare each of its variables.

and implements the math as

- ``_output(t, u) -> Outputs``: the outputs at time t for inputs u, changing no state;
- ``_update(t, u, dt)``: advance the state from t to t + dt with u held (zero-order hold);
- ``_reset()``, ``_get_state() -> dict`` and ``_set_state(dict)``;
- optionally ``_retune(params)``: take new values of the tunable parameters between
  steps (default: rebuild from them, keeping the state).

The base owns the clock: :attr:`Model.t` is the time the state belongs to, set at
construction (``start_time``) and moved by :meth:`update` only, to the time the caller
(the master) gives. ``u`` is a sequence of floats in the order of ``inputs``;
``Model.Inputs`` and ``Model.Outputs`` are named tuples made from the declarations.

The FMU slave, the master's in-process component and the hardware adapter all adapt
this contract (through :class:`.instance.ModelInstance`); nothing else declares a
model's variables.
"""
from __future__ import annotations

import dataclasses
import math
from collections import namedtuple
from typing import Any, ClassVar, Sequence

from .errors import InputError, ParameterError, StateError
from .paper import STEP
from .params import Params

__all__ = ["Variable", "Input", "Output", "Interface", "Model"]


@dataclasses.dataclass(frozen=True)
class Variable:
    """One variable of a model as the outside sees it (an FMI ScalarVariable)."""

    name: str
    causality: str  # "parameter", "input" or "output"
    unit: str
    description: str
    start: float = 0.0
    type: str = "Real"  # "Real" or "Integer"
    depends_on: tuple[str, ...] = ()  # outputs: inputs with direct feedthrough
    range: str = ""  # parameters: allowed range, for documentation


def Input(name: str, unit: str, description: str, start: float = 0.0) -> Variable:  # noqa: N802
    """Declare an input (Real)."""
    return Variable(name, "input", unit, description, start)


def Output(name: str, unit: str, description: str, depends_on: tuple[str, ...] = ()) -> Variable:  # noqa: N802
    """Declare an output (Real); ``depends_on`` lists the inputs it depends on directly."""
    return Variable(name, "output", unit, description, 0.0, depends_on=tuple(depends_on))


@dataclasses.dataclass(frozen=True)
class Interface:
    """Inputs and outputs that several models offer, declared once, so that one can take
    another's place (the plant's interface: the plant model, the hardware adapter) and a
    component that drives them knows what to connect (the identification's driver)."""

    name: str
    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.outputs)

    def output(self, name: str) -> Variable:
        """The declared output ``name`` (for a model that lists it among its own)."""
        return next(v for v in self.outputs if v.name == name)

    def readers(self) -> tuple[Variable, ...]:
        """The outputs as the inputs of a component that reads them (same names and units)."""
        return tuple(Input(v.name, v.unit, v.description) for v in self.outputs)

    def missing_from(self, model: type["Model"]) -> list[str]:
        """What of this interface ``model`` does not declare as this interface does."""
        have = {(v.name, v.causality, v.unit) for v in model.inputs + model.outputs}
        return [v.name for v in self.inputs + self.outputs if (v.name, v.causality, v.unit) not in have]


class Model:
    """Base of the four models: declarations, clock, input checks and state framing."""

    identifier: ClassVar[str]
    description: ClassVar[str]
    Params: ClassVar[type[Params]]
    inputs: ClassVar[tuple[Variable, ...]] = ()
    outputs: ClassVar[tuple[Variable, ...]] = ()
    interface: ClassVar[Interface | None] = None
    Inputs: ClassVar[type]
    Outputs: ClassVar[type]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "inputs" in cls.__dict__ or "outputs" in cls.__dict__:
            names = [v.name for v in cls.inputs]
            for v in cls.outputs:
                unknown = set(v.depends_on) - set(names)
                if unknown:
                    raise TypeError(f"{cls.__name__}.{v.name} depends on {sorted(unknown)}, which are not inputs")
            defaults = [v.start for v in cls.inputs]
            cls.Inputs = namedtuple(f"{cls.__name__}Inputs", names, defaults=defaults)
            cls.Outputs = namedtuple(f"{cls.__name__}Outputs", [v.name for v in cls.outputs])
        if cls.interface is not None and cls.interface.missing_from(cls):
            raise TypeError(f"{cls.__name__} offers the {cls.interface.name} interface but does not declare "
                            f"{', '.join(cls.interface.missing_from(cls))} as it does")

    def __init__(self, params: Params | None = None, *, start_time: float = 0.0, step: float = STEP):
        if params is None:
            params = self.Params()
        elif not isinstance(params, self.Params):
            raise TypeError(f"{type(self).__name__} takes {self.Params.__name__}, not {type(params).__name__}")
        if not (step > 0.0 and math.isfinite(step)):
            raise InputError(f"{self.identifier}: step {step} s must be positive and finite")
        self.params = params
        self.nominal_step = float(step)  # the communication step expected (for discretizations made up front)
        self.t = float(start_time)
        self._reset()

    # -- the contract ----------------------------------------------------------------
    def output(self, t: float, u: Sequence[float] = ()):
        """The outputs (an ``Outputs`` tuple) at time t for inputs u; no state changes."""
        self._check_inputs(u)
        return self._output(t, u)

    def update(self, t: float, u: Sequence[float], dt: float) -> None:
        """Advance the state from t to t + dt with the inputs u held."""
        self._check_inputs(u)
        self.advance(t, u, dt)

    def advance(self, t: float, u: Sequence[float], dt: float) -> None:
        """:meth:`update` for an adapter that has checked the inputs already (every value
        finite, as many as declared): :class:`.instance.ModelInstance` checks each input
        when it is set."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise InputError(f"{self.identifier}: step size {dt} s must be positive and finite")
        self.t = t
        self._update(t, u, dt)
        self.t = t + dt

    def reset(self, start_time: float = 0.0) -> None:
        """Back to the initial state at ``start_time``."""
        self.t = float(start_time)
        self._reset()

    def retune(self, params: Params) -> None:
        """Take new values of tunable parameters between two steps; the state is kept.

        ``params`` may differ from the current record only in parameters declared
        ``tunable`` (:func:`.params.param`); anything else raises ParameterError.
        """
        if not isinstance(params, self.Params):
            raise TypeError(f"{type(self).__name__} takes {self.Params.__name__}, not {type(params).__name__}")
        old, new = self.params.flat(), params.flat()
        specs = self.Params.flat_params()
        fixed = [k for k in new if new[k] != old[k] and not specs[k].spec.tunable]
        if fixed:
            raise ParameterError(f"{self.identifier}: parameter {', '.join(fixed)} is fixed after initialization; "
                                 "only tunable parameters can change between steps")
        self._retune(params)

    def state(self) -> dict:
        """Every piece of internal state, as plain JSON-safe values (floats round-trip)."""
        return {"model": self.identifier, "t": self.t, "state": self._get_state()}

    def load_state(self, state: dict) -> None:
        """Restore a :meth:`state` (bit-identically)."""
        if state.get("model") != self.identifier:
            raise StateError(f"a state of {state.get('model')!r} cannot be loaded into {self.identifier}")
        self.t = float(state["t"])
        self._set_state(state["state"])

    @classmethod
    def variables(cls) -> tuple[Variable, ...]:
        """Parameters (flat names), inputs and outputs, in that order: the FMU's table."""
        params = tuple(
            Variable(fp.name, "parameter", fp.spec.unit, fp.spec.description, fp.default,
                     "Integer" if fp.spec.integer else "Real", range=fp.spec.range_text())
            for fp in cls.Params.flat_params().values()
        )
        return params + cls.inputs + cls.outputs

    # -- for subclasses ----------------------------------------------------------------
    def _check_inputs(self, u: Sequence[float]) -> None:
        if len(u) != len(self.inputs):
            raise InputError(f"{self.identifier} takes {len(self.inputs)} inputs "
                             f"({', '.join(v.name for v in self.inputs) or 'none'}); got {len(u)}")
        s = sum(u)  # NaN if any entry is NaN or inf (or entries of both signs)
        if s - s != 0.0:
            for var, value in zip(self.inputs, u):
                if not math.isfinite(value):
                    raise InputError(f"{self.identifier}: input {var.name} = {value} is not finite; "
                                     "check the component that drives it")

    def _reset(self) -> None:
        raise NotImplementedError

    def _output(self, t: float, u: Sequence[float]):
        raise NotImplementedError

    def _update(self, t: float, u: Sequence[float], dt: float) -> None:
        raise NotImplementedError

    def _retune(self, params: Params) -> None:
        """Default: rebuild everything derived from the parameters, keeping the state.

        The state goes through ``_get_state``/``_set_state`` (exact, as for a rollback),
        and ``_reset`` recomputes whatever a model caches from its parameters (the
        controller's bounds and memo, the estimator's learning flag), so no model has to
        know which of its parameters were tuned. A model whose caches do not depend on
        its tunable parameters may override this with ``self.params = params``.
        """
        state = self._get_state()
        self.params = params
        self._reset()
        self._set_state(state)

    def _get_state(self) -> dict:
        return {}

    def _set_state(self, state: dict) -> None:
        if state:
            raise StateError(f"{self.identifier} has no internal state to load")
