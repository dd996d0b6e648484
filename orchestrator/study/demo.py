"""A first look at the plant: open-loop torque profile, summary and plot.

The rows are written to DIR/plant.csv in blocks as they are computed and the summary
is kept as running extremes, so memory does not depend on the span; the plot has at
most :data:`.streams.MAX_PLOT_POINTS` points per curve. DIR/plant.csv, DIR/plant.png and
DIR/meta.json are one output set (published when whole; see orchestrator/cosim/outputs.py).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fmus.models import BallScrewPlant, PlantParams

from orchestrator.cosim.errors import OutputError, UsageError
from orchestrator.cosim.outputs import OutputFolder

from .streams import Decimated, plot_every

STEP = 1e-3
BLOCK = 4096  # rows per write
MAX_STOP_TIME = 3600.0  # s: an hour of the plant at 1 ms is 3.6e6 rows (~0.6 GB of CSV)
NAMES = ["time", "u", "u_applied", "q", "q_dot", "q_true", "q_dot_true", "z", "T_f"]


def torque_profile(t: float) -> float:
    """Break-away ramp, then a slow sine around the friction level (N.m)."""
    if t < 2.0:
        return 0.06 * t  # ramp through the static friction torque
    return 0.13 * math.sin(2 * math.pi * 0.25 * (t - 2.0)) + 0.02


def check_span(stop_time: float, limit: float, dt: float = STEP) -> int:
    """The number of steps of a demo of ``stop_time`` s (a UsageError beyond ``limit``)."""
    if not (math.isfinite(stop_time) and 0 < stop_time <= limit):
        raise UsageError(f"--stop-time {stop_time:g} s: the demo simulates at most {limit:g} s; give a shorter span")
    n = int(round(stop_time / dt))
    if n < 1 or abs(stop_time / dt - n) > 1e-9 * max(1.0, n):
        raise UsageError(f"--stop-time {stop_time:g} s is not a whole number of {dt:g} s steps")
    return n


class _Summary:
    """The demo's summary, kept as the rows go by."""

    def __init__(self):
        self.breakaway = float("nan")
        self.max_speed = self.max_velocity_error = self.max_z = 0.0

    def add(self, rows: np.ndarray) -> None:
        v = np.abs(rows[:, 6])
        moving = np.nonzero(v > 1e-3)[0]
        if math.isnan(self.breakaway) and len(moving):
            self.breakaway = float(rows[moving[0], 0])
        self.max_speed = max(self.max_speed, float(v.max()))
        self.max_velocity_error = max(self.max_velocity_error, float(np.max(np.abs(rows[:, 4] - rows[:, 6]))))
        self.max_z = max(self.max_z, float(np.max(np.abs(rows[:, 7]))))


def run_plant_demo(out: str | Path, stop_time: float = 10.0, dt: float = STEP, limit: float = MAX_STOP_TIME) -> dict:
    n = check_span(stop_time, limit, dt)
    out = Path(out)
    with OutputFolder(out, "--out") as outset:
        try:
            summary, rows = _simulate(outset.staging / "plant.csv", n, dt)
            _plot(rows, outset.staging / "plant.png")
        except OSError as exc:
            raise OutputError(f"cannot write {out}: {exc.strerror or exc}; the previous demo there is untouched") \
                from None
        result = {"stop_time": stop_time, "breakaway_time_s": summary.breakaway,
                  "breakaway_torque_Nm": torque_profile(summary.breakaway) if math.isfinite(summary.breakaway)
                  else float("nan"),
                  "max_speed_rad_s": summary.max_speed,
                  "max_velocity_estimate_error_rad_s": summary.max_velocity_error,
                  "max_abs_z_rad": summary.max_z,
                  "bristle_bound_rad": PlantParams().friction.T_s / PlantParams().friction.sigma_0}
        outset.publish("completed", command="demo-plant", **result)
    print("plant demo (open loop, paper parameters, 40000 counts/rev, 12-bit DAC)")
    for k, v in result.items():
        print(f"  {k:36s} {v:.6g}")
    print(f"  wrote {out / 'plant.csv'} and {out / 'plant.png'}")
    return result


def _simulate(csv: Path, n: int, dt: float) -> tuple[_Summary, np.ndarray]:
    """Step the plant n times; rows to ``csv`` in blocks; the summary and every k-th row."""
    plant = BallScrewPlant(PlantParams(), step=dt)
    summary, kept = _Summary(), Decimated(plot_every(n + 1))
    block = np.empty((BLOCK, len(NAMES)))
    block[0] = [0.0, 0.0, 0.0, *plant.measured, plant.q, plant.q_dot, plant.z, plant.T_f]
    filled = 1
    with open(csv, "w") as f:
        f.write(",".join(f'"{c}"' for c in NAMES) + "\n")
        for k in range(n):
            u = torque_profile(k * dt)
            plant.update(k * dt, [u], dt)
            m = plant.measured
            block[filled] = [plant.t, u, plant.u_applied, m.q, m.q_dot, plant.q, plant.q_dot, plant.z, plant.T_f]
            filled += 1
            if filled == BLOCK or k == n - 1:
                rows = block[:filled]
                np.savetxt(f, rows, delimiter=",", fmt="%.17g")
                summary.add(rows)
                kept.add(rows)
                filled = 0
    return summary, np.array([kept.series(NAMES[1:])[name] for name in NAMES]).T


def _plot(rows: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rows[:, 0]
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    ax[0].plot(t, rows[:, 1], label="u command")
    ax[0].plot(t, rows[:, 8], label="T_f", alpha=0.8)
    ax[0].set_ylabel("torque [N m]")
    ax[0].legend()
    ax[1].plot(t, rows[:, 6], label="q_dot true")
    ax[1].plot(t, rows[:, 4], label="q_dot estimated", alpha=0.8)
    ax[1].set_ylabel("velocity [rad/s]")
    ax[1].legend()
    ax[2].plot(t, rows[:, 7] * 1e3)
    ax[2].set_ylabel("z [mrad]")
    ax[2].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
