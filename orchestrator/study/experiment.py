"""The paper's experiment, defined once (docs/benchmark.md).

Everything the comparison is made of lives here and nowhere else: the system's
components and connections, the references R1-R3, the scenarios S1-S4, the modes and
the oracle rule, the claims that must hold, and (from :mod:`fmus.models.paper`, where
the FMUs read them too) the step, the span and the metrics window. The SSP writer (:mod:`.systems`), the in-process runner (:mod:`.runner`),
``cosim compare`` (:mod:`.compare`), and the sweeps and the HIL adapter use these
tables; a run of the study is a set of start values ("component.variable" -> value)
applied to one system, never a code path of the master.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from fmus.models import MODELS
from fmus.models.controller import AB, ABFO, ABFORO, COMPOSITE, ORACLE, ControllerParams
from fmus.models.nominal import NominalParams
from fmus.models.paper import STEP, STOP_TIME, WINDOW
from fmus.models.plant import PlantParams
from fmus.models.trajectory import SINE

from orchestrator.cosim.errors import UsageError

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
    "plant.T_d_ahead -> controller.T_d_ff",
    "controller.u -> plant.u",
    "plant.q -> estimator.q",
    "plant.q_dot -> estimator.q_dot",
    "controller.u -> estimator.u",
    "controller.T_f_hat -> estimator.T_f_hat",
    "controller.T_f_z0_hat -> estimator.T_f_z0_hat",
    "controller.T_f_z1_hat -> estimator.T_f_z1_hat",
    "controller.T_f_v_hat -> estimator.T_f_v_hat",
    "estimator.T_d_hat -> controller.T_d_hat",
]

RECORD = [
    "trajectory.q_d", "plant.q", "plant.q_dot", "plant.q_true", "plant.q_dot_true", "plant.z",
    "plant.T_f", "plant.T_d", "plant.u_applied", "controller.u", "controller.y_1", "controller.y_2",
    "controller.T_f_hat", "controller.z0_hat", "controller.z1_hat", "controller.alpha0_hat",
    "controller.alpha3_hat", "controller.alpha4_hat", "controller.E_hat", "controller.alpha0_fit",
    "controller.alpha3_fit", "controller.alpha4_fit", "controller.composite_on", "controller.excitation",
    "estimator.T_d_hat", "estimator.T_d_dob", "estimator.innovation", "estimator.T_d_target",
]

#: trajectory parameters of each reference
REFERENCES: dict[str, dict[str, float]] = {
    "R1": {"shape": SINE, "amplitude": 0.05, "frequency": 0.2},   # 0.05 sin(2 pi 0.2 t)
    "R2": {"shape": SINE, "amplitude": 0.2, "frequency": 0.25},   # 0.2 sin(2 pi 0.25 t)
    "R3": {"shape": SINE, "amplitude": 0.5, "frequency": 0.5},    # 0.5 sin(pi t)
}
REFERENCE_TEXT = {
    "R1": "0.05 sin(2 pi 0.2 t): reversals near the Stribeck velocity (the main case)",
    "R2": "0.2 sin(2 pi 0.25 t)",
    "R3": "0.5 sin(pi t)",
}

#: plant parameters of each scenario (S1: every parameter at the benchmark value)
SCENARIOS: dict[str, dict[str, float]] = {
    "S1": {},
    "S2": {"friction_scale": 1.4},
    "S3": {"T_c_scale": 1.3, "T_s_scale": 1.3, "sigma_2_scale": 2.0},
    "S4": {"ripple_amplitude": 0.02, "ripple_wavenumber": 4.0, "load_torque": 0.05, "load_time": 25.0},
}
SCENARIO_TEXT = {
    "S1": "nominal",
    "S2": "all friction parameters x1.4 (normal force; sigma_0 h unchanged)",
    "S3": "T_c, T_s x1.3 and sigma_2 x2 (lubrication, temperature; h changes)",
    "S4": "S1 plus ripple 0.02 sin(4 q) N m and a 0.05 N m load step at t = 25 s",
}

#: the composite mode's excitation probe (a reference that barely moves), run by compare
#: beside the table when the composite mode and its scenario are among the runs
PROBE = {"reference": "R1", "scenario": "S2", "overrides": {"trajectory.amplitude": 0.002},
         "text": "R1 at 0.002 rad amplitude (+-13 encoder counts, peak speed 2.5 mrad/s)"}

#: controller mode of each row of the comparison
MODES: dict[str, int] = {"AB": AB, "ABFO": ABFO, "ABFORO": ABFORO, "oracle": ORACLE, "composite": COMPOSITE}
DEFAULT_MODE = "ABFORO"  # the system file's default parameter set

@dataclass(frozen=True)
class Claim:
    """The RMS error of ``mode`` is at most ``factor`` times the lowest of ``versus``, on
    each of the ``scenarios`` of each of the ``references`` named (no other: a scenario
    or reference added to the tables gets no claim until one names it)."""

    mode: str
    versus: tuple[str, ...]
    factor: float
    scenarios: tuple[str, ...]
    references: tuple[str, ...]

    @property
    def text(self) -> str:
        versus = self.versus[0] if len(self.versus) == 1 else f"min({', '.join(self.versus)})"
        return f"{self.mode} <= {self.factor:g} x {versus}"


_R, _S = ("R1", "R2", "R3"), ("S1", "S2", "S3", "S4")
#: what the comparison claims (docs/benchmark.md gives the measured ratios). Withdrawn,
#: shown out of reach for any estimate of T_d: ABFORO <= 0.7 x ABFO in S4 on R2 and R3
#: (the oracle itself reaches 0.87 and 0.93 there) and ABFORO <= 0.9 x ABFO in S3 on R1
#: (the gap lies in the friction model's parameters; the composite mode closes it)
CLAIMS = (
    Claim("ABFO", ("AB",), 0.5, ("S1", "S2", "S3"), _R),      # the friction observer halves the error
    Claim("ABFORO", ("ABFO",), 1.01, _S, _R),                 # the network does not hurt
    Claim("ABFORO", ("ABFO",), 0.7, ("S4",), ("R1",)),        # ripple and load rejected
    Claim("oracle", ("AB", "ABFO", "ABFORO"), 1.02, _S, _R),  # the floor of the paper's modes
    Claim("composite", ("oracle",), 1.05, _S, _R),            # the composite mode within 5 % of it
    Claim("composite", ("ABFORO",), 1.0, _S, _R),             # and never worse than ABFORO
)

_NOMINAL = ("T_c", "T_s", "q_dot_s", "sigma_0", "sigma_1", "sigma_2")
#: only ABFORO and the oracle (the ABFORO law told the truth) use the network's T_d_hat:
#: the other rows switch the estimator off (their results do not change; they do not pay
#: for the network)
_ESTIMATOR_ON = {mode: int(number in (ABFORO, ORACLE, COMPOSITE)) for mode, number in MODES.items()}


def told_the_truth(mode: float) -> bool:
    """Whether a controller mode (its number) is the oracle's row: the one told the
    simulated plant's true friction state and disturbance, which only a simulation has
    (so no rig can run it)."""
    return mode == MODES["oracle"]


#: the system's own parameter set of the nominal model: --set nominal.J=0.3 sets controller.J and estimator.J
NOMINAL = "nominal"


def nominal_targets() -> dict[str, list[str]]:
    """Each parameter of the nominal model -> the component parameters that are it (every
    component whose record has a NominalParams group): {"J": ["controller.J", "estimator.J"], ...}."""
    targets: dict[str, list[str]] = {}
    for component, identifier in COMPONENTS.items():
        for flat, inner in MODELS[identifier].Params.flat_names_in(NominalParams).items():
            targets.setdefault(inner, []).append(f"{component}.{flat}")
    return targets


def _expand_nominal(values: Mapping[str, float]) -> dict[str, float]:
    """"nominal.J" -> "controller.J", "estimator.J"; other names as they are."""
    targets, out = nominal_targets(), {}
    for full, value in values.items():
        head, _, name = full.partition(".")
        if head != NOMINAL:
            out[full] = value
        elif name in targets:
            out.update({t: value for t in targets[name]})
        else:
            raise UsageError(f"--set {full}: the nominal model has no {name}; known: {', '.join(targets)}")
    return out


def oracle_nominal(plant: Mapping[str, float]) -> dict[str, float]:
    """The oracle's nominal model: the plant's true friction at t = 0 (controller-relative)."""
    f = PlantParams.from_flat(plant).true_friction(0.0)
    return {k: getattr(f, k) for k in _NOMINAL}


def run_values(scenario: str, reference: str, mode: str,
               overrides: Mapping[str, float] | None = None,
               nominal: Mapping[str, float] | None = None) -> dict[str, float]:
    """All start values of one run of the comparison, as "component.variable" -> value.

    The reference, the scenario and the mode, then ``nominal`` (what the controller is
    told, e.g. an identified model: every row but the oracle's, which is told the
    truth), then the user's ``overrides``. ``nominal.NAME`` (in either) is the nominal
    model's NAME, on every component that shares it (``nominal.J``: controller.J and
    estimator.J), and counts as ``nominal``. The oracle's nominal model follows the
    plant's true friction, including any plant override the user gave; explicit
    controller overrides still win.
    """
    for what, key, table in (("scenario", scenario, SCENARIOS), ("reference", reference, REFERENCES),
                             ("mode", mode, MODES)):
        if key not in table:
            raise UsageError(f"unknown {what} {key!r}; use one of {', '.join(table)}")
    overrides = dict(overrides or {})
    told = {**(nominal or {}), **{k: overrides.pop(k) for k in list(overrides) if k.startswith(NOMINAL + ".")}}
    values = {**_prefixed("trajectory", REFERENCES[reference]), **_prefixed("plant", SCENARIOS[scenario]),
              "controller.mode": MODES[mode], "estimator.enabled": _ESTIMATOR_ON[mode]}
    if mode != "oracle":
        values.update(_expand_nominal(told))
    values.update(overrides)
    if mode == "oracle":
        plant = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("plant.")}
        values = {**_prefixed("controller", oracle_nominal(plant)), **values}
    return values


def plant_alphas(scenario: str, reference: str, overrides: Mapping[str, float] | None = None,
                 nominal: Mapping[str, float] | None = None) -> tuple[float, float, float]:
    """The plant's friction at t = 0 in the adaptive laws' coordinates (the nominal h):
    alpha_0 = sigma_0, alpha_3 = sigma_0 sigma_1 g_nominal / g, alpha_4 = sigma_1 + sigma_2,
    with g_nominal / g taken at rest (T_s ratio; exact when the plant's g is the nominal
    one scaled, as in S2 and S3)."""
    values = by_component(run_values(scenario, reference, "composite", overrides, nominal))
    f = PlantParams.from_flat(values.get("plant", {})).true_friction(0.0)
    told = ControllerParams.from_flat(values.get("controller", {})).nominal.friction
    return f.sigma_0, f.sigma_0 * f.sigma_1 * told.T_s / f.T_s, f.sigma_1 + f.sigma_2


def by_component(values: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """{"plant.J": 1} -> {"plant": {"J": 1}}."""
    out: dict[str, dict[str, Any]] = {}
    for k, v in values.items():
        comp, var = k.split(".", 1)
        out.setdefault(comp, {})[var] = v
    return out


def parameter_sets() -> dict[str, list[tuple[str, dict[str, float]]]]:
    """The system file's named parameter sets per component (values relative to the
    component; the first set is the default): the same tables as :func:`run_values`, so
    ``--parameter-set S2 --parameter-set AB`` is the AB row of S2."""
    def relative(values, component):
        return by_component(values).get(component, {})

    ctrl = [(DEFAULT_MODE, {"mode": MODES[DEFAULT_MODE]})]
    ctrl += [(m, {"mode": v}) for m, v in MODES.items() if m not in (DEFAULT_MODE, "oracle")]
    ctrl += [(f"oracle-{s}", relative(run_values(s, "R1", "oracle"), "controller")) for s in SCENARIOS]
    estimator = [("default", {})] + [(name, {"enabled": _ESTIMATOR_ON[name.split("-")[0]]}) for name, _ in ctrl]
    return {
        "trajectory": [(r, dict(v)) for r, v in REFERENCES.items()],
        "plant": [(s, dict(v)) for s, v in SCENARIOS.items()],
        "controller": ctrl,
        "estimator": estimator,
    }


def _prefixed(component: str, values: Mapping[str, float]) -> dict[str, float]:
    return {f"{component}.{k}": v for k, v in values.items()}


# -- metrics and claims ------------------------------------------------------------------
@dataclass(frozen=True)
class Metrics:
    rms_error: float  # rad, true position error over the window
    max_error: float  # rad
    rms_u: float      # N.m

    def as_dict(self) -> dict[str, float]:
        return {"rms_error": self.rms_error, "max_error": self.max_error, "rms_u": self.rms_u}


def window_for(stop_time: float) -> tuple[float, float]:
    """The metrics window: [20, 40] s for the benchmark's 40 s, the second half if shorter."""
    return (min(WINDOW[0], stop_time / 2), stop_time)


