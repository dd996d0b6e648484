"""The FMUs: freshly built, validated, equal to the in-process models, used by other tools.

Every test runs for every model in ``fmus.models.MODELS``. The FMUs are built
once per session into a temporary folder (fresh, not fmus/dist).
"""
from __future__ import annotations

import gc
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmus.build import BUILD_INFO, build_all, build_fmu, source_hash
from fmus.models import MODELS
from orchestrator.cosim.components import Component, ModelComponent
from orchestrator.cosim.errors import CosimError, FMIError, UsageError
from orchestrator.cosim.fmu import FMUComponent
from orchestrator.cosim.master import Connection, Master
from orchestrator.study.experiment import COMPONENTS, CONNECTIONS, RECORD, by_component, run_values
from orchestrator.study.runner import run_closed_loop

IDS = list(MODELS)
H = 1e-3
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("dist")
    t0 = time.perf_counter()
    paths = build_all(out, force=True)
    print(f"\nbuilt {len(paths)} FMUs in {time.perf_counter() - t0:.2f} s")
    return {p.stem: p for p in paths}


def scripted_inputs(names, n: int, seed: int) -> np.ndarray:
    """Smooth signals plus seeded noise, one column per input (O(0.1) each)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    cols = [0.1 * np.sin(2 * np.pi * (0.7 + 0.4 * j) * t + rng.uniform(0, 2 * np.pi))
            + 0.01 * rng.standard_normal(n) for j in range(len(names))]
    return np.column_stack(cols) if cols else np.zeros((n, 0))


def lockstep(components, n: int, inputs: np.ndarray, steps=None) -> list[np.ndarray]:
    """Drive components with the same inputs; returns each one's outputs, one row per step."""
    first = components[0]
    ins, outs = first.inputs(), first.outputs()
    handles = [(c, c.refs(ins) if ins else None, c.refs(outs)) for c in components]
    rows = [[] for _ in components]
    t = 0.0
    for k in range(n):
        dt = H if steps is None else steps[k]
        for (c, ri, ro), row in zip(handles, rows):
            if ri is not None:
                c.set(ri, list(inputs[k]))
            row.append(c.get(ro))  # feedthrough outputs at t_k
            c.do_step(t, dt)
        t += dt
    return [np.array(r) for r in rows]


# -- build and validation ---------------------------------------------------------------
def recorded(fmu: Path) -> dict:
    with zipfile.ZipFile(fmu) as zf:
        return json.loads(zf.read(BUILD_INFO))


def test_build_is_skipped_when_up_to_date(fmus, tmp_path):
    first = build_all(tmp_path, identifiers=["Trajectory"])[0]
    stamp = first.stat().st_mtime_ns
    again = build_all(tmp_path, identifiers=["Trajectory"])[0]
    assert again.stat().st_mtime_ns == stamp
    info = recorded(first)
    assert info["hash"] == source_hash()
    assert info["models_package"] == f"ballscrew_models_{info['hash']}"
    assert info["slave_module"] == f"Trajectory_slave_{info['hash']}"


_LOAD_THEN_BUILD = textwrap.dedent("""
    import os, sys, zipfile
    from orchestrator.cosim.fmu import FMUComponent
    from fmus.build import build_all

    c = FMUComponent("plant", sys.argv[1])  # our FMU in process: sys.path gets its copy of pythonfmu
    c.initialize(0.0, 1.0)
    c.do_step(0.0, 1e-3)
    c.close()
    import pythonfmu
    print("imported from", pythonfmu.__file__)
    for fmu in build_all(sys.argv[2], identifiers=["Trajectory"]):
        print(sorted(n for n in zipfile.ZipFile(fmu).namelist() if n.startswith("binaries/")))
    sys.stdout.flush()
    os._exit(0)  # pythonfmu's library can abort at interpreter exit (tests/conftest.py)
""")


