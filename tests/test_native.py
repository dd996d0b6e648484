"""Our FMU library (fmus/native) against pythonfmu's, FMI 2.0 and 3.0.

- the default build carries ours; with no C compiler (CC naming a missing one) the
  build falls back to the FMI library's binary and says so in one line;
- a plain C host (tests/fmi_host.c) that frees, unloads and returns from main (or calls
  exit()) exits 0 for 1, 2 and 3 FMUs, with and without dlclose, and loads,
  instantiates, frees and unloads the plant 20 times in one process;
- the statuses the standard asks for, from the C host and from fmpy: a refused setter
  returns Error with the reason logged (logging off too), FreeFMUstate nulls the
  pointer, a wrong GUID / instantiationToken is refused at instantiation with a
  message, an exception out of the slave is Error with its traceback logged; and
  pythonfmu's library's behaviour in the same cases, pinned.

COSIM_NATIVE_RUNS=100 repeats each C-host configuration 100 times (bench/soak_native.py
does that for both libraries and prints the table); the suite runs each twice.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmus.build import BUILD_INFO, PLATFORM_DIRS, build_all

ROOT = Path(__file__).resolve().parent.parent
REPEATS = int(os.environ.get("COSIM_NATIVE_RUNS", "2"))
HOST_FMUS = ["BallScrewPlant", "BacksteppingController", "Trajectory"]
H = 1e-3


def _build(out: Path, fmi_version: int, identifiers=HOST_FMUS) -> dict[str, Path]:
    return {p.stem: p for p in build_all(out, force=True, identifiers=identifiers, fmi_version=fmi_version)}


@pytest.fixture(scope="session")
def ours(tmp_path_factory) -> dict[int, dict[str, Path]]:
    return {v: _build(tmp_path_factory.mktemp(f"ours{v}"), v) for v in (2, 3)}


@pytest.fixture(scope="session")
def fallback(tmp_path_factory) -> dict[int, dict[str, Path]]:
    """Built as on a machine without a C compiler: CC names one that does not exist."""
    saved = os.environ.get("CC")
    os.environ["CC"] = "/nonexistent/cc"
    try:
        return {v: _build(tmp_path_factory.mktemp(f"fallback{v}"), v, ["BallScrewPlant"]) for v in (2, 3)}
    finally:
        if saved is None:
            del os.environ["CC"]
        else:
            os.environ["CC"] = saved


@pytest.fixture(scope="session")
def host(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    exe = tmp_path_factory.mktemp("host") / "fmi_host"
    subprocess.run([cc, "-O1", "-Wall", "-o", str(exe), str(ROOT / "tests" / "fmi_host.c"), "-ldl"], check=True)
    return exe


def recorded(fmu: Path) -> dict:
    with zipfile.ZipFile(fmu) as zf:
        return json.loads(zf.read(BUILD_INFO))


def unzipped(fmus: dict[str, Path], folder: Path) -> dict[str, Path]:
    """Each FMU unzipped into folder/<identifier> (the C host takes the identifier from the folder)."""
    out = {}
    for ident, fmu in fmus.items():
        out[ident] = folder / ident
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(out[ident])
    return out


def run_host(host: Path, *args, cwd: Path, preload: bool = False) -> subprocess.CompletedProcess:
    """The C host, our library told which Python to run (as a user names theirs); ``preload``:
    libpython preloaded and numpy on PYTHONPATH instead, as pythonfmu's library needs."""
    import sysconfig

    import numpy

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD", "VIRTUAL_ENV")}
    env["COSIM_FMU_PYTHON"] = sys.executable
    if preload:
        env["LD_PRELOAD"] = str(Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY"))
        env["PYTHONPATH"] = str(Path(numpy.__file__).resolve().parent.parent)
    return subprocess.run([str(host), *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def vr_of(fmu: Path, name: str) -> int:
    from fmpy import read_model_description

    return next(v.valueReference for v in read_model_description(str(fmu)).modelVariables if v.name == name)


# -- the build ---------------------------------------------------------------------------------
def needed(fmu: Path, member: str, folder: Path) -> list[str]:
    """The NEEDED entries of a library in an FMU (readelf -d)."""
    if shutil.which("readelf") is None:
        pytest.skip("needs readelf (binutils)")
    so = folder / Path(member).name
    with zipfile.ZipFile(fmu) as zf:
        so.write_bytes(zf.read(member))
    out = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True).stdout
    return [line.split("[")[1].rstrip("]") for line in out.splitlines() if "(NEEDED)" in line]


@pytest.mark.parametrize("version", [2, 3])
def test_the_default_build_carries_our_library(ours, version, tmp_path):
    import importlib.metadata as md

    fmu = ours[version]["BallScrewPlant"]
    info = recorded(fmu)
    assert info["native"]["layer"] == "ballscrew-native" and info["native"]["version"] >= 1
    member = f"{PLATFORM_DIRS[version]}BallScrewPlant.so"
    with zipfile.ZipFile(fmu) as zf:
        library, names = zf.read(member), zf.namelist()
    package = "pythonfmu" if version == 2 else "pythonfmu3"
    theirs = next(p for p in md.files(package) if p.name == "libpythonfmu-export.so").locate().read_bytes()
    assert library != theirs
    assert needed(fmu, member, tmp_path) == ["libc.so.6"]  # neither libpython nor libstdc++
    if version == 2:
        assert "binaries/win64/BallScrewPlant.dll" in names  # pythonfmu's, for the platform we cannot build


@pytest.mark.parametrize("version", [2, 3])
def test_our_library_exports_every_function_of_pythonfmus(ours, fallback, version, tmp_path):
    def exported(fmu: Path) -> set[str]:
        folder = unzipped({"X": fmu}, tmp_path / fmu.parent.name)["X"]
        so = folder / PLATFORM_DIRS[version] / "BallScrewPlant.so"
        out = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True).stdout
        return {line.split()[-1] for line in out.splitlines() if f" T fmi{version}" in line}

    if shutil.which("nm") is None:
        pytest.skip("needs nm (binutils)")
    mine, theirs = exported(ours[version]["BallScrewPlant"]), exported(fallback[version]["BallScrewPlant"])
    assert theirs and theirs <= mine


def test_without_a_compiler_the_build_falls_back_and_says_so_in_one_line(tmp_path, monkeypatch, capfd):
    import importlib.metadata as md

    monkeypatch.setenv("CC", "/nonexistent/cc")
    (fmu,) = build_all(tmp_path, force=True, identifiers=["Trajectory"])
    said = [line for line in capfd.readouterr().err.splitlines() if line.startswith("fmus.build:")]
    assert said == ["fmus.build: CC=/nonexistent/cc is not a command on this machine: the FMUs get pythonfmu's "
                    "prebuilt library instead of ours (fmus/native)"]
    assert recorded(fmu)["native"] is None
    theirs = next(p for p in md.files("pythonfmu") if p.name == "libpythonfmu-export.so").locate().read_bytes()
    with zipfile.ZipFile(fmu) as zf:
        assert zf.read("binaries/linux64/Trajectory.so") == theirs
    monkeypatch.delenv("CC")
    (again,) = build_all(tmp_path, identifiers=["Trajectory"])  # a compiler now: not up to date any more
    assert recorded(again)["native"] is not None


# -- lifetime in a plain C host ---------------------------------------------------------------------
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("n_fmus", [1, 2, 3])
@pytest.mark.parametrize("unload", [False, True], ids=["kept", "dlclose"])
def test_a_c_host_that_returns_from_main_exits_0(ours, host, tmp_path, version, n_fmus, unload):
    folders = unzipped({k: ours[version][k] for k in HOST_FMUS[:n_fmus]}, tmp_path)
    args = [version, "run", *(["--dlclose"] if unload else []), *folders.values()]
    failures = []
    for k in range(REPEATS):
        run = run_host(host, *args, cwd=tmp_path)
        if run.returncode != 0 or "ran" not in run.stdout:
            failures.append((k, run.returncode, run.stderr[-1500:]))
    print(f"\nFMI {version}, {n_fmus} FMU(s), {'dlclose' if unload else 'kept'}: "
          f"{REPEATS - len(failures)} of {REPEATS} runs exited 0")
    assert failures == []


@pytest.mark.parametrize("version", [2, 3])
def test_a_c_host_that_calls_exit_exits_0(ours, host, tmp_path, version):
    folders = unzipped({k: ours[version][k] for k in HOST_FMUS}, tmp_path)
    for _ in range(REPEATS):
        run = run_host(host, version, "run", "--exit", *folders.values(), cwd=tmp_path)
        assert run.returncode == 0 and "ran 3 FMU(s)" in run.stdout, run.stderr[-1500:]


@pytest.mark.parametrize("version", [2, 3])
def test_load_instantiate_free_unload_20_times_in_one_process(ours, host, tmp_path, version):
    folder = unzipped({"BallScrewPlant": ours[version]["BallScrewPlant"]}, tmp_path)["BallScrewPlant"]
    run = run_host(host, version, "reload", 20, folder, cwd=tmp_path)
    assert run.returncode == 0 and "reloaded 20 times" in run.stdout, run.stderr[-1500:]


# -- statuses, from the C host ------------------------------------------------------------------------
def c_statuses(host, fmus, version, tmp_path, theirs: bool = False) -> tuple[dict[str, str], str]:
    fmu = fmus[version]["BallScrewPlant"]
    folder = unzipped({"BallScrewPlant": fmu}, tmp_path)["BallScrewPlant"]
    run = run_host(host, version, "statuses", folder, vr_of(fmu, "J"), vr_of(fmu, "u"), cwd=tmp_path, preload=theirs)
    assert run.returncode == 0 or theirs, run.stderr  # pythonfmu's library may abort after main returns
    assert "state:" in run.stdout, run.stderr
    return dict(line.split(": ", 1) for line in run.stdout.splitlines()), run.stderr


@pytest.mark.parametrize("version", [2, 3])
def test_statuses_from_a_c_host(ours, host, tmp_path, version):
    lines, log = c_statuses(host, ours, version, tmp_path)
    token = "GUID" if version == 2 else "instantiationToken"
    assert lines["wrong guid"] == "refused, 1 message(s)"
    assert f"BallScrewPlant: instantiated with the {token} 'not-the-guid', but this FMU's is " in log
    assert lines["fixed parameter after initialization"] == "status 3"  # Error
    assert "[3] BallScrewPlant: parameter J is fixed after initialization; tunable ones: none" in log
    assert lines["NaN input"] == "status 3"
    assert "[3] BallScrewPlant: input u = nan is not finite" in log
    assert lines["finite input"] == "status 0" and lines["step after a refused setter"] == "status 0"
    assert lines["state"] == "get 0, free 0, pointer after free NULL"


@pytest.mark.parametrize("version", [2, 3])
def test_pythonfmus_library_in_the_same_cases(fallback, host, tmp_path, version):
    """What the fallback build does (pinned): the setter says OK and the next step is refused."""
    lines, log = c_statuses(host, fallback, version, tmp_path, theirs=True)
    assert lines["wrong guid"].startswith("accepted")
    assert lines["fixed parameter after initialization"] == "status 0"
    assert lines["step after a refused setter"] == "status 2"  # Discard, for the rest of the run
    if version == 2:
        assert lines["state"] == "get 0, free 0, pointer after free set"


# -- statuses, from fmpy -----------------------------------------------------------------------------
class Raw:
    """fmpy's FMU2Slave / FMU3Slave with a logger that keeps (status, message)."""

    def __init__(self, fmu: Path, version: int, logging_on: bool, guid: str | None = None):
        from fmpy import extract, read_model_description

        md = read_model_description(str(fmu))
        self.version, self.vr = version, {v.name: v.valueReference for v in md.modelVariables}
        self.dir = extract(str(fmu))
        self.log: list[tuple[int, str]] = []
        if version == 2:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(guid=guid or md.guid, unzipDirectory=self.dir, modelIdentifier="BallScrewPlant",
                                 instanceName="raw")
            self.fmu.instantiate(loggingOn=logging_on, callbacks=self._callbacks2())
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=guid or md.guid, unzipDirectory=self.dir, modelIdentifier="BallScrewPlant",
                                 instanceName="raw")
            self.fmu.instantiate(loggingOn=logging_on, logMessage=lambda env, status, cat, msg:
                                 self.log.append((status, msg.decode())))

    def _callbacks2(self):
        from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: self.log.append((status, msg.decode())))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb
        return cb

    def initialize(self):
        if self.version == 2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def set_real(self, name: str, value: float):
        (self.fmu.setReal if self.version == 2 else self.fmu.setFloat64)([self.vr[name]], [value])

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        self.fmu.freeLibrary()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("logging_on", [True, False], ids=["logging-on", "logging-off"])
def test_statuses_from_fmpy(ours, version, logging_on):
    from fmpy.fmi1 import FMICallException

    fmu = ours[version]["BallScrewPlant"]
    with pytest.raises(Exception, match="Failed to instantiate"):
        Raw(fmu, version, logging_on, guid="not-the-guid")
    raw = Raw(fmu, version, logging_on)
    try:
        raw.initialize()
        with pytest.raises(FMICallException) as err:
            raw.set_real("J", 0.3)
        assert err.value.status == 3
        assert raw.log[-1] == (3, "BallScrewPlant: parameter J is fixed after initialization; tunable ones: none")
        with pytest.raises(FMICallException):
            raw.set_real("u", math.nan)
        assert raw.log[-1][0] == 3 and "input u = nan is not finite" in raw.log[-1][1]
        raw.fmu.doStep(0.0, H)  # unharmed: the refused values were not taken
        state = raw.fmu.getFMUstate() if version == 2 else raw.fmu.getFMUState()
        (raw.fmu.freeFMUstate if version == 2 else raw.fmu.freeFMUState)(state)
        assert state.value is None
    finally:
        raw.close()