def metrics(result: np.ndarray, window: tuple[float, float] | None = None) -> Metrics:
    """RMS and max of the true position error and RMS of the command over the window
    (default: :func:`window_for` the run's last time, i.e. [20, 40] s for 40 s)."""
    t = result["time"]
    if window is None:
        window = window_for(float(t[-1]))
    sel = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    e = result["plant.q_true"][sel] - result["trajectory.q_d"][sel]
    u = result["controller.u"][sel]
    return Metrics(float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e))), float(np.sqrt(np.mean(u * u))))


def evaluate_claims(table: Mapping[str, Mapping[str, Mapping[str, float]]], reference: str = "R1") -> list[dict]:
    """The claims made for ``reference``, checked on its table {scenario: {mode: metrics}}:
    per scenario, every claim that names it and the reference and whose modes the table
    holds (of ``versus``, those present)."""
    out = []
    for s, rows in table.items():
        for c in CLAIMS:
            versus = [rows[m]["rms_error"] for m in c.versus if m in rows]
            if reference not in c.references or s not in c.scenarios or c.mode not in rows or not versus:
                continue
            a, b = rows[c.mode]["rms_error"], min(versus)
            out.append({"scenario": s, "claim": c.text, "ratio": a / b, "passed": bool(a <= c.factor * b)})
    return out