def test_a_build_after_loading_an_fmu_in_the_same_process_has_its_library(fmus, tmp_path):
    # the FMU's own copy of pythonfmu (no binaries) shadows the installed one once an FMU has
    # run in process; the build must still take the shared library from the installed package
    run = subprocess.run([sys.executable, "-c", _LOAD_THEN_BUILD, str(fmus["BallScrewPlant"]), str(tmp_path)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    assert "fmu_BallScrewPlant_" in run.stdout  # the situation arose: pythonfmu came from the FMU
    assert run.stdout.strip().splitlines()[-1] == "['binaries/linux64/Trajectory.so', 'binaries/win64/Trajectory.dll']"


@pytest.mark.parametrize("ident", IDS)
def test_fmpy_validate_is_clean(fmus, ident):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus[ident])) == []
    cli = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmus[ident])],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0 and "No problems found" in cli.stdout, cli.stdout + cli.stderr


@pytest.mark.parametrize("ident", IDS)
def test_fmutool_check_is_clean(fmus, ident):
    cli = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox", "-input", str(fmus[ident]), "-check"],
                         capture_output=True, text=True, timeout=120)
    text = cli.stdout + cli.stderr
    assert cli.returncode == 0, text
    assert "ERROR" not in text and "compliant with FMI-2.0" in text and "No semantic error" in text, text


@pytest.mark.parametrize("ident", IDS)
def test_model_description_is_honest(fmus, ident):
    from fmpy import read_model_description

    md = read_model_description(str(fmus[ident]))
    cs = md.coSimulation
    assert cs.modelIdentifier == ident
    assert (cs.needsExecutionTool, cs.canHandleVariableCommunicationStepSize, cs.canInterpolateInputs,
            cs.canBeInstantiatedOnlyOncePerProcess, cs.canGetAndSetFMUstate, cs.canSerializeFMUstate) == (
        False, True, False, False, True, True)
    units = {u.name for u in md.unitDefinitions}
    block = MODELS[ident]
    by_name = {v.name: v for v in md.modelVariables}
    assert list(by_name) == [v.name for v in block.variables()]
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    for v in block.variables():
        mv = by_name[v.name]
        assert mv.causality == v.causality and mv.type == v.type
        assert (mv.unit or "1") == (v.unit or "1") and (mv.unit is None or mv.unit in units)
        assert float(mv.start) == v.start
        if v.causality == "parameter":  # tunable: the controller's gains, the estimator's learning
            assert mv.variability == ("tunable" if block.Params.flat_params()[v.name].spec.tunable else "fixed")
        if v.causality == "output":
            assert mv.initial == "exact"
            assert deps[v.name] == sorted(v.depends_on, key=list(by_name).index)  # "" when none
    assert set(deps) == {v.name for v in block.variables() if v.causality == "output"}
    if ident == "BallScrewPlant":
        assert all(d == [] for d in deps.values())  # a plant output depends on no input
    if ident == "BacksteppingController":
        assert set(deps["u"]) == {v.name for v in block.variables() if v.causality == "input"}


# -- equal to the in-process blocks ----------------------------------------------------------
@pytest.mark.parametrize("ident", IDS)
def test_fmu_equals_the_block(fmus, ident):
    n = 1000
    fmu, block = FMUComponent(ident, fmus[ident]), ModelComponent(ident, ident)
    try:
        for c in (fmu, block):
            c.set_start_values({})
            c.initialize(0.0, None)
        inputs = scripted_inputs(fmu.inputs(), n, seed=1)
        steps = np.where(np.arange(n) % 3 == 2, 0.5 * H, H)  # variable communication steps
        a, b = lockstep([fmu, block], n, inputs, steps)
    finally:
        fmu.close()
    assert np.all(np.isfinite(b))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)  # measured: identical


