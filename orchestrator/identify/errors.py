"""Exceptions of the identification package.

Bad input (settings that cannot excite the friction, a limit hit, data that do not
determine a parameter) is :class:`orchestrator.cosim.errors.UsageError`, whose message
is one line saying what is wrong and what to do; the command line prints it and exits
with status 2. :class:`ExperimentStopped` is what the experiment driver raises from
inside a run after it has commanded the safe state (u = 0): the master passes it on with
the rows recorded so far, and :func:`orchestrator.identify.acquisition.run_experiment`
turns it into a UsageError.
"""
from __future__ import annotations

from orchestrator.cosim.errors import CosimError, UsageError

__all__ = ["ExperimentStopped", "UsageError"]


class ExperimentStopped(CosimError):
    """The driver stopped the experiment (a limit, a stall, the time budget).

    ``reason`` is a short tag ("limit hit", "no motion", "torque limit", "time budget")
    and the message says where, with which values, and what to change.
    """

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason
