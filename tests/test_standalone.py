"""Standalone FMUs in hosts without Python, and the loading failures that explain themselves.

- a C master (tests/fmi2_master.c) under ``env -i`` runs the closed loop of the four
  standalone FMUs and matches orchestrator.cosim.Master over the default FMUs;
- a standalone FMU in a Python of another version, no numpy, code of another build
  already loaded: each refuses to load with a message that names the fix, to the
  host's logger and, with logging off, to stderr.

Set COSIM_STANDALONE_RUNS=50 for the long repeat of the C master (a bench: about a
second a run); the default suite runs it three times.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmus.build import BUILD_INFO, build_all, build_fmu
from orchestrator.cosim.components import ModelComponent
from orchestrator.cosim.errors import FMIError
from orchestrator.cosim.fmu import FMUComponent
from orchestrator.cosim.master import Connection, Master
from orchestrator.study.experiment import COMPONENTS, CONNECTIONS, RECORD, by_component, run_values

ROOT = Path(__file__).resolve().parent.parent
H = 1e-3
N_STEPS = 1000
REPEATS = int(os.environ.get("COSIM_STANDALONE_RUNS", "3"))


@pytest.fixture(scope="session")
def standalone(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("standalone")
    return {p.stem: p for p in build_all(out, force=True, standalone=True)}


@pytest.fixture(scope="session")
def default_fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("default")
    return {p.stem: p for p in build_all(out)}


@pytest.fixture(scope="session")
def c_master(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    exe = tmp_path_factory.mktemp("cmaster") / "fmi2_master"
    subprocess.run([cc, "-O1", "-Wall", "-o", str(exe), str(ROOT / "tests" / "fmi2_master.c"), "-ldl"], check=True)
    return exe


def recorded(fmu: Path) -> dict:
    with zipfile.ZipFile(fmu) as zf:
        return json.loads(zf.read(BUILD_INFO))


def with_build_info(fmu: Path, out: Path, **changes) -> Path:
    """A copy of an FMU whose build_info.json has some entries changed (a faked build)."""
    info = {**recorded(fmu), **changes}
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            dst.writestr(item, json.dumps(info) if item.filename == BUILD_INFO else src.read(item.filename))
    return out


def extract(fmu: Path, into: Path):
    """(library, resource URI, GUID, value references) of an FMU unzipped into ``into``."""
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(into)
    md = read_model_description(str(fmu))
    library = into / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return library, (into / "resources").as_uri(), md.guid, {v.name: v.valueReference for v in md.modelVariables}


# -- the closed loop in a C host -----------------------------------------------------------
def write_plan(fmus: dict[str, Path], folder: Path, algorithm: str, start: dict, record: list[str]) -> Path:
    """The C master's plan: the system of orchestrator.study.experiment, connections in
    the order of the Python master's stages (Gauss-Seidel) or as declared (Jacobi)."""
    connections = [Connection.parse(c) for c in CONNECTIONS]
    master = Master([ModelComponent(name, ident) for name, ident in COMPONENTS.items()], connections, H, algorithm)
    stage = {(comp, var): k for k, st in enumerate(master.stages) for _, _, outs in st.gets for comp, var in outs}
    connections.sort(key=lambda c: stage[c.src, c.src_var])  # stable: Jacobi's are all stage 0
    lines, vrs = [], {}
    for name, ident in COMPONENTS.items():
        library, uri, guid, vrs[name] = extract(fmus[ident], folder / name)
        lines.append(f"fmu {name} {library} {uri} {guid}")
    types = {name: {v.name: v.type for v in ModelComponent(name, ident).instance.variables}
             for name, ident in COMPONENTS.items()}
    for comp, values in start.items():
        for var, value in values.items():
            kind = "real" if types[comp][var] == "Real" else "integer"
            lines.append(f"{kind} {comp} {vrs[comp][var]} {float(value)!r}")
    lines += [f"connect {c.src} {vrs[c.src][c.src_var]} {c.dst} {vrs[c.dst][c.dst_var]}" for c in connections]
    lines += [f"record {comp} {vrs[comp][var]}" for comp, var in (r.split(".", 1) for r in record)]
    lines.append(f"run {algorithm} {N_STEPS} {H!r}")
    plan = folder / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")
    return plan