def test_two_plants_with_different_parameters_stay_independent(fmus):
    n = 500
    params = ({}, {"friction_scale": 1.4, "J": 0.3, "counts_per_rev": 10000})
    fmu = [FMUComponent(f"plant{i}", fmus["BallScrewPlant"]) for i in range(2)]
    ref = [ModelComponent(f"plant{i}", "BallScrewPlant") for i in range(2)]
    try:
        for c, p in zip(fmu + ref, params + params):
            c.set_start_values(p)
            c.initialize(0.0, None)
        inputs = 2.0 * scripted_inputs(["u"], n, seed=2)
        out = lockstep([fmu[0], fmu[1], ref[0], ref[1]], n, inputs)  # calls interleaved
    finally:
        for c in fmu:
            c.close()
    np.testing.assert_array_equal(out[0], out[2])
    np.testing.assert_array_equal(out[1], out[3])
    assert np.abs(out[0] - out[1]).max() > 1e-3


# -- state -----------------------------------------------------------------------------------
@pytest.mark.parametrize("ident", IDS)
def test_rollback_100_steps_is_bit_identical(fmus, ident):
    fmu = FMUComponent(ident, fmus[ident])
    try:
        fmu.set_start_values({})
        fmu.initialize(0.0, None)
        inputs = scripted_inputs(fmu.inputs(), 300, seed=3)
        ins, outs = fmu.refs(fmu.inputs()), fmu.refs(fmu.outputs())

        def run(k0, k1):
            rows = []
            for k in range(k0, k1):
                if fmu.inputs():
                    fmu.set(ins, list(inputs[k]))
                rows.append(fmu.get(outs))
                fmu.do_step(k * H, H)
            return np.array(rows + [fmu.get(outs)])

        run(0, 100)
        saved = fmu.get_state()  # serialized
        raw = fmu._fmu.getFMUstate()  # and fmi2GetFMUstate's own handle
        first = run(100, 200)
        fmu.set_state(saved)
        again = run(100, 200)
        fmu._fmu.setFMUstate(raw)
        third = run(100, 200)
        fmu._fmu.freeFMUstate(raw)
    finally:
        fmu.close()
    assert first.tobytes() == again.tobytes() == third.tobytes()


@pytest.mark.parametrize("ident", IDS)
@pytest.mark.parametrize("fresh", ["instantiated", "initialized-differently"])
def test_serialized_state_continues_in_a_fresh_instance(fmus, ident, fresh):
    block = MODELS[ident]
    a, b = FMUComponent("a", fmus[ident]), FMUComponent("b", fmus[ident])
    try:
        a.set_start_values({})
        a.initialize(0.0, None)
        if fresh == "initialized-differently":  # other parameters: the state must bring its own
            reals = [v for v in block.variables() if v.causality == "parameter" and v.type == "Real" and v.start > 0]
            b.set_start_values({reals[0].name: reals[0].start * 1.5})
            b.initialize(0.0, None)
        inputs = scripted_inputs(a.inputs(), 200, seed=4)
        ins = a.refs(a.inputs()) if a.inputs() else None
        for k in range(100):
            if ins is not None:
                a.set(ins, list(inputs[k]))
            a.do_step(k * H, H)
        b.set_state(a.get_state())
        out = lockstep([a, b], 100, inputs[100:], None)
    finally:
        a.close()
        b.close()
    assert out[0].tobytes() == out[1].tobytes()


@pytest.mark.parametrize("ident", IDS)
def test_reset_reruns_bit_identically(fmus, ident):
    """fmi2Reset: back to the instantiated state (start values too); the rerun repeats the run."""
    block = MODELS[ident]
    changed = next(v for v in block.variables() if v.causality == "parameter" and v.type == "Real" and v.start > 0)
    fmu = FMUComponent(ident, fmus[ident])
    inputs = scripted_inputs(fmu.inputs(), 150, seed=7)
    ins = fmu.refs(fmu.inputs()) if fmu.inputs() else None
    outs, par = fmu.refs(fmu.outputs()), fmu.refs([changed.name])

    def run():
        rows = []
        for k in range(150):
            if ins is not None:
                fmu.set(ins, list(inputs[k]))
            rows.append(fmu.get(outs))
            fmu.do_step(k * H, H)
        return np.array(rows + [fmu.get(outs)])

    try:
        fmu.set_start_values({changed.name: changed.start * 1.25})
        fmu.initialize(0.0, None)
        first = run()
        fmu.reset()
        assert fmu.get(par) == [changed.start]  # every variable back at its start value
        fmu.set_start_values({changed.name: changed.start * 1.25})
        fmu.initialize(0.0, None)
        again = run()
    finally:
        fmu.close()
    assert first.tobytes() == again.tobytes()


