"""The one small interface through which the master knows its components.

An FMU (through fmpy), an in-process model (a :class:`fmus.models.ModelInstance`, the
same one the FMU slave wraps) and the hardware adapter all implement
:class:`Component`, so a system can swap one for another by configuration and the
master has one loop for all of them.
"""
from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Sequence

from fmus.models import MODELS, Model, ModelInstance
from fmus.models.errors import ModelError

from .errors import CosimError, UsageError

INT32 = (-2**31, 2**31 - 1)


@dataclass(frozen=True)
class VariableInfo:
    name: str
    causality: str  # parameter | input | output | local ...
    type: str  # Real | Integer | Boolean | String
    unit: str = ""
    start: Any = None
    depends_on: tuple[str, ...] | None = None  # outputs; None when not declared (assume all inputs)
    description: str = ""
    min: float | None = None  # the declared range (FMI min/max), if any
    max: float | None = None


class Component(ABC):
    """A co-simulation unit with named variables and a fixed-step do_step.

    A component whose device samples on its own clock (the hardware adapter) sets
    ``owns_clock`` and gives the master the cycle's I/O as explicit steps (ros2_control's
    read and write), never inside a get or a do_step: ``start_clock(t0) -> t0`` starts
    the device and takes its first sample; ``write()`` sends the command computed from
    the inputs just set; ``read() -> t`` waits for the next sample and returns its time
    (t0 + its sample number since the first times the step: later than one step on when
    samples were lost). The master then follows that clock (:mod:`.master`).
    """

    name: str
    variables: dict[str, VariableInfo]
    owns_clock: bool = False

    def inputs(self) -> list[str]:
        return [n for n, v in self.variables.items() if v.causality == "input"]

    def outputs(self) -> list[str]:
        return [n for n, v in self.variables.items() if v.causality == "output"]

    def dependencies(self, output: str) -> tuple[str, ...]:
        """Inputs the output depends on directly (all inputs when the component does not say)."""
        deps = self.variables[output].depends_on
        return tuple(self.inputs()) if deps is None else deps

    def check_value(self, name: str, value: Any) -> None:
        """A start value fits its variable's type: an Integer is whole and fits FMI's 32 bits
        (fmi2Integer would wrap it silently: 4294967308 arrives as 12)."""
        var = self.variables[name]
        if var.type in ("Integer", "Enumeration"):
            try:
                whole = float(value).is_integer()
            except (TypeError, ValueError, OverflowError):
                whole = False
            if not whole:
                raise UsageError(f"{self.name}.{name} is an integer; got {value}")
            if not INT32[0] <= int(float(value)) <= INT32[1]:
                raise UsageError(f"{self.name}.{name} = {value:g} does not fit a 32-bit FMI integer "
                                 f"[{INT32[0]}, {INT32[1]}]; give a value in its range")
        elif var.type == "Real":
            try:
                finite = math.isfinite(float(value))
            except (TypeError, ValueError):
                finite = False
            if not finite:
                raise UsageError(f"{self.name}.{name} = {value!r} must be a finite number")
        low, high = var.min, var.max
        if (low is not None and float(value) < low) or (high is not None and float(value) > high):
            unit = f" {var.unit}" if var.unit and var.unit != "1" else ""
            raise UsageError(f"{self.name}.{name} = {float(value):g}{unit} is out of its declared range "
                             f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]")

    def check_names(self, names: Sequence[str], causalities: Sequence[str] | None = None) -> None:
        for n in names:
            v = self.variables.get(n)
            if v is None:
                raise UsageError(f"component {self.name!r} has no variable {n!r}; "
                                 f"known: {', '.join(sorted(self.variables))}")
            if causalities and v.causality not in causalities:
                raise UsageError(f"{self.name}.{n} is a {v.causality}; expected {' or '.join(causalities)}")

    @abstractmethod
    def set_start_values(self, values: dict[str, Any]) -> None:
        """Parameters and start values, before initialization."""

    @abstractmethod
    def initialize(self, start_time: float, stop_time: float | None) -> None: ...

    @abstractmethod
    def refs(self, names: Sequence[str]) -> Any:
        """An opaque handle for a list of variable names, for fast get/set."""

    @abstractmethod
    def get(self, refs: Any) -> list[float]: ...

    @abstractmethod
    def set(self, refs: Any, values: Sequence[float]) -> None: ...

    @abstractmethod
    def do_step(self, t: float, dt: float) -> None: ...

    def get_state(self) -> Any:
        raise CosimError(f"component {self.name!r} cannot save its state")

    def set_state(self, state: Any) -> None:
        raise CosimError(f"component {self.name!r} cannot restore a state")

    def close(self) -> None:
        """Terminate and free; safe to call twice."""


class ModelComponent(Component):
    """An in-process model: the same :class:`ModelInstance` the FMU slave wraps, without FMI.

    ``model`` is a model class or its identifier (``"BallScrewPlant"``).
    """

    def __init__(self, name: str, model: type[Model] | str):
        if isinstance(model, str):
            try:
                model = MODELS[model]
            except KeyError:
                raise UsageError(f"unknown model {model!r}; known: {', '.join(MODELS)}") from None
        self.name = name
        self.instance = ModelInstance(model)
        self.variables = {
            v.name: VariableInfo(v.name, v.causality, v.type, v.unit, v.start,
                                 v.depends_on if v.causality == "output" else None, v.description)
            for v in self.instance.variables
        }

    @property
    def model(self) -> Model | None:
        """The model, once initialized."""
        return self.instance.model

    def set_start_values(self, values: dict[str, Any]) -> None:
        self.check_names(list(values), ("parameter", "input"))
        index = self.instance.index
        try:
            for k, v in values.items():
                if self.variables[k].type == "Integer":
                    if float(v) != int(float(v)):
                        raise UsageError(f"{self.name}.{k} is an integer; got {v}")
                    v = int(float(v))
                else:
                    v = float(v)
                self.instance.set(index[k], v)
        except ModelError as exc:
            raise UsageError(f"{self.name}: {exc}") from None

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        try:
            self.instance.initialize(start_time)
        except ModelError as exc:
            raise UsageError(f"{self.name}: {exc}") from None

    def refs(self, names: Sequence[str]) -> tuple[int, ...]:
        self.check_names(names)
        return tuple(self.instance.index[n] for n in names)

    def get(self, refs):
        return self.instance.get_many(refs)

    def set(self, refs, values):
        self.instance.set_many(refs, values)

    def do_step(self, t, dt):
        self.instance.do_step(t, dt)

    def get_state(self):
        return json.loads(json.dumps(self.instance.state()))

    def set_state(self, state):
        self.instance.load_state(state)