@pytest.mark.parametrize("version", [2, 3])
def test_an_exception_out_of_the_slave_is_error_with_its_traceback(ours, version):
    """pythonfmu's own get_boolean raises TypeError for a Real variable: it reaches the log whole."""
    from fmpy.fmi1 import FMICallException

    raw = Raw(ours[version]["BallScrewPlant"], version, logging_on=False)
    try:
        raw.initialize()
        with pytest.raises(FMICallException) as err:
            raw.fmu.getBoolean([raw.vr["J"]])
        assert err.value.status == 3
        status, message = raw.log[-1]
        assert status == 3 and "raw: get_boolean raised an exception:" in message
        assert "Traceback (most recent call last)" in message and "TypeError" in message
        raw.fmu.doStep(0.0, H)  # and the instance goes on
    finally:
        raw.close()


def test_pythonfmu_drops_every_message_when_logging_is_off(fallback):
    """Measured pythonfmu 0.7.0 behaviour, pinned: the status still says something failed."""
    raw = Raw(fallback[2]["BallScrewPlant"], 2, logging_on=False)
    try:
        raw.set_real("J", -1.0)
        raw.fmu.setupExperiment(startTime=0.0)
        raw.fmu.enterInitializationMode()
        dll, c = raw.fmu.dll, raw.fmu.component
        assert dll.fmi2ExitInitializationMode(c) == 0  # logged an error, returned OK
        assert dll.fmi2DoStep(c, 0.0, H, 1) == 2
        assert raw.log == []
    finally:
        raw.fmu.terminate()
        raw.fmu.freeInstance()
        shutil.rmtree(raw.dir, ignore_errors=True)