TUNINGS = {
    "BacksteppingController": {"k_1": 30.0, "k_2": 60.0, "gamma_0": 1e4, "gamma_3": 1e6, "gamma_4": 20.0, "rho": 2.0},
    "DekfRnnEstimator": {"learning": 0},
}


@pytest.mark.parametrize("ident", list(TUNINGS))
def test_tunable_parameters_change_between_steps(fmus, ident):
    """Set between two steps by the master: the FMU retunes like the model, the state kept."""
    n, at = 400, 200
    start = {"mode": 2} if ident == "BacksteppingController" else {"learning_delay": 0.0, "dead_zone": 0.0}
    fmu, block, untuned = FMUComponent("fmu", fmus[ident]), ModelComponent("block", ident), ModelComponent("u", ident)
    comps = [fmu, block, untuned]
    inputs = scripted_inputs(fmu.inputs(), n, seed=8)
    try:
        for c in comps:
            c.set_start_values(start)
            c.initialize(0.0, None)
        before = lockstep(comps, at, inputs[:at])
        for c in (fmu, block):
            c.set(c.refs(list(TUNINGS[ident])), list(TUNINGS[ident].values()))
        after = lockstep(comps, n - at, inputs[at:])
        with pytest.raises(FMIError, match=r"parameter J is fixed after initialization; tunable ones: "):
            fmu.set(fmu.refs(["J"]), [0.3])  # a fixed one is refused
    finally:
        fmu.close()
    a, b = np.vstack([before[0], after[0]]), np.vstack([before[1], after[1]])
    assert a.tobytes() == b.tobytes()
    assert np.abs(after[1] - after[2]).max() > 1e-6  # and the tuning did something


def test_retune_keeps_the_state_like_a_model_rebuilt_with_the_new_gains():
    """Model.retune(params) == a model built with those params that loads the same state."""
    from fmus.models import BacksteppingController, ControllerParams

    params = ControllerParams(mode=2)
    tuned = params.replace(**TUNINGS["BacksteppingController"])
    inputs = scripted_inputs([v.name for v in BacksteppingController.inputs], 300, seed=9)
    model = BacksteppingController(params)
    for k in range(150):
        model.update(k * H, inputs[k], H)
    rebuilt = BacksteppingController(tuned, start_time=model.t)
    rebuilt.load_state(model.state())
    model.retune(tuned)
    for k in range(150, 300):
        assert model.output(k * H, inputs[k]) == rebuilt.output(k * H, inputs[k])
        model.update(k * H, inputs[k], H)
        rebuilt.update(k * H, inputs[k], H)
    assert model.state() == rebuilt.state()
    with pytest.raises(ValueError, match="parameter J is fixed after initialization"):
        model.retune(tuned.replace(J=0.3))


