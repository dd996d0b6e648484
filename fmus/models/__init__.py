"""The product's math as plain numpy code, with no FMI import.

Every model implements one contract (:mod:`.contract`): declared inputs, outputs and
parameters, ``output(t, u)``, ``update(t, u, dt)``, ``state()`` / ``load_state()``;
:class:`.instance.ModelInstance` puts any of them behind a table of variables, which
is what the FMU slave, the master's in-process component and the hardware adapter
drive.

This package is copied into every FMU, so it imports only the standard library,
numpy and itself (relative imports only).
"""
from .contract import Input, Interface, Model, Output, Variable
from .controller import BacksteppingController, ControllerParams
from .errors import InputError, ModelError, ParameterError, StateError
from .estimator import DekfRnnEstimator, EstimatorParams
from .friction import LuGre, LuGreParams
from .instance import ModelInstance
from .nominal import NominalParams
from .plant import PLANT_INTERFACE, BallScrewPlant, Measurement, PlantParams
from .trajectory import Trajectory, TrajectoryParams

#: every model, by its FMI model identifier (one FMU each)
MODELS: dict[str, type[Model]] = {
    m.identifier: m for m in (Trajectory, BallScrewPlant, BacksteppingController, DekfRnnEstimator)
}

__all__ = [
    "MODELS", "Model", "ModelInstance", "Variable", "Input", "Output", "Interface",
    "BallScrewPlant", "PlantParams", "Measurement", "PLANT_INTERFACE", "NominalParams", "Trajectory", "TrajectoryParams",
    "BacksteppingController", "ControllerParams", "DekfRnnEstimator", "EstimatorParams",
    "LuGre", "LuGreParams", "InputError", "ModelError", "ParameterError", "StateError",
]
