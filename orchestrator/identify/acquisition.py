"""Acquisition: running the identification experiment through the master.

Two components: the driver (:class:`.driver.DriverComponent`, named ``experiment``)
and a plant: any :class:`orchestrator.cosim.components.Component` with the plant's
interface (:data:`fmus.models.plant.PLANT_INTERFACE`: input ``u`` in N.m; outputs
``q``, ``q_dot`` measured and ``u_applied``), so the plant FMU, the same model in
process and the hardware adapter are interchangeable. Only those signals are used:
nothing here reads a simulated plant's true state.

    experiment.u -> plant.u
    plant.q -> experiment.q,  plant.q_dot -> experiment.q_dot,  plant.u_applied -> experiment.u_applied
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from fmus.models.errors import ModelError
from fmus.models.paper import STEP
from fmus.models.plant import PLANT_INTERFACE

from orchestrator.cosim import signals
from orchestrator.cosim.components import Component
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.master import Connection, Master

from .driver import DriverComponent
from .errors import ExperimentStopped
from .plan import ExperimentParams, Plan, build_plan

__all__ = ["ExperimentRecord", "run_experiment", "experiment_settings"]

(PLANT_INPUT,) = PLANT_INTERFACE.input_names  # the torque command
PLANT_OUTPUTS = PLANT_INTERFACE.output_names


@dataclasses.dataclass
class ExperimentRecord:
    """What the experiment measured, time first (rows at t_k; ``u_applied[k]`` is the torque
    delivered over [t_(k-1), t_k], ``q[k]``, ``q_dot[k]`` the measurement at t_k)."""

    t: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    u_applied: np.ndarray
    u: np.ndarray
    segment: np.ndarray
    T_ref: float
    params: ExperimentParams
    plan: Plan
    step: float


def experiment_settings(values: Mapping[str, Any] | None = None) -> ExperimentParams:
    """The validated settings (flat names) or a UsageError naming the bad one."""
    try:
        return ExperimentParams.from_flat(dict(values or {}))
    except ModelError as exc:
        raise UsageError(str(exc).replace("ExperimentParams.", "experiment.")) from None


def check_plant_interface(plant: Component) -> None:
    """A UsageError unless ``plant`` has the plant's interface."""
    missing = [n for n in (PLANT_INPUT, *PLANT_OUTPUTS) if n not in plant.variables]
    if missing:
        raise UsageError(f"component {plant.name!r} has no {', '.join(missing)}: the identification needs a "
                         f"plant with input {PLANT_INPUT} and outputs {', '.join(PLANT_OUTPUTS)}")
    plant.check_names([PLANT_INPUT], ("input",))
    plant.check_names(list(PLANT_OUTPUTS), ("output",))


def run_experiment(plant: Component, settings: ExperimentParams, plant_values: Mapping[str, Any] | None = None,
                   csv_path: str | Path | None = None, step: float = STEP) -> ExperimentRecord:
    """Run the whole plan on ``plant`` (initialized here with ``plant_values``).

    A stop of the driver (a limit, a stall, the time budget) ends in a UsageError that
    says why, after the safe state u = 0 was commanded; the rows recorded up to then
    are in ``csv_path`` if given.
    """
    check_plant_interface(plant)
    driver = DriverComponent()
    p = plant.name
    connections = [Connection(driver.name, "u", p, PLANT_INPUT)] + [
        Connection(p, name, driver.name, name) for name in PLANT_OUTPUTS]
    master = Master([driver, plant], connections, step)
    plan = build_plan(settings)
    stop = math.ceil(plan.duration / step - 1e-9) * step
    master.initialize(0.0, stop, {driver.name: settings.flat(), p: dict(plant_values or {})})
    record = [f"{driver.name}.{n}" for n in ("u", "segment", "T_ref")] + [f"{p}.{n}" for n in PLANT_OUTPUTS]
    try:
        result, stats = master.run(0.0, stop, record, csv_path=csv_path)
    except ExperimentStopped as exc:
        kept = f"; the rows recorded up to then are in {csv_path}" if csv_path else ""
        raise UsageError(f"{exc}{kept}") from None
    finally:
        driver.close()
    if stats.interrupted:  # by SIGINT or SIGTERM: the command exits 130 or 143
        raise signals.Stopped(stats.signal)
    return ExperimentRecord(
        t=result["time"], q=result[f"{p}.q"], q_dot=result[f"{p}.q_dot"], u_applied=result[f"{p}.u_applied"],
        u=result[f"{driver.name}.u"], segment=result[f"{driver.name}.segment"],
        T_ref=float(result[f"{driver.name}.T_ref"][-1]), params=settings, plan=plan, step=step)
