"""The product's math as plain numpy code, with no FMI import.

This package is copied into every FMU, so it imports only the standard library,
numpy and itself (relative imports only).
"""
from .errors import InputError, ModelError, ParameterError, StateError
from .friction import LuGreParams
from .plant import BallScrewPlant, Measurement, PlantParams

__all__ = [
    "BallScrewPlant", "InputError", "LuGreParams", "Measurement", "ModelError",
    "ParameterError", "PlantParams", "StateError",
]
