"""Models behind named variables: what an FMU slave and an in-process component wrap.

A :class:`Block` declares its variables once (parameters come from its params
dataclass, inputs and outputs from :attr:`Block.signals`), holds their current values,
builds its model at initialization and advances it in :meth:`Block.do_step`. The
pythonfmu slaves register exactly these variables with the block's getters and setters,
and the master's in-process components call the same methods, so an FMU and an
in-process model behave identically by construction.

Outputs with direct feedthrough (``depends_on`` not empty) are evaluated lazily from the
current inputs and state when read, as FMI 2.0 co-simulation allows; outputs with no
dependencies are computed at the end of each step.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from .controller import BacksteppingController, ControllerInputs, ControllerParams
from .errors import InputError, ModelError, ParameterError, StateError
from .estimator import DekfRnnEstimator, EstimatorParams
from .params import Params
from .plant import BallScrewPlant, PlantParams
from .trajectory import Trajectory, TrajectoryParams

__all__ = ["Variable", "Block", "TrajectoryBlock", "PlantBlock", "ControllerBlock", "EstimatorBlock", "BLOCKS"]


@dataclasses.dataclass(frozen=True)
class Variable:
    """One FMU variable: SI unit, description, start value and (outputs) dependencies."""

    name: str
    causality: str  # "parameter", "input" or "output"
    unit: str
    description: str
    start: float = 0.0
    type: str = "Real"  # "Real" or "Integer"
    depends_on: tuple[str, ...] = ()  # outputs: inputs with direct feedthrough
    range: str = ""  # parameters: allowed range, for documentation


class Block:
    """Base class: variables, values, initialization, stepping and full state."""

    model_identifier: ClassVar[str]
    description: ClassVar[str]
    params_class: ClassVar[type[Params]]
    signals: ClassVar[tuple[Variable, ...]]

    @classmethod
    def variables(cls) -> tuple[Variable, ...]:
        params = tuple(
            Variable(name, "parameter", spec.unit, spec.description, default,
                     "Integer" if spec.integer else "Real", range=spec.range_text())
            for name, (default, spec) in cls.params_class.specs().items()
        )
        return params + cls.signals

    def __init__(self) -> None:
        self._vars = {v.name: v for v in self.variables()}
        self.values: dict[str, float] = {v.name: v.start for v in self._vars.values()}
        self._lazy = {v.name for v in self.signals if v.causality == "output" and v.depends_on}
        self._dirty = True
        self.model: Any = None
        self._model_params: dict | None = None  # the parameter values the model was built with
        self.time = 0.0

    # -- variable access -------------------------------------------------------
    def set(self, name: str, value: float) -> None:
        var = self._vars[name]
        if var.causality == "input":
            if not math.isfinite(value):
                raise InputError(f"{self.model_identifier}: input {name} = {value} is not finite; "
                                 "check the component that drives it")
            self._dirty = True
        elif var.causality == "parameter" and self.model is not None:
            raise ParameterError(f"{self.model_identifier}: parameter {name} is fixed after initialization")
        self.values[name] = value

    def get(self, name: str) -> float:
        if name in self._lazy and self._dirty and self.model is not None:
            self._evaluate()
            self._dirty = False
        return self.values[name]

    def params(self) -> Params:
        """The params record from the current parameter values (validated)."""
        kw = {n: self.values[n] for n in self.params_class.specs()}
        return self.params_class(**kw)

    # -- life cycle ------------------------------------------------------------
    def initialize(self, start_time: float = 0.0) -> None:
        """Build the model from the parameters (raises ParameterError) and set outputs."""
        self.time = start_time
        self.model = self._build(self.params())
        self._model_params = self._param_values()
        self._publish()
        self._dirty = True

    def do_step(self, current_time: float, step_size: float) -> None:
        if self.model is None:
            raise ModelError(f"{self.model_identifier}: do_step before initialization")
        if not (step_size > 0.0 and math.isfinite(step_size)):
            raise InputError(f"{self.model_identifier}: step size {step_size} must be positive")
        self._step(current_time, step_size)
        self.time = current_time + step_size
        self._publish()
        self._dirty = True

    # -- state -----------------------------------------------------------------
    def state(self) -> dict:
        """All internal state: variable values, time and the model's own state."""
        return {"block": self.model_identifier, "time": self.time, "values": dict(self.values),
                "initialized": self.model is not None,
                "model": self.model.state() if self.model is not None else None}

    def load_state(self, state: dict) -> None:
        """Restore a :meth:`state`, also into a block that is not (or differently) initialized."""
        if state.get("block") != self.model_identifier:
            raise StateError(f"state of {state.get('block')!r} cannot be loaded into {self.model_identifier}")
        self.values.update(state["values"])
        self.time = float(state["time"])
        if state.get("initialized", state["model"] is not None):
            # the model must be the one of the saved parameters, not of this block's last build
            if self.model is None or self._model_params != self._param_values():
                self.model = self._build(self.params())
                self._model_params = self._param_values()
            if state["model"] is not None:
                self.model.load_state(state["model"])
        else:
            self.model = None
        self._dirty = True

    def _param_values(self) -> dict:
        return {n: self.values[n] for n in self.params_class.specs()}

    # -- to implement ----------------------------------------------------------
    def _build(self, params: Params) -> Any:
        raise NotImplementedError

    def _step(self, t: float, dt: float) -> None:
        raise NotImplementedError

    def _publish(self) -> None:
        """Copy the model's state-based outputs into values."""

    def _evaluate(self) -> None:
        """Compute the feedthrough outputs from the current inputs."""



