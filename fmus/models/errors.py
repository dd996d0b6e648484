"""Exceptions of the numpy models.

Every message says what is wrong, where, and what to do about it, so that the
command line and the FMU wrappers can pass it to the user unchanged.
"""


class ModelError(Exception):
    """Base class of every error raised by the models."""


class ParameterError(ModelError, ValueError):
    """A parameter is non-physical, out of its allowed range, NaN or inf."""


class InputError(ModelError, ValueError):
    """An input signal reaching a model is NaN or inf."""


class StateError(ModelError, ValueError):
    """A saved state does not fit the model it is loaded into."""