# -- errors ------------------------------------------------------------------------------------
class RawFMU:
    """fmpy's FMU2Slave with a logger that keeps (status, category, message)."""

    def __init__(self, path: Path, logging_on: bool = True):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)

        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.dir = extract(str(path))
        self.log: list[tuple[int, str]] = []
        self.cb = fmi2CallbackFunctions()
        self.cb.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, cat, msg: self.log.append((status, msg.decode())))
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self.dir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="raw")
        self.fmu.instantiate(callbacks=self.cb, loggingOn=logging_on)
        self.c, self.dll = self.fmu.component, self.fmu.dll

    def set_real(self, name: str, value: float) -> int:
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        return self.dll.fmi2SetReal(self.c, (fmi2ValueReference * 1)(self.vr[name]), 1, (fmi2Real * 1)(value))

    def init(self) -> int:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        return self.dll.fmi2ExitInitializationMode(self.c)

    def do_step(self, t: float = 0.0) -> int:
        return self.dll.fmi2DoStep(self.c, t, H, 1)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def test_nan_input_is_refused_by_the_setter(fmus):
    """Our library: the setter returns fmi2Error with the reason logged and takes nothing, so
    the instance goes on (pythonfmu's library: tests/test_native.py)."""
    raw = RawFMU(fmus["BallScrewPlant"])
    try:
        assert raw.init() == 0
        assert raw.do_step(0.0) == 0
        assert raw.set_real("u", math.nan) == 3  # fmi2Error
        assert raw.log == [(3, "BallScrewPlant: input u = nan is not finite; check the component that drives it")]
        assert raw.do_step(H) == 0  # the refused value was not taken
    finally:
        raw.close()
    plant = FMUComponent("plant", fmus["BallScrewPlant"])
    try:
        plant.initialize(0.0, None)
        with pytest.raises(CosimError, match=r"plant: fmi2SetReal returned error: .*input u = inf is not finite") as err:
            plant.set(plant.refs(["u"]), [math.inf])
        # typed, like fmpy's FMICallException: the function and the status are kept
        assert isinstance(err.value, FMIError)
        assert (err.value.component, err.value.function, err.value.status) == ("plant", "fmi2SetReal", 3)
        assert "input u = inf is not finite" in err.value.messages[0]
        plant.do_step(0.0, H)
    finally:
        plant.close()


def test_parameter_out_of_range_is_an_error_at_initialization(fmus):
    raw = RawFMU(fmus["BallScrewPlant"])
    try:
        assert raw.set_real("J", -1.0) == 0  # checked with the others at initialization
        assert raw.init() == 3  # fmi2Error; every later step is refused
        msg = "initialization failed: PlantParams.J = -1 kg.m2 is out of range; allowed: (0, inf)"
        assert raw.log == [(3, msg)]
        assert raw.do_step() == 3
        assert raw.log[-1] == (3, f"BallScrewPlant: step at t = 0.0 s refused after an earlier error: {msg}")
    finally:
        raw.close()
    plant = FMUComponent("plant", fmus["BallScrewPlant"])
    others = [FMUComponent(ident, fmus[ident]) for ident in IDS]  # messages must not go to these
    try:
        plant.set_start_values({"T_s": 0.05})  # below T_c: a relation checked at initialization
        with pytest.raises(UsageError, match=r"plant: fmi2ExitInitializationMode returned error: initialization "
                                             r"failed: .*T_s.*T_c"):
            plant.initialize(0.0, None)
        assert all(c.messages == [] for c in others)
    finally:
        for c in [plant] + others:
            c.close()


def test_closing_removes_the_extracted_folder_also_after_errors(fmus, tmp_path):
    plant = FMUComponent("plant", fmus["BallScrewPlant"])
    folder = plant._dir
    assert folder.is_dir()
    plant.set_start_values({"J": -1.0})
    with pytest.raises(UsageError):
        plant.initialize(0.0, None)
    plant.close()
    plant.close()
    assert not folder.exists()
    broken = tmp_path / "broken.fmu"
    broken.write_bytes(b"not a zip")
    with pytest.raises(UsageError, match="not a readable FMU"):
        FMUComponent("x", broken)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_master_over_the_fmus_equals_the_in_process_run(fmus, algorithm):
    """The dependencies read from ModelStructure give the master the same stages."""
    n = 1000
    connections = [Connection.parse(c) for c in CONNECTIONS]
    start = by_component(run_values("S1", "R1", "ABFORO"))
    master = Master([FMUComponent(name, fmus[ident]) for name, ident in COMPONENTS.items()], connections, H,
                    algorithm)
    try:
        reference = Master([ModelComponent(name, ident) for name, ident in COMPONENTS.items()], connections, H,
                           algorithm)
        assert master.describe() == reference.describe()
        master.initialize(0.0, n * H, start)
        result, stats = master.run(0.0, n * H, RECORD)
    finally:
        master.close()
    expected, _ = run_closed_loop("S1", "R1", "ABFORO", stop_time=n * H, algorithm=algorithm)
    assert stats.steps == n
    for name in RECORD:
        np.testing.assert_array_equal(result[name], expected[name], err_msg=name)