def _out(name: str, unit: str, description: str, depends_on: tuple[str, ...] = ()) -> Variable:
    return Variable(name, "output", unit, description, 0.0, depends_on=depends_on)


def _in(name: str, unit: str, description: str, start: float = 0.0) -> Variable:
    return Variable(name, "input", unit, description, start)


class TrajectoryBlock(Block):
    model_identifier = "Trajectory"
    description = "Reference position q_d(t) with its first two derivatives (sine, multisine, point-to-point)"
    params_class = TrajectoryParams
    signals = (
        _out("q_d", "rad", "reference position"),
        _out("q_d_dot", "rad/s", "reference velocity"),
        _out("q_d_ddot", "rad/s2", "reference acceleration"),
    )

    def _build(self, params):
        return Trajectory(params)

    def _step(self, t, dt):
        pass

    def _publish(self):
        self.values["q_d"], self.values["q_d_dot"], self.values["q_d_ddot"] = self.model(self.time)

    def state(self):
        return {"block": self.model_identifier, "time": self.time, "values": dict(self.values),
                "initialized": self.model is not None, "model": None}


class PlantBlock(Block):
    model_identifier = "BallScrewPlant"
    description = "Ball-screw with LuGre friction, DAC actuator, encoder and velocity observer"
    params_class = PlantParams
    signals = (
        _in("u", "N.m", "torque command (before DAC quantization and saturation)"),
        _out("q", "rad", "measured position (encoder count times 2 pi / counts_per_rev)"),
        _out("q_dot", "rad/s", "velocity estimate (observer on encoder and applied torque)"),
        _out("q_true", "rad", "true position"),
        _out("q_dot_true", "rad/s", "true velocity"),
        _out("z", "rad", "true bristle deflection"),
        _out("T_f", "N.m", "true friction torque"),
        _out("T_d", "N.m", "true disturbance torque (ripple + load)"),
        _out("u_applied", "N.m", "torque delivered by the actuator during the last step"),
    )

    def _build(self, params):
        return BallScrewPlant(params)

    def _step(self, t, dt):
        self.model.step(self.values["u"], dt)

    def _publish(self):
        m, v = self.model, self.values
        v["q"], v["q_dot"] = m.measured
        v["q_true"], v["q_dot_true"], v["z"] = m.q, m.q_dot, m.z
        v["T_f"], v["T_d"], v["u_applied"] = m.T_f, m.T_d, m.u_applied


_CTRL_IN = ("q_d", "q_d_dot", "q_d_ddot", "q", "q_dot", "T_d_hat", "z_ff", "T_d_ff")


