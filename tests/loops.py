"""The closed loop written out by hand, independently of the master and of the experiment
definition (tests/test_master.py, tests/test_system.py compare the master against it)."""
from __future__ import annotations

import numpy as np

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.controller import BacksteppingController, ControllerParams
from fmus.models.trajectory import Trajectory, TrajectoryParams

R1 = TrajectoryParams(amplitude=0.05, frequency=0.2)  # 0.05 sin(2 pi 0.2 t), docs/benchmark.md


def hand_written_loop(n: int, *, jacobi: bool = False, dt: float = 1e-3, plant: PlantParams = PlantParams(),
                      mode: int = 1, reference: TrajectoryParams = R1) -> tuple[np.ndarray, np.ndarray]:
    """q and u at t_0 .. t_{n-1} of trajectory -> controller -> plant (no estimator: modes
    AB, ABFO, whose law has no T_d_hat term); Gauss-Seidel unless ``jacobi``."""
    plant = BallScrewPlant(plant, step=dt)
    ctrl = BacksteppingController(ControllerParams(mode=mode))
    traj = Trajectory(reference)
    Inputs = ctrl.Inputs
    q, u = [], []
    x_prev = Inputs(0, 0, 0, 0, 0, 0.0, 0.0, 0.0)  # inputs before the first exchange: start values
    for k in range(n):
        r = traj.reference(k * dt)
        m = plant.measured
        x = Inputs(r.q_d, r.q_d_dot, r.q_d_ddot, m.q, m.q_dot, 0.0, plant.z, plant.T_d)
        out = ctrl.law(x_prev if jacobi else x)  # Jacobi: u sampled before this step's inputs are set
        ctrl.update(k * dt, x, dt)
        x_prev = x
        q.append(m.q)
        u.append(out.u)
        plant.update(k * dt, [out.u], dt)
    return np.array(q), np.array(u)