# -- other importers ---------------------------------------------------------------------------
class LibcosimClock(Component):
    """Steps a component with libcosim's times: t_n = (n * 10^6 ns) / 1e9, h_n = t_n+1 - t_n.

    libcosim keeps time in integer nanoseconds and converts per call
    (slave_instance::do_step: to_double_time_point(t), to_double_duration(h, t)).
    """

    def __init__(self, inner: Component):
        self.inner, self.name, self.variables = inner, inner.name, inner.variables

    def set_start_values(self, values):
        self.inner.set_start_values(values)

    def initialize(self, start_time, stop_time):
        self.inner.initialize(start_time, stop_time)

    def refs(self, names):
        return self.inner.refs(names)

    def get(self, refs):
        return self.inner.get(refs)

    def set(self, refs, values):
        self.inner.set(refs, values)

    def do_step(self, t, dt):
        ns = round(dt * 1e9)
        k = round(t * 1e9) // ns
        t0, t1 = (k * ns) / 1e9, ((k + 1) * ns) / 1e9
        self.inner.do_step(t0, t1 - t0)


def test_libcosim_runs_the_closed_loop_like_the_jacobi_master(fmus):
    """libcosim's fixed-step algorithm (libcosim src/cosim/algorithm/fixed_step_algorithm.cpp):
    every slave steps from t_n with the inputs set before the step, then all outputs
    are read and transferred to the inputs (applied before the next step). Outputs at
    t_n are thus sampled with the inputs of t_n-1: orchestrator.master's Jacobi."""
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    n = 2000
    start = by_component(run_values("S1", "R1", "ABFO"))
    ex = CosimExecution.from_step_size(round(H * 1e9))
    index, vr, types = {}, {}, {}
    for name, ident in COMPONENTS.items():
        md = read_model_description(str(fmus[ident]))
        vr[name] = {v.name: v.valueReference for v in md.modelVariables}
        types[name] = {v.name: v.type for v in md.modelVariables}
        index[name] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmus[ident]), instance_name=name))
    for comp, values in start.items():
        for k, v in values.items():
            if types[comp][k] == "Real":
                assert ex.real_initial_value(index[comp], vr[comp][k], float(v))
            else:
                assert ex.integer_initial_value(index[comp], vr[comp][k], int(v))
    for c in map(Connection.parse, CONNECTIONS):
        assert ex.connect_real_variables(index[c.src], vr[c.src][c.src_var], index[c.dst], vr[c.dst][c.dst_var]) == 0
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    recorded = [r.split(".", 1) for r in RECORD]
    rows = []
    for k in range(n):
        assert ex.step(1), f"libcosim step {k} failed"
        rows.append([observer.last_real_values(index[c], [vr[c][v]])[0] for c, v in recorded])
    del observer, ex
    gc.collect()
    cosim = np.array(rows)  # after step k: t_k+1, rows 1.. of the master's result

    def master_rows(algorithm, wrap=lambda c: c):
        m = Master([wrap(ModelComponent(n_, m_)) for n_, m_ in COMPONENTS.items()],
                   [Connection.parse(c) for c in CONNECTIONS], H, algorithm)
        m.initialize(0.0, n * H, start)
        result, _ = m.run(0.0, n * H, RECORD)
        return np.column_stack([result[r] for r in RECORD])[1:]

    # the same clock: identical to the last bit
    assert cosim.tobytes() == master_rows("jacobi", LibcosimClock).tobytes()
    # the runner's clock (t_n = n h): differences from the last bit of t_n, amplified by
    # the DEKF's updates in the estimator's outputs
    result, _ = run_closed_loop("S1", "R1", "ABFO", stop_time=n * H, algorithm="jacobi")
    jacobi = np.column_stack([result[r] for r in RECORD])[1:]
    scale = 1.0 + np.abs(jacobi).max(axis=0)
    loop = [j for j, r in enumerate(RECORD) if not r.startswith("estimator.")]
    assert np.all(np.abs(cosim - jacobi)[:, loop] <= 1e-12 * scale[loop])
    assert np.all(np.abs(cosim - jacobi) <= 1e-5 * scale)
    # and it is not Gauss-Seidel
    gs = master_rows("gauss-seidel")
    assert np.abs(cosim - gs)[:, RECORD.index("controller.u")].max() > 1e-3