class ControllerBlock(Block):
    model_identifier = "BacksteppingController"
    description = "Adaptive back-stepping control with dual friction observer and reconstructed-error estimator"
    params_class = ControllerParams
    signals = (
        _in("q_d", "rad", "reference position"),
        _in("q_d_dot", "rad/s", "reference velocity"),
        _in("q_d_ddot", "rad/s2", "reference acceleration"),
        _in("q", "rad", "measured position"),
        _in("q_dot", "rad/s", "measured (estimated) velocity"),
        _in("T_d_hat", "N.m", "lumped-uncertainty estimate from the RNN (ABFORO)"),
        _in("z_ff", "rad", "oracle only: the plant's true bristle state"),
        _in("T_d_ff", "N.m", "oracle only: the plant's true disturbance torque"),
        _out("u", "N.m", "torque command (saturated at u_max)", _CTRL_IN),
        _out("y_1", "rad", "position error q - q_d", ("q", "q_d")),
        _out("y_2", "rad/s", "back-stepping error q_dot - a_1", ("q_d", "q_d_dot", "q", "q_dot")),
        # T_f_hat uses the observers advanced over the coming step, which take y_2
        _out("T_f_hat", "N.m", "friction compensation applied", ("q_d", "q_d_dot", "q", "q_dot", "z_ff")),
        _out("z0_hat", "rad", "observer state z0_hat"),
        _out("z1_hat", "rad", "observer state z1_hat"),
        _out("alpha0_hat", "N.m/rad", "estimate of alpha_0 = sigma_0"),
        _out("alpha3_hat", "N.m.s/rad2", "estimate of alpha_3 = sigma_0 sigma_1"),
        _out("alpha4_hat", "N.m.s/rad", "estimate of alpha_4 = sigma_1 + sigma_2"),
        _out("E_hat", "N.m", "reconstructed-error estimate"),
    )

    def _build(self, params):
        return BacksteppingController(params)

    def _inputs_now(self) -> ControllerInputs:
        v = self.values
        return ControllerInputs(*(v[n] for n in _CTRL_IN))

    def _evaluate(self):
        out = self.model.output(self._inputs_now())
        self._last_output = out
        v = self.values
        v["u"], v["y_1"], v["y_2"], v["T_f_hat"] = out.u, out.y_1, out.y_2, out.T_f_hat

    def _step(self, t, dt):
        if self._dirty:
            self._evaluate()
        self.model.update(self._inputs_now(), self._last_output, dt)

    def _publish(self):
        m, v = self.model, self.values
        for k in ("z0_hat", "z1_hat", "alpha0_hat", "alpha3_hat", "alpha4_hat", "E_hat"):
            v[k] = getattr(m, k)


class EstimatorBlock(Block):
    model_identifier = "DekfRnnEstimator"
    description = "DEKF-trained recurrent network estimating the lumped uncertainty T_d, with a disturbance observer as its target"
    params_class = EstimatorParams
    signals = (
        _in("q", "rad", "measured position"),
        _in("q_dot", "rad/s", "measured (estimated) velocity"),
        _in("u", "N.m", "torque command applied until the next sample"),
        _in("T_f_hat", "N.m", "the controller's friction compensation"),
        _out("T_d_hat", "N.m", "estimate of the lumped uncertainty T_d (network output)", ("q", "q_dot")),
        _out("T_d_dob", "N.m", "disturbance-observer estimate (the training target, lagged by Q(s))"),
        _out("innovation", "N.m", "target minus network output at the last update"),
    )

    def _build(self, params):
        return DekfRnnEstimator(params)

    def _evaluate(self):
        self.values["T_d_hat"] = self.model.output(self.values["q"], self.values["q_dot"])

    def _step(self, t, dt):
        v = self.values
        self.model.update(v["q"], v["q_dot"], v["u"], v["T_f_hat"], dt)

    def _publish(self):
        self.values["T_d_dob"] = self.model.T_d_dob
        self.values["innovation"] = self.model.innovation


BLOCKS: dict[str, type[Block]] = {
    b.model_identifier: b for b in (TrajectoryBlock, PlantBlock, ControllerBlock, EstimatorBlock)
}
