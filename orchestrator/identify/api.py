"""``identify``: from a plant (simulated or a rig) to the controller's nominal model.

One run of the master with the experiment driver and the plant (:mod:`.experiment`):
the velocity sweep gives the static map and T_c, T_s, q_dot_s, sigma_2
(:mod:`.static`); the pre-sliding torque tests give sigma_0 and sigma_1 with those
fixed (:mod:`.presliding`). The results go to DIR/parameters.json and the parameter
sets DIR/controller.ssv and DIR/plant.ssv, with DIR/fit.json and DIR/report.md
(:mod:`.report`).

The inertia J is not identified: the experiment assumes ``experiment.J`` (set it with
``overrides``), by default the controller's nominal J of the system, else the paper's.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from fmus.models.friction import DYNAMIC, STEADY_STATE, LuGreParams
from fmus.models.paper import J as J_PAPER

from orchestrator.cosim import signals
from orchestrator.cosim.components import Component
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.outputs import OutputFolder
from orchestrator.cosim.system import open_system

from .driver import DRIVER
from .acquisition import ExperimentRecord, experiment_settings, run_experiment
from .presliding import PreslidingData, PreslidingFit, check_excitation, fit_presliding, presliding_data
from .static import HoldPoints, StaticFit, fit_static, hold_points

__all__ = ["identify", "check_identify", "IdentificationResult", "IdentifyPlan", "PARAMETERS", "Z95"]

PARAMETERS = tuple(LuGreParams.flat_params())  # T_c, T_s, q_dot_s, sigma_0, sigma_1, sigma_2
Z95 = 1.959963984540054  # two-sided 95 % of the normal distribution
PLANT = "plant"          # the plant's component name in the shipped systems
CONTROLLER = "controller"  # whose nominal J the experiment assumes unless experiment.J is set


@dataclasses.dataclass
class IdentificationResult:
    """The estimates (SI units), their 95 % intervals and everything they came from."""

    parameters: dict[str, float]                 # the six names of PARAMETERS
    intervals: dict[str, tuple[float, float]]    # 95 %: see ``methods``
    std: dict[str, float]
    methods: dict[str, str]                      # how each interval was obtained
    J: float                                     # kg m^2, the inertia assumed
    T_offset: float                              # N.m, the constant torque seen by the sweep
    static: StaticFit
    presliding: PreslidingFit
    points: HoldPoints
    data: PreslidingData
    record: ExperimentRecord
    warnings: list[str]
    seed: int
    out: Path | None = None
    files: dict[str, Path] = dataclasses.field(default_factory=dict)


def _split(overrides: Mapping[str, Any] | None, driver: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """("experiment.x" -> settings, the rest -> the system)."""
    mine, rest = {}, {}
    for full, value in (overrides or {}).items():
        if full.startswith(driver + "."):
            mine[full.split(".", 1)[1]] = value
        else:
            rest[full] = value
    return mine, rest


def identify(system_path: str | Path | None, *, parameter_sets: Sequence[str] = (),
             overrides: Mapping[str, Any] | None = None, backend: str = "fmu", out: str | Path | None = None,
             seed: int = 0, plant: Component | None = None) -> IdentificationResult:
    """Identify the friction of the system's plant (or of ``plant``).

    Parameters
    ----------
    system_path : str or Path or None
        The system file (.ssp, SSP folder or .ssd); its component ``plant`` is the plant
        (an FMU with ``backend="fmu"``, the same model in process with ``"inprocess"``),
        with the system's start values, ``parameter_sets`` and ``overrides``. With
        ``plant`` given, the system (if any) only supplies the controller's nominal J.
    overrides : mapping
        "component.variable" -> value; ``experiment.NAME`` sets the experiment
        (:class:`.plan.ExperimentParams`: limits, torque limit, time budget, speeds, ...).
    out : str or Path or None
        Folder for parameters.json, fit.json, controller.ssv, plant.ssv, report.md, the
        figures and experiment.csv (the recording), one output set with DIR/meta.json
        (orchestrator/cosim/outputs.py): published whole when the fit is done; when the
        experiment stops early (a limit, a signal) or the fit is interrupted, the set is
        experiment.csv alone (the rows recorded), marked so in meta.json; with nothing
        recorded the previous results are untouched. Nothing is written when None.
    seed : int
        Seed of the bootstraps behind the confidence intervals.
    plant : Component or None
        Any component with the plant's interface (input u; outputs q, q_dot, u_applied)
        in place of the system's plant, e.g. the hardware adapter. It is initialized
        here (with the ``<its name>.*`` overrides) and not closed: its owner closes it.

    Raises UsageError (one line: what is wrong and what to do) for bad settings, a
    limit hit, and data that cannot determine the parameters; everything that can be
    checked before the experiment is (:func:`check_identify`).
    """
    plan = check_identify(system_path, parameter_sets=parameter_sets, overrides=overrides, backend=backend,
                          out=out, seed=seed, plant=plant)
    if plan.out is None:
        return analyse(_experiment(plan, None), seed)
    with OutputFolder(plan.out, "--out") as outset:
        csv = outset.staging / "experiment.csv"
        try:
            record = _experiment(plan, csv)
        except (UsageError, signals.Stopped) as exc:
            _keep_recording(outset, csv, "interrupted" if isinstance(exc, signals.Stopped) else "failed", exc)
            if isinstance(exc, UsageError):
                raise UsageError(str(exc).replace(str(csv), str(plan.out / "experiment.csv"))) from None
            raise
        try:
            result = analyse(record, seed)
        except (UsageError, signals.Stopped) as exc:  # the fit: the experiment's recording is whole
            _keep_recording(outset, csv, "interrupted" if isinstance(exc, signals.Stopped) else "failed", exc,
                            phase="fit")
            raise
        from .report import write_outputs

        written = write_outputs(result, outset.staging)
        outset.publish("completed", command="identify", parameters=result.parameters, seed=seed)
        result.out = plan.out
        result.files = {k: plan.out / p.relative_to(outset.staging) for k, p in written.items()}
    return result


@dataclasses.dataclass
class IdentifyPlan:
    """An identification checked before anything starts (:func:`check_identify`)."""

    system: str | Path | None
    parameter_sets: Sequence[str]
    settings: Any          # ExperimentParams
    mine: dict[str, Any]   # experiment.* as given
    rest: dict[str, Any]   # the system's overrides
    backend: str
    out: Path | None
    plant: Component | None


def check_identify(system_path, *, parameter_sets=(), overrides=None, backend="fmu", out=None, seed=0,
                   plant=None) -> IdentifyPlan:
    """Everything an identification can be told wrong before it starts (UsageError): the
    experiment's settings, the seed, the output folder, and the system read in place (its
    plant and every start value)."""
    from orchestrator.cosim.inputs import check_seed
    from orchestrator.cosim.outputs import check_writable_folder
    from orchestrator.cosim.system import RunOptions, check_run

    mine, rest = _split(overrides, DRIVER)
    settings = experiment_settings(mine)
    check_seed(seed)
    out = Path(out) if out is not None else None
    if out is not None:
        check_writable_folder(out, "--out")
    if plant is None:
        if system_path is None:
            raise UsageError("identify needs a system file or a plant component")
        plan = check_run(system_path, RunOptions(parameter_sets=parameter_sets, overrides=rest, backend=backend))
        names = [c.name for c in plan.system.components]
        if PLANT not in names:
            raise UsageError(f"{system_path} has no component {PLANT!r}; components: {', '.join(names)}")
    else:
        others = {k: v for k, v in rest.items() if k.split(".", 1)[0] != plant.name}
        if others and system_path is None:
            raise UsageError(f"--set {next(iter(others))}: with a plant component and no system, only "
                             f"{plant.name}.* and experiment.* can be set")
        if system_path is not None:
            check_run(system_path, RunOptions(parameter_sets=parameter_sets, overrides=others, backend="inprocess"))
    return IdentifyPlan(system_path, parameter_sets, settings, mine, rest, backend, out, plant)


def _experiment(plan: IdentifyPlan, csv: Path | None) -> ExperimentRecord:
    settings, rest = plan.settings, plan.rest
    if plan.plant is not None:
        plant = plan.plant
        plant_values = {k.split(".", 1)[1]: v for k, v in rest.items() if k.split(".", 1)[0] == plant.name}
        others = {k: v for k, v in rest.items() if k.split(".", 1)[0] != plant.name}
        system_J = _system_inertia(plan.system, plan.parameter_sets, others) if plan.system is not None else None
        return run_experiment(plant, _with_inertia(settings, plan.mine, system_J), plant_values, csv)
    with open_system(plan.system, plan.backend, plan.parameter_sets, rest) as system:
        comps = {c.name: c for c in system.components}
        settings = _with_inertia(settings, plan.mine, system.start_values.get(CONTROLLER, {}).get("J"))
        return run_experiment(comps[PLANT], settings, system.start_values.get(PLANT, {}), csv)


def _keep_recording(outset, csv: Path, status: str, exc: BaseException, phase: str = "experiment") -> None:
    """An experiment that stopped early: its recording alone is the set, marked so; nothing
    recorded: the previous results stay."""
    if not csv.exists():
        return
    with open(csv, "rb") as f:
        if f.read(1 << 16).count(b"\n") < 2:  # a header alone: nothing recorded
            return
    outset.publish(status, command="identify", phase=phase, reason=" ".join(str(exc).split()) or type(exc).__name__)


def _system_inertia(system_path, parameter_sets, overrides) -> float | None:
    """The controller's nominal J in the system's start values (read in place; nothing is run)."""
    from orchestrator.cosim.ssp import describe_system

    key = f"{CONTROLLER}.J"
    if key in (overrides or {}):
        return float(overrides[key])
    return describe_system(system_path).start_values(list(parameter_sets)).get(CONTROLLER, {}).get("J")


def _with_inertia(settings, mine: Mapping[str, Any], system_J: float | None):
    """experiment.J: as set, else the system's nominal J, else the paper's."""
    if "J" in mine:
        return settings
    return experiment_settings({**settings.flat(), "J": float(system_J) if system_J is not None else J_PAPER})


def analyse(record: ExperimentRecord, seed: int = 0) -> IdentificationResult:
    """The fits on a recorded experiment (UsageError when the data cannot tell)."""
    points = hold_points(record)
    static = fit_static(points, seed=seed)
    data = presliding_data(record)
    check_excitation(data, record.params.presliding_fraction)
    fixed = {k: static.values[k] for k in STEADY_STATE}
    pre = fit_presliding(data, fixed, static.cov, record.params.J, record.plan.segments, seed=seed)
    parameters = {**fixed, **pre.values}
    parameters = {k: float(parameters[k]) for k in PARAMETERS}
    intervals = {k: static.ci95[k] for k in fixed}
    std = {k: static.std_bootstrap[k] for k in fixed}
    for k in DYNAMIC:
        std[k] = pre.std[k]
        intervals[k] = (parameters[k] - Z95 * pre.std[k], parameters[k] + Z95 * pre.std[k])
    methods = {k: f"seeded parametric bootstrap of the sweep's hold means ({static.bootstrap} refits), "
                  "percentile interval" for k in fixed}
    for k in DYNAMIC:
        methods[k] = ("normal interval from the Jacobian block-sandwich covariance + the static parameters' "
                      "covariance propagated + a seeded bootstrap over the encoder grid")
    return IdentificationResult(parameters, {k: intervals[k] for k in PARAMETERS}, {k: std[k] for k in PARAMETERS},
                                {k: methods[k] for k in PARAMETERS}, record.params.J, static.values["T_off"],
                                static, pre, points, data, record, _warnings(static, pre, data), seed)


def _warnings(static: StaticFit, pre: PreslidingFit, data: PreslidingData) -> list[str]:
    out = []
    if static.chi2_reduced > 4.0:
        out.append(f"the static map fits the sweep's points worse than their scatter (reduced chi-square "
                   f"{static.chi2_reduced:.3g}): the friction may not follow g(v) sgn(v) + sigma_2 v")
    if data.resolution and pre.residual_rms > 1.0 * data.resolution:
        out.append(f"the pre-sliding residual is {pre.residual_rms / data.resolution:.2g} counts rms (quantization "
                   "alone gives 0.29): the LuGre model does not explain the response well")
    if pre.max_load > 0.8:
        out.append(f"the torque tests loaded the bristles to {pre.max_load:.2f} of break-away: the response is "
                   "close to sliding; lower experiment.presliding_fraction")
    if not all(math.isfinite(v) for v in pre.std.values()):
        out.append("the pre-sliding fit's covariance is not finite: sigma_0 and sigma_1 are poorly determined")
    return out
