"""Exceptions of the master and the command line.

:class:`UsageError` is what a user can fix (a file, a name, a value); the command line
prints its message as one line and exits with status 2.
"""
from fmus.models.errors import ModelError


class UsageError(Exception):
    """Bad input from the user: the message says what is wrong and what to do."""


class CosimError(Exception):
    """A co-simulation failed while running (an FMU returned an error, a rig stopped).

    ``result`` holds what was recorded up to the failure, ``stats`` the run statistics.
    """

    def __init__(self, message: str, result=None, stats=None):
        super().__init__(message)
        self.result = result
        self.stats = stats


__all__ = ["UsageError", "CosimError", "ModelError"]
