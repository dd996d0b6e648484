"""The shipped system: systems/ballscrew.ssp (four FMUs, connections, parameter sets).

Parameter sets (SSV), per component, from :func:`.experiment.parameter_sets`; the first
is the default and lists every parameter of the component at its value:

- trajectory: R1 (default), R2, R3
- plant: S1 (default: every parameter at the benchmark value), S2, S3, S4
- controller: ABFORO (default), AB, ABFO, oracle-S1 .. oracle-S4 (mode 3 with the
  nominal model set to that scenario's true friction)
- estimator: default

so ``cosim run systems/ballscrew.ssp --parameter-set S2 --parameter-set AB`` is the AB
row of scenario S2, and libcosim's ``parameterSetName`` selects the same sets.

The system's own parameter set ``nominal`` (resources/nominal.ssv, mapped by
resources/nominal.ssm onto controller.J, controller.T_c .. sigma_2 and estimator.J) is
the nominal model, once: ``--set nominal.J=0.3`` sets the inertia the controller and the
estimator assume.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmus.models import MODELS, NominalParams

from orchestrator.cosim.errors import OutputError, UsageError
from orchestrator.cosim.master import Connection
from orchestrator.cosim.outputs import OutputLock, check_writable, check_writable_folder
from orchestrator.cosim.ssp import (ComponentDescription, Connector, ParameterSet, SystemDescription,
                                    SystemParameters, write_ssp)

from .experiment import COMPONENTS, CONNECTIONS, NOMINAL, STEP, STOP_TIME, nominal_targets, parameter_sets


def ballscrew_description() -> SystemDescription:
    comps = []
    sets = parameter_sets()
    for name, identifier in COMPONENTS.items():
        model = MODELS[identifier]
        variables = model.variables()
        defaults = {v.name: v.start for v in variables if v.causality == "parameter"}
        types = {v.name: v.type for v in variables}
        connectors = [Connector(v.name, v.causality, v.type) for v in model.inputs + model.outputs]
        named = sets.get(name, [])
        psets = []
        for k, (set_name, values) in enumerate(named):
            values = {**defaults, **values} if k == 0 else values
            psets.append(ParameterSet(set_name, values, f"resources/{name}_{set_name}.ssv",
                                      {var: types[var] for var in values}))
        comps.append(ComponentDescription(name, f"resources/{identifier}.fmu", connectors, psets))
    conns = [(c.src, c.src_var, c.dst, c.dst_var) for c in map(Connection.parse, CONNECTIONS)]
    nominal = SystemParameters(NOMINAL, NominalParams().flat(), nominal_targets(), f"resources/{NOMINAL}.ssv",
                               f"resources/{NOMINAL}.ssm")
    return SystemDescription("ballscrew", comps, conns, 0.0, STOP_TIME, STEP, system_parameters=[nominal])


def build_system(fmu_dir: str | Path, out: str | Path = "systems/ballscrew.ssp") -> Path:
    """Write the shipped .ssp with copies of the FMUs from fmu_dir."""
    fmu_dir = Path(fmu_dir)
    files = {}
    for identifier in COMPONENTS.values():
        fmu = fmu_dir / f"{identifier}.fmu"
        if not fmu.exists():
            raise UsageError(f"{fmu} is missing; run 'cosim build' first")
        files[f"resources/{identifier}.fmu"] = fmu
    return write_ssp(out, ballscrew_description(), files)


@dataclass(frozen=True)
class BuildTarget:
    """Where ``cosim build`` puts the FMUs and the system file, checked before anything is built.

    With ``--out DIR`` and no ``--system``, the system goes to DIR too (DIR/ballscrew.ssp):
    a build of other FMUs (FMI 3.0, standalone) never rewrites the shipped system.
    """

    fmu_dir: Path
    system: Path
    standalone: bool = False
    fmi_version: int = 2

    @classmethod
    def check(cls, fmu_dir, system, *, default_dir: str, default_system: str, standalone: bool = False,
              fmi_version: int = 2) -> "BuildTarget":
        from fmus.build import FMI_VERSIONS, check_standalone

        out = Path(fmu_dir) if fmu_dir else Path(default_dir)
        ssp = Path(system) if system else (out / Path(default_system).name if fmu_dir else Path(default_system))
        check_writable_folder(out, "--out")
        if ssp.is_dir():
            raise UsageError(f"--system {ssp} is a folder; give the system file's name, ending in .ssp")
        if ssp.suffix.lower() != ".ssp":
            raise UsageError(f"--system {ssp}: the name must end in .ssp")
        check_writable(ssp, "--system")
        if fmi_version not in FMI_VERSIONS:
            raise UsageError(f"--fmi-version {fmi_version}: use {' or '.join(map(str, FMI_VERSIONS))}")
        if standalone:
            check_standalone()
        return cls(out, ssp, standalone, fmi_version)

    def build(self, force: bool = False) -> tuple[list[Path], Path]:
        """The FMUs, then the system file; one writer at a time for each (their locks).
        Each FMU and the system file is renamed into place whole: an interrupted or
        failed build leaves each of them as it was before or new, never half-written."""
        from fmus.build import build_all

        made = not self.fmu_dir.exists()
        try:
            with OutputLock(self.fmu_dir, "--out"), OutputLock(self.system, "--system"):
                fmus = build_all(self.fmu_dir, force=force, standalone=self.standalone, fmi_version=self.fmi_version)
                return fmus, build_system(self.fmu_dir, self.system)
        except BaseException as exc:
            if made and self.fmu_dir.is_dir() and not any(self.fmu_dir.iterdir()):
                self.fmu_dir.rmdir()  # made for this build, which left nothing in it
            if not isinstance(exc, OSError):
                raise
            raise OutputError(f"cannot build into {self.fmu_dir} and {self.system}: {exc.strerror or exc}"
                              f"{' (' + str(exc.filename) + ')' if exc.filename else ''}; every FMU and system "
                              "file there is whole, as before or new") from None
