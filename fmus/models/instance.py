"""A model behind its table of variables: what every adapter of the contract drives.

:class:`ModelInstance` holds one model class's variables (parameters by flat name,
inputs, outputs, in the order of :meth:`.contract.Model.variables`, which is also the
FMU's value-reference order), the parameter and input values set so far, and, after
:meth:`ModelInstance.initialize`, the model built from them. It is generic: nothing
here knows a particular model, and no model's state is copied anywhere.

Outputs are computed when read, once: the whole output vector comes from one
``model.output(t, u)`` call and stays valid until the state changes (a step, a
restored state) or an input the output depends on changes value. So a master that
reads the state outputs, sets the inputs, then reads the feedthrough outputs pays for
one evaluation per step (per change of the inputs the outputs depend on).

The pythonfmu slave (fmus/slaves/model_slave.py), the master's in-process component
(orchestrator.cosim.components) and the hardware adapter use this class.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from .contract import Model
from .errors import InputError, ModelError, ParameterError, StateError

__all__ = ["ModelInstance"]


class ModelInstance:
    """One instance of a model class, addressed by variable index or name."""

    def __init__(self, model_class: type[Model], factory=None):
        """``factory(params, start_time=...)`` builds the model (default: the class itself;
        the hardware adapter passes one that binds its device)."""
        self.model_class = model_class
        self._factory = factory or model_class
        self.identifier = model_class.identifier
        self.variables = model_class.variables()
        self.index = {v.name: i for i, v in enumerate(self.variables)}
        self._params = list(model_class.Params.flat_params())
        self._n_par = len(self._params)
        self._n_in = len(model_class.inputs)
        self._first_output = self._n_par + self._n_in
        inputs = [v.name for v in model_class.inputs]
        # output j depends on inputs deps[j]; input k affects outputs affects[k]
        self._affects = [[j for j, o in enumerate(model_class.outputs) if name in o.depends_on] for name in inputs]
        self.model: Model | None = None
        self._plans: dict[tuple[int, ...], tuple[int, ...] | None] = {}  # get_many: indices -> output positions
        self.reset()

    # -- life cycle --------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the instantiated state: every variable at its start value, no model."""
        self.parameters: dict[str, Any] = {v.name: v.start for v in self.variables[:self._n_par]}
        self.u: list[float] = [v.start for v in self.model_class.inputs]
        self.model = None
        self._y: Sequence[float] | None = None
        self._valid = [False] * len(self.model_class.outputs)

    @property
    def initialized(self) -> bool:
        return self.model is not None

    def params(self):
        """The params record of the current parameter values (validated)."""
        return self.model_class.Params.from_flat(self.parameters)

    def initialize(self, start_time: float = 0.0) -> None:
        """Build the model from the parameters (raises ParameterError) at ``start_time``."""
        self.model = self._factory(self.params(), start_time=start_time)
        self._invalidate()

    def do_step(self, t: float, dt: float) -> None:
        """Advance the model from t to t + dt with the inputs set now."""
        if self.model is None:
            raise ModelError(f"{self.identifier}: a step before initialization")
        self.model.advance(t, self.u, dt)  # the inputs were checked when set
        self._invalidate()

    def _invalidate(self) -> None:
        self._valid = [False] * len(self._valid)

    def invalidate(self) -> None:
        """The model's state changed outside a step (the hardware adapter took a sample):
        its outputs are computed again when next read."""
        self._invalidate()

    # -- variables ------------------------------------------------------------------------
    def get(self, i: int) -> float:
        """The value of variable i (an output is computed if its value is not current)."""
        j = i - self._first_output
        if j >= 0:
            if not self._valid[j]:
                if self.model is None:
                    return self.variables[i].start  # outputs before initialization: their start
                self._y = self.model._output(self.model.t, self.u)  # the inputs were checked when set
                self._valid = [True] * len(self._valid)
            return self._y[j]
        if i >= self._n_par:
            return self.u[i - self._n_par]
        return self.parameters[self._params[i]]

    def get_many(self, indices: Sequence[int]) -> list[float]:
        """The values of several variables (outputs computed at most once)."""
        key = indices if type(indices) is tuple else tuple(indices)
        plan = self._plans.get(key, False)
        if plan is False:
            plan = self._plans[key] = self._plan_reads(key)
        if plan is not None and self.model is not None:  # outputs only: the hot path
            valid = self._valid
            for j in plan:
                if not valid[j]:
                    self._y = self.model._output(self.model.t, self.u)  # the inputs were checked when set
                    self._valid = [True] * len(valid)
                    break
            y = self._y
            return [y[j] for j in plan]
        get = self.get
        return [get(i) for i in indices]

    def _plan_reads(self, indices: Sequence[int]) -> tuple[int, ...] | None:
        first = self._first_output
        if all(i >= first for i in indices) and all(i < len(self.variables) for i in indices):
            return tuple(i - first for i in indices)
        return None

    def set(self, i: int, value: float) -> None:
        """Set parameter or input i; an input must be finite; after initialization only a
        tunable parameter can be set (the model is retuned, its state kept)."""
        k = i - self._n_par
        if 0 <= k < self._n_in:
            if not math.isfinite(value):
                raise InputError(f"{self.identifier}: input {self.variables[i].name} = {value} is not finite; "
                                 "check the component that drives it")
            if value != self.u[k]:
                self.u[k] = value
                for j in self._affects[k]:
                    self._valid[j] = False
        elif k < 0:
            name = self._params[i]
            if self.model is not None:
                self._retune(name, value)
            else:
                self.parameters[name] = value
        else:
            raise InputError(f"{self.identifier}: {self.variables[i].name} is an output; it cannot be set")

    def _retune(self, name: str, value: Any) -> None:
        """A parameter set after initialization: tunable ones go to the model
        (:meth:`.contract.Model.retune`, state kept), the others are refused."""
        spec = self.model_class.Params.flat_params()[name].spec
        if not spec.tunable:
            raise ParameterError(f"{self.identifier}: parameter {name} is fixed after initialization; "
                                 f"tunable ones: {', '.join(self.tunable()) or 'none'}")
        if value == self.parameters[name]:
            return
        changed = {**self.parameters, name: value}
        params = self.model_class.Params.from_flat(changed)  # validated: raises ParameterError, nothing changed
        self.model.retune(params)
        self.parameters = changed
        self._invalidate()

    def tunable(self) -> list[str]:
        """The parameters that may change after initialization (between steps)."""
        return [n for n, fp in self.model_class.Params.flat_params().items() if fp.spec.tunable]

    def set_many(self, indices: Sequence[int], values: Sequence[float]) -> None:
        n_par, u, affects, valid = self._n_par, self.u, self._affects, self._valid
        for i, value in zip(indices, values):
            k = i - n_par
            if 0 <= k < self._n_in and value == u[k]:
                continue  # an input that did not change (never NaN: NaN != NaN)
            if 0 <= k < self._n_in and math.isfinite(value):
                u[k] = value
                for j in affects[k]:
                    valid[j] = False
            else:
                self.set(i, value)

    # -- state ------------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything: parameter and input values and, once initialized, the model's state."""
        return {"model": self.identifier, "parameters": dict(self.parameters), "inputs": list(self.u),
                "state": self.model.state() if self.model is not None else None}

    def load_state(self, state: dict) -> None:
        """Restore a :meth:`state`, also into an instance that is not (or differently) initialized."""
        if state.get("model") != self.identifier:
            raise StateError(f"a state of {state.get('model')!r} cannot be loaded into {self.identifier}")
        parameters, inputs = dict(state["parameters"]), [float(x) for x in state["inputs"]]
        if set(parameters) != set(self.parameters) or len(inputs) != self._n_in:
            raise StateError(f"the saved {self.identifier} has other variables than this one")
        saved = state["state"]
        if saved is None:
            self.model = None
        elif self.model is None or parameters != self.parameters:
            self.parameters = parameters  # the model must be the one of the saved parameters
            self.model = self._factory(self.params(), start_time=float(saved["t"]))
        self.parameters, self.u = parameters, inputs
        if saved is not None:
            self.model.load_state(saved)
        self._invalidate()
