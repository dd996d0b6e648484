"""The paper's experiment made repeatable (DESIGN.md section 6).

Scenarios, references and modes are parameter sets ("component.variable" -> value)
applied to one system; nothing here is a code path of the master. The oracle row sets
the controller's nominal model to the plant's true friction parameters.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmus.models.plant import PlantParams
from fmus.models.trajectory import REFERENCES as TRAJECTORIES

STEP = 1e-3
STOP_TIME = 40.0
WINDOW = (20.0, 40.0)

SCENARIOS: dict[str, dict[str, float]] = {
    "S1": {},
    "S2": {"plant.friction_scale": 1.4},
    "S3": {"plant.T_c_scale": 1.3, "plant.T_s_scale": 1.3, "plant.sigma_2_scale": 2.0},
    "S4": {"plant.ripple_amplitude": 0.02, "plant.ripple_wavenumber": 4.0,
           "plant.load_torque": 0.05, "plant.load_time": 25.0},
}
SCENARIO_TEXT = {
    "S1": "nominal",
    "S2": "all friction parameters x1.4 (normal force; sigma_0 h unchanged)",
    "S3": "T_c, T_s x1.3 and sigma_2 x2 (lubrication, temperature; h changes)",
    "S4": "S1 plus ripple 0.02 sin(4 q) N m and a 0.05 N m load step at t = 25 s",
}
REFERENCES: dict[str, dict[str, float]] = {
    name: {f"trajectory.{k}": getattr(p, k) for k in ("shape", "amplitude", "frequency")}
    for name, p in TRAJECTORIES.items()
}
MODES: dict[str, dict[str, float]] = {
    "AB": {"controller.mode": 0},
    "ABFO": {"controller.mode": 1},
    "ABFORO": {"controller.mode": 2},
    "oracle": {"controller.mode": 3},
}

#: component name in the shipped systems -> model identifier
COMPONENTS = {"trajectory": "Trajectory", "plant": "BallScrewPlant", "controller": "BacksteppingController",
              "estimator": "DekfRnnEstimator"}

CONNECTIONS = [
    "trajectory.q_d -> controller.q_d",
    "trajectory.q_d_dot -> controller.q_d_dot",
    "trajectory.q_d_ddot -> controller.q_d_ddot",
    "plant.q -> controller.q",
    "plant.q_dot -> controller.q_dot",
    "plant.z -> controller.z_ff",
    "plant.T_d -> controller.T_d_ff",
    "controller.u -> plant.u",
    "plant.q -> estimator.q",
    "plant.q_dot -> estimator.q_dot",
    "controller.u -> estimator.u",
    "controller.T_f_hat -> estimator.T_f_hat",
    "estimator.T_d_hat -> controller.T_d_hat",
]

RECORD = [
    "trajectory.q_d", "plant.q", "plant.q_dot", "plant.q_true", "plant.q_dot_true", "plant.z",
    "plant.T_f", "plant.T_d", "plant.u_applied", "controller.u", "controller.y_1", "controller.y_2",
    "controller.T_f_hat", "controller.z0_hat", "controller.z1_hat", "controller.alpha0_hat",
    "controller.alpha3_hat", "controller.alpha4_hat", "controller.E_hat",
    "estimator.T_d_hat", "estimator.T_d_dob", "estimator.innovation",
]


def oracle_parameters(plant_values: dict[str, float]) -> dict[str, float]:
    """Controller nominal model = the plant's true friction (at t = 0)."""
    f = PlantParams(**plant_values).friction(0.0)
    return {f"controller.{k}": getattr(f, k) for k in ("T_c", "T_s", "q_dot_s", "sigma_0", "sigma_1", "sigma_2")}


def parameter_set(scenario: str, reference: str, mode: str, overrides: dict[str, float] | None = None) -> dict[str, float]:
    """All start values of one benchmark run, as "component.variable" -> value."""
    from .errors import UsageError

    for name, table in (("scenario", SCENARIOS), ("reference", REFERENCES), ("mode", MODES)):
        key = {"scenario": scenario, "reference": reference, "mode": mode}[name]
        if key not in table:
            raise UsageError(f"unknown {name} {key!r}; use one of {', '.join(table)}")
    values = {**REFERENCES[reference], **SCENARIOS[scenario], **MODES[mode]}
    values.update(overrides or {})
    if mode == "oracle":
        plant = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("plant.")}
        values = {**oracle_parameters(plant), **values}
    return values


def split_by_component(values: dict[str, float]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for k, v in values.items():
        comp, var = k.split(".", 1)
        out.setdefault(comp, {})[var] = v
    return out


@dataclass(frozen=True)
class Metrics:
    rms_error: float  # rad, true position error over the window
    max_error: float  # rad
    rms_u: float      # N.m

    def as_dict(self) -> dict[str, float]:
        return {"rms_error": self.rms_error, "max_error": self.max_error, "rms_u": self.rms_u}


def metrics(result: np.ndarray, window: tuple[float, float] = WINDOW) -> Metrics:
    t = result["time"]
    sel = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    e = result["plant.q_true"][sel] - result["trajectory.q_d"][sel]
    u = result["controller.u"][sel]
    return Metrics(float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e))), float(np.sqrt(np.mean(u * u))))