def master_run(fmus: dict[str, Path], algorithm: str, start: dict) -> np.ndarray:
    """orchestrator.cosim.Master over FMUComponents: rows (t, RECORD...)."""
    master = Master([FMUComponent(name, fmus[ident]) for name, ident in COMPONENTS.items()],
                    [Connection.parse(c) for c in CONNECTIONS], H, algorithm)
    try:
        master.initialize(0.0, N_STEPS * H, start)
        result, _ = master.run(0.0, N_STEPS * H, RECORD)
    finally:
        master.close()
    return np.column_stack([result["time"]] + [result[r] for r in RECORD])


def run_clean(args, cwd: Path) -> subprocess.CompletedProcess:
    """``env -i``: no environment variable at all (no LD_PRELOAD, PYTHONPATH, PATH, HOME)."""
    return subprocess.run(["env", "-i", *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_standalone_fmus_record_their_python(standalone):
    """Our library finds the recorded CPython itself (resources/python_runtime.txt); it
    links no libpython (with pythonfmu's library, patchelf links it: tests/test_native.py)."""
    for ident, fmu in standalone.items():
        info = recorded(fmu)
        record = info["standalone"]
        assert record["prefix"] == sys.base_prefix and record["environment"] == sys.prefix
        assert info["python_versions"] == [f"{sys.version_info.major}.{sys.version_info.minor}"]
        assert str(Path(np.__file__).resolve().parent.parent) in record["site_packages"]
        assert info["native"] is not None
        with zipfile.ZipFile(fmu) as zf:
            binaries = [n for n in zf.namelist() if n.startswith("binaries/")]
            assert binaries == [f"binaries/linux64/{ident}.so"]  # this machine's platform only
            runtime = zf.read("resources/python_runtime.txt").decode()
        assert runtime == f"executable={record['executable']}\nlibpython={record['libpython']}\n"


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_c_master_with_no_environment_runs_the_closed_loop_like_the_master(standalone, default_fmus, c_master,
                                                                          tmp_path, algorithm):
    start = by_component(run_values("S1", "R1", "ABFORO"))  # all four models at work, the network learning
    plan = write_plan(standalone, tmp_path, algorithm, start, RECORD)
    run = run_clean([c_master, plan], tmp_path)
    assert run.returncode == 0, run.stderr
    c_rows = np.loadtxt(run.stdout.splitlines())
    expected = master_run(default_fmus, algorithm, start)  # the default FMUs in this Python process
    assert c_rows.shape == expected.shape == (N_STEPS + 1, 1 + len(RECORD))
    scale = 1.0 + np.abs(expected).max(axis=0)
    difference = np.abs(c_rows - expected) / scale
    print(f"\n{algorithm}: C master vs Master over FMUComponents, max |difference| / (1 + max|x|) = "
          f"{difference.max():.3g}")
    assert difference.max() <= 1e-9
    assert np.abs(expected[:, 1 + RECORD.index("estimator.T_d_hat")]).max() > 0  # the network did run


@pytest.mark.soak
def test_c_master_exits_0_every_time(standalone, c_master, tmp_path):
    """Also a check of the exit path: pythonfmu's library can abort at exit (tests/conftest.py)."""
    start = by_component(run_values("S1", "R1", "ABFORO"))
    plan = write_plan(standalone, tmp_path, "gauss-seidel", start, ["plant.q", "controller.u"])
    outputs, failures = set(), []
    for k in range(REPEATS):
        run = run_clean([c_master, plan], tmp_path)
        if run.returncode != 0:
            failures.append((k, run.returncode, run.stderr[-2000:]))
        outputs.add(run.stdout)
    print(f"\n{REPEATS} runs of the C master: {REPEATS - len(failures)} exited 0")
    assert failures == []
    assert len(outputs) == 1  # and every run gave the same numbers, to the last digit


def test_standalone_fmu_in_a_python_host_of_the_same_version(standalone):
    """A standalone FMU still runs in the Python that built it (its libpython is this one)."""
    fmu, block = FMUComponent("plant", standalone["BallScrewPlant"]), ModelComponent("plant", "BallScrewPlant")
    try:
        for c in (fmu, block):
            c.initialize(0.0, None)
        rows = []
        for k in range(50):
            for c in (fmu, block):
                c.set(c.refs(["u"]), [0.3])
            rows.append((fmu.get(fmu.refs(fmu.outputs())), block.get(block.refs(block.outputs()))))
            for c in (fmu, block):
                c.do_step(k * H, H)
    finally:
        fmu.close()
    a, b = (np.array(x) for x in zip(*rows))
    np.testing.assert_array_equal(a, b)


# -- loading failures that explain themselves -------------------------------------------------
_CTYPES_HOST = textwrap.dedent("""
    # a minimal FMI 2.0 host in plain ctypes: instantiate with logging on, then off
    import ctypes, json, os, sys
    library, uri, guid = sys.argv[1:4]
    lib = ctypes.CDLL(library)
    LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
    class Callbacks(ctypes.Structure):
        _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.c_void_p), ("freeMemory", ctypes.c_void_p),
                    ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]
    messages = []
    logger = LOGGER(lambda env, name, status, category, message: messages.append([status, message.decode()]))
    cb = Callbacks(logger, None, None, None, None)
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                    ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int]
    result = {"python": sys.version.split()[0]}
    for logging_on in (1, 0):
        c = lib.fmi2Instantiate(b"host", 1, guid.encode(), uri.encode(), ctypes.byref(cb), 0, logging_on)
        result[f"instance_logging_{logging_on}"] = bool(c)
        result[f"messages_logging_{logging_on}"], messages[:] = list(messages), []
    print(json.dumps(result))
    sys.stdout.flush()
    os._exit(0)
""")


def ctypes_host(python: str | Path, fmu: Path, folder: Path) -> tuple[dict, str]:
    """Instantiate the FMU twice (logging on, then off) from ``python``; (result, stderr)."""
    library, uri, guid, _ = extract(fmu, folder / "unzipped")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "LD_PRELOAD")}
    run = subprocess.run([str(python), "-c", _CTYPES_HOST, str(library), uri, guid], cwd=folder, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr  # a clear refusal, never a crash
    return json.loads(run.stdout.splitlines()[-1]), run.stderr


def fatal_message(messages: list) -> str:
    (status, text), = messages
    assert status == 4  # fmi2Fatal: fmi2Instantiate returned NULL
    return text


def test_no_numpy_is_explained(default_fmus, tmp_path):
    """A Python host without numpy: a virtual environment with nothing installed."""
    venv = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    result, stderr = ctypes_host(venv / "bin" / "python", default_fmus["BallScrewPlant"], tmp_path)
    assert not result["instance_logging_1"] and not result["instance_logging_0"]
    message = fatal_message(result["messages_logging_1"])
    print(f"\nno numpy, to the host's logger:\n{message}")
    assert "BallScrewPlant: numpy cannot be imported in the Python that runs this FMU" in message
    assert f"Install numpy into that environment ({venv}/bin/python -m pip install numpy)" in message
    assert "standalone build (python -m fmus.build --standalone)" in message
    assert result["messages_logging_0"] == result["messages_logging_1"]  # errors reach the logger, logging off too
    assert "FMU error:" not in stderr  # and are not repeated on stderr (as for pythonfmu's library)


def _version_mismatch_checks(component_error: str, raw_messages: list, stderr: str, expected: str):
    assert expected in component_error
    assert expected in fatal_message(raw_messages)
    assert expected in stderr


def test_standalone_fmu_in_a_python_of_another_recorded_version_is_refused(standalone, tmp_path, capfd):
    """Faked: the running CPython is the builder's; the copy records another version."""
    fake = with_build_info(standalone["BallScrewPlant"], tmp_path / "BallScrewPlant.fmu", python_versions=["3.10"],
                           standalone={**recorded(standalone["BallScrewPlant"])["standalone"], "python": "3.10.13"})
    with pytest.raises(FMIError, match="instantiating BallScrewPlant.fmu failed") as err:
        FMUComponent("plant", fake)
    message = err.value.messages[0]
    print(f"\nstandalone FMU, other Python:\n{message}")
    expected = ("BallScrewPlant: this is a standalone FMU, built for the CPython 3.10.13 at "
                f"{sys.base_prefix}, and it was loaded by Python {sys.version.split()[0]}")
    assert expected in message
    assert "For a Python host, use the default build (python -m fmus.build)" in message
    assert "FMU error: " not in capfd.readouterr().err  # our library logs it whatever the logging flag


def test_default_fmu_in_an_unsupported_python_is_refused(default_fmus, tmp_path, capfd):
    """Faked: the copy says it runs in CPython 3.10 only."""
    fake = with_build_info(default_fmus["Trajectory"], tmp_path / "Trajectory.fmu", python_versions=["3.10"])
    with pytest.raises(FMIError) as err:
        FMUComponent("trajectory", fake)
    message = err.value.messages[0]
    print(f"\ndefault FMU, unsupported Python:\n{message}")
    assert f"Trajectory: this FMU runs in CPython 3.10; it was loaded by Python {sys.version.split()[0]}" in message
    assert "rebuild it with the Python that will load it (python -m fmus.build)" in message
    assert "FMU error: " not in capfd.readouterr().err


def _other_cpython() -> str | None:
    """A CPython 3.11+ other than this one on the machine (pyenv or PATH), if any (older ones
    are refused by our library before any Python code runs: "a CPython 3.11 or later is needed")."""
    here = f"{sys.version_info.major}.{sys.version_info.minor}"
    candidates = sorted(Path(os.environ.get("PYENV_ROOT", "/root/.pyenv")).glob("versions/3.*/bin/python3"))
    candidates += [Path(p) for p in (shutil.which(f"python3.{m}") for m in range(8, 15)) if p]
    for exe in candidates:
        try:
            version = subprocess.run([str(exe), "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                                     capture_output=True, text=True, timeout=30).stdout.strip()
        except OSError:
            continue
        if version and version != here and tuple(map(int, version.split("."))) >= (3, 11):
            return str(exe)
    return None


def test_standalone_fmu_in_a_real_other_cpython_is_refused_without_a_crash(standalone, tmp_path):
    """Not faked, where the machine has another CPython: its libpython and the FMU's meet."""
    other = _other_cpython()
    if other is None:
        pytest.skip("no other CPython on this machine (the faked test covers the check)")
    result, stderr = ctypes_host(other, standalone["BallScrewPlant"], tmp_path)
    message = fatal_message(result["messages_logging_1"])
    print(f"\nstandalone FMU in Python {result['python']}:\n{message}")
    assert "BallScrewPlant: this is a standalone FMU, built for the CPython" in message
    assert f"loaded by Python {result['python']}" in message
    assert not result["instance_logging_0"] and result["messages_logging_0"] == result["messages_logging_1"]


def test_code_of_another_build_already_loaded_is_explained_also_with_logging_off(default_fmus, tmp_path, capfd):
    """The isolation check (tests/test_fmus.py: test_a_module_name_clash_fails_loudly), logging off."""
    from fmpy import extract as fmpy_extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    changed = tmp_path / "models"
    shutil.copytree(ROOT / "fmus" / "models", changed, ignore=shutil.ignore_patterns("__pycache__"))
    with open(changed / "plant.py", "a") as f:
        f.write("\n# a change the module name does not show\n_CHANGED = True\n")
    original = FMUComponent("original", default_fmus["BallScrewPlant"])  # its modules are loaded now
    try:
        impostor = build_fmu("BallScrewPlant", tmp_path / "impostor", models_dir=changed,
                             build_hash=recorded(default_fmus["BallScrewPlant"])["hash"])
        md = read_model_description(str(impostor))
        folder = fmpy_extract(str(impostor), str(tmp_path / "unzipped"))
        raw = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier="BallScrewPlant", instanceName="raw")
        with pytest.raises(Exception, match="Failed to instantiate"):
            raw.instantiate(loggingOn=False)  # fmpy's default logger prints what the FMU logs
        raw.freeLibrary()
    finally:
        original.close()
    said = capfd.readouterr()
    print(f"\nanother build's code already loaded, logged with logging off:\n{said.out.strip()}")
    assert "BallScrewPlant (build " in said.out and "is already loaded in this process from" in said.out
    assert "rebuild the FMUs (python -m fmus.build)" in said.out
    assert "FMU error:" not in said.err  # not repeated on stderr (pythonfmu's library needs that)
