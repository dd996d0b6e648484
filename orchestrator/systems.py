"""The shipped system: systems/ballscrew.ssp (four FMUs, connections, parameter sets).

Parameter sets (SSV), per component; the first is the default:

- trajectory: R1 (default), R2, R3
- plant: S1 (default: every parameter at the benchmark value), S2, S3, S4
- controller: ABFORO (default), AB, ABFO, oracle-S1 .. oracle-S4 (mode 3 with the
  nominal model set to that scenario's true friction)
- estimator: default

so ``cosim run systems/ballscrew.ssp --parameter-set S2 --parameter-set AB`` is the AB
row of scenario S2, and libcosim's ``parameterSetName`` selects the same sets.
"""
from __future__ import annotations

from pathlib import Path

from fmus.models.blocks import BLOCKS

from .benchmark import COMPONENTS, CONNECTIONS, MODES, REFERENCES, SCENARIOS, STEP, STOP_TIME, oracle_parameters
from .master import Connection
from .ssp import ComponentDescription, Connector, ParameterSet, SystemDescription, write_ssp

DEFAULT_MODE = "ABFORO"


def _relative(values: dict[str, float], component: str) -> dict[str, float]:
    prefix = component + "."
    return {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}


def _defaults(model: str) -> dict[str, float]:
    return {v.name: v.start for v in BLOCKS[model].variables() if v.causality == "parameter"}


def parameter_sets() -> dict[str, list[tuple[str, dict[str, float]]]]:
    sets: dict[str, list[tuple[str, dict[str, float]]]] = {}
    sets["trajectory"] = [("R1", {**_defaults("Trajectory"), **_relative(REFERENCES["R1"], "trajectory")})]
    sets["trajectory"] += [(r, _relative(REFERENCES[r], "trajectory")) for r in ("R2", "R3")]
    sets["plant"] = [("S1", _defaults("BallScrewPlant"))]
    sets["plant"] += [(s, _relative(SCENARIOS[s], "plant")) for s in ("S2", "S3", "S4")]
    ctrl = [(DEFAULT_MODE, {**_defaults("BacksteppingController"), **_relative(MODES[DEFAULT_MODE], "controller")})]
    ctrl += [(m, _relative(MODES[m], "controller")) for m in MODES if m not in (DEFAULT_MODE, "oracle")]
    for s in SCENARIOS:
        plant = _relative(SCENARIOS[s], "plant")
        ctrl.append((f"oracle-{s}", {**_relative(MODES["oracle"], "controller"),
                                      **_relative(oracle_parameters(plant), "controller")}))
    sets["controller"] = ctrl
    sets["estimator"] = [("default", _defaults("DekfRnnEstimator"))]
    return sets


def ballscrew_description() -> SystemDescription:
    comps = []
    sets = parameter_sets()
    for name, model in COMPONENTS.items():
        block = BLOCKS[model]
        connectors = [Connector(v.name, v.causality, v.type) for v in block.signals]
        types = {v.name: v.type for v in block.variables()}
        psets = [ParameterSet(set_name, values, f"resources/{name}_{set_name}.ssv",
                              {k: types[k] for k in values})
                 for set_name, values in sets.get(name, [])]
        comps.append(ComponentDescription(name, f"resources/{model}.fmu", connectors, psets))
    conns = [(c.src, c.src_var, c.dst, c.dst_var) for c in map(Connection.parse, CONNECTIONS)]
    return SystemDescription("ballscrew", comps, conns, 0.0, STOP_TIME, STEP)


def build_system(fmu_dir: str | Path, out: str | Path = "systems/ballscrew.ssp") -> Path:
    """Write the shipped .ssp with copies of the FMUs from fmu_dir."""
    fmu_dir = Path(fmu_dir)
    files = {}
    for model in COMPONENTS.values():
        fmu = fmu_dir / f"{model}.fmu"
        if not fmu.exists():
            from .errors import UsageError
            raise UsageError(f"{fmu} is missing; run 'cosim build' first")
        files[f"resources/{model}.fmu"] = fmu
    return write_ssp(out, ballscrew_description(), files)