# -- self-contained and isolated -------------------------------------------------------------
_FMPY_ONLY_SCRIPT = textwrap.dedent("""
    import importlib.util, json, os, sys
    assert importlib.util.find_spec("pythonfmu") is None and importlib.util.find_spec("fmus") is None
    assert importlib.util.find_spec("scipy") is None
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path, inputs = sys.argv[1], json.loads(sys.argv[2])
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [v.name for v in md.modelVariables if v.causality == "input"]
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    unzipped = extract(path, os.path.join(os.getcwd(), "unzipped"))  # not a folder in /tmp left behind
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate(loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    rows = []
    for k, u in enumerate(inputs):
        if ins:
            fmu.setReal([vr[n] for n in ins], u)
        rows.append(fmu.getReal([vr[n] for n in outs]))
        fmu.doStep(k * 1e-3, 1e-3)
    fmu.terminate()
    fmu.freeInstance()
    print(json.dumps({"rows": rows, "numpy": __import__("numpy").__version__}))
    sys.stdout.flush()
    os._exit(0)  # pythonfmu's library can abort at interpreter exit (tests/conftest.py)
""")


def _distributions(names):
    """The installed distributions of ``names`` and everything they require (markers evaluated)."""
    from importlib.metadata import distribution

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    found, todo = {}, list(names)
    while todo:
        name = canonicalize_name(todo.pop())
        if name not in found:
            found[name] = dist = distribution(name)
            todo += [r.name for r in map(Requirement, dist.requires or [])
                     if r.marker is None or r.marker.evaluate({"extra": ""})]
    return list(found.values())


@pytest.fixture(scope="session")
def fmpy_only_python(tmp_path_factory) -> Path:
    """A virtual environment with only fmpy and numpy (and what fmpy requires): this
    environment's installed copies, linked into a new venv's site-packages, so no network,
    no cache from an earlier session, and the same versions as here."""
    folder = tmp_path_factory.mktemp("fmpy-numpy-venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True, timeout=300)
    python = folder / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               capture_output=True, text=True, check=True, timeout=60).stdout.strip())
    for dist in _distributions(["fmpy", "numpy"]):
        base = Path(dist.locate_file(""))
        for top in {Path(f).parts[0] for f in dist.files or [] if not str(f).startswith("..")} - {"__pycache__"}:
            if not (site / top).exists():
                (site / top).symlink_to(base / top)
    return python


