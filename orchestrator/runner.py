"""The in-process closed loop: the master over in-process components.

Ordering (the co-simulation reproduces it exactly, see :mod:`orchestrator.master`): at
each t_n the plant's measurement (encoder count, velocity estimate) and the trajectory
are sampled, the controller computes u_n from them (Gauss-Seidel: no delay), then every
component advances to t_n+1 with its inputs held: the plant applies u_n through the DAC
for one step, the controller's observers and adaptive laws integrate over the step.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .benchmark import COMPONENTS, CONNECTIONS, RECORD, STEP, STOP_TIME, metrics, parameter_set, split_by_component
from .components import BlockComponent
from .master import Connection, Master, RunStats



def closed_loop_master(algorithm: str = "gauss-seidel", step: float = STEP,
                       components: dict[str, str] | None = None,
                       connections: list[str] | None = None) -> Master:
    comps = [BlockComponent(name, model) for name, model in (components or COMPONENTS).items()]
    return Master(comps, [Connection.parse(c) for c in (connections or CONNECTIONS)], step, algorithm)


def run_closed_loop(scenario: str = "S1", reference: str = "R1", mode: str = "ABFO", *,
                    stop_time: float = STOP_TIME, step: float = STEP, algorithm: str = "gauss-seidel",
                    overrides: dict[str, float] | None = None, record: list[str] | None = None,
                    progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, RunStats]:
    """One benchmark run on in-process models; returns (recorded rows, stats)."""
    master = closed_loop_master(algorithm, step)
    values = parameter_set(scenario, reference, mode, overrides)
    master.initialize(0.0, stop_time, split_by_component(values))
    try:
        return master.run(0.0, stop_time, record or RECORD, progress=progress)
    finally:
        master.close()


__all__ = ["run_closed_loop", "closed_loop_master", "metrics"]
