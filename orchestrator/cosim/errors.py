"""Exceptions of the master and the command line.

:class:`UsageError` is what a user can fix (a file, a name, a value); the command line
prints its message as one line and exits with status 2. :class:`CosimError` is a run
that failed while stepping (exit status 1); :class:`FMIError` is one whose cause is an
FMI call, and keeps the function and the status like fmpy's FMICallException.
"""
from __future__ import annotations

from fmus.models.errors import ModelError

__all__ = ["UsageError", "CosimError", "FMIError", "FMIUsageError", "ModelError", "OutputError"]


class UsageError(Exception):
    """Bad input from the user: the message says what is wrong and what to do."""


class CosimError(Exception):
    """A co-simulation failed while running (an FMU returned an error, a rig stopped).

    ``result`` holds what was recorded up to the failure, ``stats`` the run statistics
    and ``time`` the communication point where it happened (all set by the master).
    """

    def __init__(self, message: str, result=None, stats=None, time: float | None = None):
        super().__init__(message)
        self.result = result
        self.stats = stats
        self.time = time


class OutputError(CosimError):
    """An output cannot be written (a full disk, a folder that went away): exit status 1;
    the message says what became of the previous output."""


class FMIError(CosimError):
    """An FMI call failed or logged an error.

    Attributes
    ----------
    component : str
        The instance name in the system.
    function : str
        The FMI function, e.g. ``"fmi2DoStep"``.
    status : int
        The status it returned (fmi2OK = 0 ... fmi2Fatal = 4); 0 or 1 when it returned
        fine but logged an error (pythonfmu's setters cannot return one).
    messages : list of str
        What the FMU logged (warnings and errors) during the call.
    """

    STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")

    def __init__(self, component: str, function: str, status: int, messages: list[str], detail: str = "",
                 text: str | None = None):
        self.component, self.function, self.status, self.messages = component, function, status, list(messages)
        said = (": " + "; ".join(messages)) if messages else " (the FMU logged no message)"
        if text is None:
            if status > 1:
                text = f"{function}{detail} returned {self.STATUS[status] if 0 <= status < len(self.STATUS) else status}"
            else:
                text = f"{function}{detail} logged an error"
        super().__init__(f"{component}: {text}{said}")


class FMIUsageError(FMIError, UsageError):
    """An FMI call refused a start value or parameter the user gave (exit status 2)."""