@pytest.mark.parametrize("ident", IDS)
def test_fmu_runs_outside_the_repository_with_only_fmpy_and_numpy(fmus, fmpy_only_python, tmp_path, ident):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    fmu = shutil.copy(fmus[ident], elsewhere / f"{ident}.fmu")
    block = ModelComponent(ident, ident)
    block.initialize(0.0, None)
    n = 50
    inputs = scripted_inputs(block.inputs(), n, seed=5)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    run = subprocess.run([str(fmpy_only_python), "-c", _FMPY_ONLY_SCRIPT, str(fmu), json.dumps(inputs.tolist())],
                         cwd=elsewhere, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    rows = np.array(json.loads(run.stdout.splitlines()[-1])["rows"])
    (expected,) = lockstep([block], n, inputs)
    np.testing.assert_allclose(rows, expected, rtol=0, atol=1e-12)


def test_fmu_runs_in_a_c_host_told_only_which_python(fmus, tmp_path):
    """A non-Python host: our library finds libpython through the Python it is told
    (COSIM_FMU_PYTHON; else python3 on PATH), with no LD_PRELOAD and no PYTHONPATH."""
    from fmpy import extract, read_model_description

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    host = tmp_path / "host"
    subprocess.run([cc, "-O1", "-o", str(host), str(ROOT / "tests" / "fmi2_host.c"), "-ldl"], check=True)
    md = read_model_description(str(fmus["BallScrewPlant"]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = Path(extract(str(fmus["BallScrewPlant"]), tmp_path / "unzipped"))
    library = unzipped / "binaries" / "linux64" / "BallScrewPlant.so"
    args = [str(host), str(library), (unzipped / "resources").as_uri(), md.guid, str(vr["u"]), str(vr["q_true"]),
            "200", "0.3"]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD", "VIRTUAL_ENV")}
    run = subprocess.run(args, env=dict(env, COSIM_FMU_PYTHON=sys.executable), capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    block = ModelComponent("plant", "BallScrewPlant")
    block.initialize(0.0, None)
    (expected,) = lockstep([block], 200, np.full((200, 1), 0.3))
    q_true = np.array([float(x) for x in run.stdout.split()])
    np.testing.assert_array_equal(q_true[:-1], expected[1:, block.outputs().index("q_true")])
    missing = subprocess.run(args, env=dict(env, COSIM_FMU_PYTHON="/nonexistent/python3"), capture_output=True,
                             text=True, timeout=120)
    assert missing.returncode == 4  # fmi2Instantiate returned NULL, saying why
    assert "cannot run the FMU's Python code: /nonexistent/python3 did not run" in missing.stderr


CHANGED_PLANT = """

# --- test_fmus.py: a deliberately changed model -------------------------------------
_original_output = BallScrewPlant._output


def _changed_output(self, t, u):
    y = _original_output(self, t, u)
    return y._replace(q_true=y.q_true + 1.0)


BallScrewPlant._output = _changed_output
"""


@pytest.fixture(scope="session")
def changed_models(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("changed") / "models"
    shutil.copytree(ROOT / "fmus" / "models", folder, ignore=shutil.ignore_patterns("__pycache__"))
    with open(folder / "plant.py", "a") as f:
        f.write(CHANGED_PLANT)
    return folder


def test_two_builds_in_one_process_run_their_own_code(fmus, changed_models, tmp_path):
    changed = build_fmu("BallScrewPlant", tmp_path, models_dir=changed_models)
    assert recorded(changed)["hash"] != recorded(fmus["BallScrewPlant"])["hash"]
    n = 200
    inputs = scripted_inputs(["u"], n, seed=6)
    comps = [FMUComponent("changed", changed), FMUComponent("original", fmus["BallScrewPlant"]),
             ModelComponent("block", "BallScrewPlant")]
    try:
        for c in comps:
            c.initialize(0.0, None)
        new, old, ref = lockstep(comps, n, inputs)
    finally:
        for c in comps[:2]:
            c.close()
    q_true = comps[2].outputs().index("q_true")
    np.testing.assert_array_equal(old, ref)
    np.testing.assert_array_equal(np.delete(new, q_true, axis=1), np.delete(ref, q_true, axis=1))
    np.testing.assert_array_equal(new[1:, q_true], ref[1:, q_true] + 1.0)


def test_a_module_name_clash_fails_loudly(fmus, changed_models, tmp_path):
    """A build with the original's hash but other code: the modules' names clash."""
    original = FMUComponent("original", fmus["BallScrewPlant"])  # its modules are loaded now
    try:
        impostor = build_fmu("BallScrewPlant", tmp_path, models_dir=changed_models,
                             build_hash=recorded(fmus["BallScrewPlant"])["hash"])
        with pytest.raises(CosimError, match=r"(?s)instantiating BallScrewPlant.fmu failed: .*already loaded in this "
                                             r"process .* with other content"):
            FMUComponent("impostor", impostor)
        original.initialize(0.0, None)
        original.do_step(0.0, H)  # the first one is unharmed
    finally:
        original.close()
