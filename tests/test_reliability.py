"""Every command behind one front door: the reproductions of issue 21, each against the policy.

Bad input: one line, exit status 2, no traceback, nothing created (no output, no
temporary folder, no worker); these are checked in process, through the same front door
the console script uses (orchestrator.cli.run). Signals: exit 130 or 143 from every
phase, within a bound; these need a real process (the policy is installed by the entry
point) and a signal sent while the phase runs (a timer started when the phase's function
is entered). Outputs: a set is published whole or the previous one is untouched, never a
new file beside an old meta.json. Full disks use a 200 kB tmpfs (root only; skipped, with
the reason, where mounting is refused). Slow tests (a Dask cluster, a real identification,
FMI 3.0 builds) are marked ``slow``.
"""
from __future__ import annotations

import http.server
import json
import multiprocessing
import os
import signal
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator import cli
from orchestrator.cosim import signals
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.outputs import OutputFile, meta_path, read_meta

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
LATENCY_S = 2.0  # a signal to exit: 0.5 s is the aim; the margin is for a machine shared by many


# -- helpers -----------------------------------------------------------------------------------------
@pytest.fixture
def fresh_tmp(tmp_path, monkeypatch) -> Path:
    """A temporary-files folder of its own: whatever a command extracts lands here."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def front_door(argv, capsys) -> tuple[int, list[str]]:
    """The command line in this process; (status, stderr lines)."""
    status = cli.run([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return status, err.strip().splitlines()


def refused(argv, capsys, message: str, tmp: Path, *absent: Path) -> None:
    status, lines = front_door(argv, capsys)
    assert status == 2 and len(lines) == 1 and message in lines[0], lines
    assert list(tmp.iterdir()) == [], list(tmp.iterdir())  # no temporary folder
    assert multiprocessing.active_children() == []  # no worker
    for path in absent:
        assert not path.exists(), path  # no output touched


def process(args, tmpdir: Path, env=None, cwd=ROOT) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "orchestrator", *map(str, args)], cwd=cwd,
                            env=dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmpdir), **(env or {})),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def debris(tmpdir: Path, *folders: Path) -> list[str]:
    """Temporary folders, partial files, locks and staging folders left behind."""
    left = [p.name for p in tmpdir.iterdir()]
    for folder in folders:
        if folder.is_dir():
            left += [p.name for p in folder.rglob("*") if p.name.endswith((".partial", ".lock", ".tmp"))
                     or p.name.startswith(".partial-")]
    return left


def same_files(folder: Path, before: dict[str, bytes]) -> bool:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


HOOK = """
import os, signal, sys, threading, time
sys.path.insert(0, {root!r})
from orchestrator.cosim import signals
signals.install()
import importlib
mod = importlib.import_module({module!r})
orig = getattr(mod, {name!r})
def hooked(*a, **k):
    def fire():
        with open({stamp!r}, "w") as f:
            f.write(repr(time.monotonic()))
        os.kill(os.getpid(), signal.{sig})
    threading.Timer({delay}, fire).start()
    return orig(*a, **k)
setattr(mod, {name!r}, hooked)
from orchestrator.cli import main
main({argv!r})
"""


def signal_in_phase(tmp_path: Path, module: str, name: str, argv: list, sig: str = "SIGINT", delay: float = 0.2,
                    timeout: float = 300) -> tuple[int, float, str]:
    """Run the command with ``module.name`` sending ``sig`` to the process ``delay`` s after
    it was entered; (exit status, seconds from the signal to the exit, stderr)."""
    stamp = tmp_path / "signal_sent"
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir(exist_ok=True)
    code = HOOK.format(root=str(ROOT), module=module, name=name, argv=[str(a) for a in argv], stamp=str(stamp),
                       sig=sig, delay=delay)
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmpdir)))
    out, err = p.communicate(timeout=timeout)
    ended = time.monotonic()
    assert stamp.exists(), f"the phase {module}.{name} was never entered: {err}"
    return p.returncode, ended - float(stamp.read_text()), err


# -- bad input: one line, exit 2, nothing started --------------------------------------------------
def _fifo(tmp: Path, name: str) -> Path:
    path = tmp / name
    os.mkfifo(path)
    return path


RUN_BAD = {
    "no lower bound on max_substep": (["--set", "plant.max_substep=1e-300"], "max_substep = 1e-300 s is out of"),
    "network too large": (["--set", "estimator.n_hidden1=300"], "n_hidden1 = 300 is out of"),
    "a step too long for the sub-steps": (["--step", "2", "--stop-time", "4"], "sub-steps, more than 10000"),
    "an integer that would wrap": (["--set", "plant.dac_bits=4294967308"], "32-bit FMI integer"),
}


@pytest.mark.parametrize("case", RUN_BAD)
def test_run_refuses_bad_values_before_extracting(system, tmp_path, fresh_tmp, capsys, case):
    args, message = RUN_BAD[case]
    out = tmp_path / "never.csv"
    refused(["run", system, *args, "--output", out], capsys, message, fresh_tmp, out, meta_path(out))


def test_inputs_must_be_regular_files_of_bounded_size(system, tmp_path, fresh_tmp, capsys):
    fifo = _fifo(tmp_path, "f.ssp")
    refused(["run", fifo], capsys, "is a FIFO (named pipe), not a regular file", fresh_tmp)
    refused(["run", "/dev/zero"], capsys, "is a character device, not a regular file", fresh_tmp)
    refused(["run", system, "--set-file", _fifo(tmp_path, "c.ssv")], capsys, "FIFO", fresh_tmp)
    refused(["sweep", "--study", _fifo(tmp_path, "s.toml"), "--out", tmp_path / "sw"], capsys, "FIFO", fresh_tmp)
    refused(["shadow", _fifo(tmp_path, "hil.csv"), "--system", system, "--out", tmp_path / "sh"], capsys, "FIFO",
            fresh_tmp, tmp_path / "sh")
    refused(["hil", system, "--rig", _fifo(tmp_path, "rig.dcpx")], capsys, "FIFO", fresh_tmp)


def test_the_environment_is_checked(system, fresh_tmp, capsys, monkeypatch):
    monkeypatch.setenv("COSIM_MAX_EXTRACTED_BYTES", "abc")
    refused(["run", system], capsys, "COSIM_MAX_EXTRACTED_BYTES='abc' is not a whole number", fresh_tmp)


def test_compare_checks_every_run_before_any_starts(system, tmp_path, fresh_tmp, capsys):
    out = tmp_path / "cmp"
    base = ["compare", "--system", system, "--scenario", "S1", "--out", out]
    ssv = tmp_path / "controller.ssv"
    ssv.write_text("<not an ssv")
    for args, message in ((["--set", "plant.bogus=1"], "no variable 'bogus'"),
                          (["--set", "plant.J=-1"], "PlantParams.J = -1"),
                          (["--set-file", ssv], "is not a valid SSV parameter file"),
                          (["--set-file", tmp_path / "missing.ssv"], "does not exist"),
                          (["--stop-time", "1.0005"], "not a whole number of 0.001 s steps"),
                          (["--stop-time", "1e12"], "more than the limit"),
                          (["--system", tmp_path / "none.ssp"], "does not exist")):
        refused([*base, *args], capsys, message, fresh_tmp, out)


def test_sweep_checks_the_study_before_any_run(system, tmp_path, fresh_tmp, capsys):
    out = tmp_path / "sw"
    base = ["sweep", system, "--out", out, "--samples", "2"]
    for args, message in ((["--vary", "plant.bogus=0:1"], "no variable 'bogus'"),
                          (["--vary", "plant.dac_bits=10,1e30"], "32-bit FMI integer"),
                          (["--vary", "plant.dac_bits=10:14"], "varied by levels"),
                          (["--vary", "plant.J=-1:0.3"], "J = -1"),
                          (["--vary", "plant.J_load=0:1", "--seed", "-1"], "--seed: -1 is not in"),
                          (["--vary", "plant.J_load=0:1", "--samples", "1000000000"], "more than the limit"),
                          (["--vary", "plant.J_load=0:1", "--executor", "dask://"], "expected dask://HOST:PORT"),
                          (["--vary", "plant.J_load=0:1", "--executor", "dask://a b:c"], "expected dask://HOST:PORT")):
        refused([*base, *args], capsys, message, fresh_tmp, out)


STUDIES = {
    'samples = "abc"': "samples = 'abc' is not a whole number",
    "vary = 5": "vary must be a table",
    '[vary]\n"plant.J" = [0.2]': "a range is [low, high]",
    '[vary]\n"plant.J" = ["a", 2]': "is not a list of numbers",
    '[vary]\n"plant.J" = [0.3, 0.2]': "low < high",
    "bogus = 1": "unknown key 'bogus'",
    "seed = true": "seed = True is not a whole number",
    "stop_time = nan": "not a finite number",
    '[vary]\n"plant.J" = { levels = [] }': "at least one level",
}


@pytest.mark.parametrize("text", STUDIES)
def test_a_bad_study_file_is_one_line(system, tmp_path, fresh_tmp, capsys, text):
    toml = tmp_path / "study.toml"
    toml.write_text(f'system = "{system}"\n{text}\n')
    refused(["sweep", "--study", toml, "--out", tmp_path / "sw"], capsys, STUDIES[text], fresh_tmp, tmp_path / "sw")


def test_the_command_line_wins_over_the_study_file(system, tmp_path):
    from orchestrator.study.sweep import study_from_args

    toml = tmp_path / "study.toml"
    toml.write_text(f'system = "{system}"\nstop_time = 40.0\nsamples = 3\n[vary]\n"plant.J_load" = [0.0, 0.05]\n')
    args = cli.build_parser().parse_args(["sweep", "--study", str(toml), "--stop-time", "2", "--seed", "5"])
    study = study_from_args(args)
    assert study.stop_time == 2.0 and study.seed == 5 and study.samples == 3 and study.vary == {"plant.J_load": [0, 0.05]}


RIGS = {
    "udp://256.1.1.1:9999": "is not an IPv4 address",
    "udp://nohost.invalid:9999": "does not resolve",
    "serial:///dev/null?baud=abc": "baud='abc' is not a baud rate",
    "ftp://x": "unknown kind of rig",
}


@pytest.mark.parametrize("url", RIGS)
def test_bad_rig_urls_are_one_line(system, tmp_path, fresh_tmp, capsys, url):
    out = tmp_path / "hil.csv"
    refused(["hil", system, "--rig", url, "--output", out], capsys, RIGS[url], fresh_tmp, out)
    refused(["identify", system, "--rig", url, "--out", tmp_path / "id"], capsys, RIGS[url], fresh_tmp,
            tmp_path / "id")


def test_outputs_that_cannot_be_written_are_refused_first(system, tmp_path, fresh_tmp, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    log = tmp_path / "run.csv"
    log.write_text('"time","plant.q","plant.u_applied"\n0,0,0\n0.001,0,0\n0.002,0,0\n')
    for argv in (["shadow", log, "--system", system], ["demo-plant"], ["build"], ["compare", "--system", system],
                 ["identify", system], ["sweep", system, "--vary", "plant.J_load=0:1"]):
        refused([*argv, "--out", a_file], capsys, "is a file", fresh_tmp)
        refused([*argv, "--out", "/sys/cosim_results"], capsys, "cannot write --out /sys/cosim_results", fresh_tmp)
    refused(["rig", "--log", "/sys/rig.csv"], capsys, "--log /sys/rig.csv", fresh_tmp)
    refused(["run", system, "--output", "/sys/run.csv"], capsys, "cannot write --output", fresh_tmp)


def test_build_and_demo_bad_input(tmp_path, fresh_tmp, capsys):
    refused(["build", "--system", "/tmp"], capsys, "--system /tmp is a folder", fresh_tmp)
    assert not Path("/tmp.ssp.tmp").exists() and not Path("/tmp.partial").exists()
    refused(["build", "--system", tmp_path / "x.zip"], capsys, "must end in .ssp", fresh_tmp)
    refused(["demo-plant", "--stop-time", "1e9", "--out", tmp_path / "d"], capsys, "at most 3600 s", fresh_tmp,
            tmp_path / "d")
    refused(["identify", "x.ssp", "--seed", "-1"], capsys, "--seed: -1 is not in", fresh_tmp)


@pytest.mark.slow
def test_an_fmi3_build_with_out_leaves_the_shipped_system_alone(tmp_path):
    """cosim build --fmi-version 3 --out DIR, from a folder whose systems/ballscrew.ssp is the shipped one."""
    shipped = tmp_path / "systems" / "ballscrew.ssp"
    shipped.parent.mkdir()
    shipped.write_bytes(b"the shipped system")
    r = process(["build", "--fmi-version", "3", "--out", tmp_path / "fmi3"], tmp_path, cwd=tmp_path)
    _, err = r.communicate(timeout=600)
    assert r.returncode == 0, err
    assert shipped.read_bytes() == b"the shipped system"
    with zipfile.ZipFile(tmp_path / "fmi3" / "ballscrew.ssp") as z, zipfile.ZipFile(
            z.open("resources/BallScrewPlant.fmu")) as fmu:
        assert b'fmiVersion="3.0"' in fmu.read("modelDescription.xml")


def test_a_build_with_out_puts_the_system_there_too(tmp_path):
    from orchestrator.study.systems import BuildTarget

    kw = dict(default_dir="fmus/dist", default_system="systems/ballscrew.ssp")
    assert BuildTarget.check(tmp_path / "fmi3", None, fmi_version=3, **kw).system == tmp_path / "fmi3" / "ballscrew.ssp"
    assert BuildTarget.check(None, None, **kw).system == Path("systems/ballscrew.ssp")
    assert BuildTarget.check(tmp_path / "d", tmp_path / "s.ssp", **kw).system == tmp_path / "s.ssp"


# -- the executors: a port that is not a scheduler, a cluster with no worker -------------------------
def test_a_port_that_is_not_a_dask_scheduler_is_refused_in_seconds():
    pytest.importorskip("distributed")
    from orchestrator.cosim.executors import parse_executor

    server = http.server.HTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        t0 = time.monotonic()
        with pytest.raises(UsageError, match="is not a Dask scheduler"):
            parse_executor(f"dask://127.0.0.1:{server.server_address[1]}").open()
        assert time.monotonic() - t0 < 10
    finally:
        server.shutdown()


@pytest.mark.slow
def test_a_cluster_without_workers_is_an_error_in_seconds(system, tmp_path):
    distributed = pytest.importorskip("distributed")
    from orchestrator.cosim.executors import parse_executor

    with distributed.LocalCluster(n_workers=0, dashboard_address=None) as c:
        t0 = time.monotonic()
        with pytest.raises(UsageError, match="has no worker"):
            parse_executor(c.scheduler_address.replace("tcp://", "dask://")).open()
        assert time.monotonic() - t0 < 20


@pytest.mark.slow
def test_a_dask_sweep_whose_workers_died_ends_and_a_stopped_one_cancels_its_tasks(system, tmp_path):
    distributed = pytest.importorskip("distributed")

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        url = c.scheduler_address.replace("tcp://", "dask://")
        args = ["sweep", system, "--vary", "plant.friction_scale=0.8:1.4", "--mode", "ABFO", "--samples", "3",
                "--stop-time", "30", "--executor", url]
        # stopped: the running task stops on the worker too (it watches the study's Event)
        p = process([*args, "--out", tmp_path / "a"], tmp_path)
        with distributed.Client(c.scheduler_address) as client:
            _wait_processing(client)
            time.sleep(3.0)  # the task is stepping on the worker
            t0 = time.monotonic()
            p.send_signal(signal.SIGINT)
            _, err = p.communicate(timeout=60)
            assert p.returncode == 130 and time.monotonic() - t0 < 10, err
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and client.run(lambda dask_worker: len(dask_worker.state.executing)) \
                    != {w: 0 for w in client.nthreads()}:
                time.sleep(0.2)
            assert client.run(lambda dask_worker: len(dask_worker.state.executing)) == {w: 0 for w in
                                                                                       client.nthreads()}
            rows = (tmp_path / "a" / "runs.csv").read_text()
            assert ",interrupted," in rows  # a run stopped by the signal is recorded so, not as failed
            # the workers die: a clear error within seconds, not a wait for workers that never come
            p = process([*args, "--out", tmp_path / "b"], tmp_path)
            _wait_processing(client)
        c.scale(0)
        t0 = time.monotonic()
        _, err = p.communicate(timeout=120)
        assert p.returncode == 1 and "has had no worker" in err and time.monotonic() - t0 < 60, err


def _wait_processing(client, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not any(client.processing().values()):
        time.sleep(0.2)
    assert any(client.processing().values()), "no task reached the worker"


# -- signals in every phase --------------------------------------------------------------------------
@pytest.mark.slow
def test_a_signal_in_compare_s_report_exits_130(system, tmp_path):
    out = tmp_path / "cmp"
    status, latency, err = signal_in_phase(tmp_path, "orchestrator.study.compare", "write_report",
                                           ["compare", "--system", system, "--scenario", "S1", "--stop-time", "0.2",
                                            "--out", out], delay=0.05)
    assert status == 130 and latency < LATENCY_S, (status, latency, err)
    assert not (out / "results.json").exists() and not out.exists()  # nothing published, nothing left
    assert debris(tmp_path / "tmp", tmp_path) == []


def test_a_signal_in_demo_plant_exits_130(tmp_path):
    out = tmp_path / "demo"
    status, latency, err = signal_in_phase(tmp_path, "orchestrator.study.demo", "_simulate",
                                           ["demo-plant", "--stop-time", "300", "--out", out], delay=0.5)
    assert status == 130 and latency < LATENCY_S and not out.exists(), (status, latency, err)


def test_a_sigterm_in_a_build_exits_143_and_leaves_every_file_whole(tmp_path):
    out = tmp_path / "dist"
    status, latency, err = signal_in_phase(tmp_path, "fmus.build", "_build_one",
                                           ["build", "--out", out, "--force"], sig="SIGTERM", delay=0.1)
    assert status == 143 and latency < LATENCY_S, (status, latency, err)
    assert [p.name for p in out.iterdir() if not p.name.endswith(".fmu")] == [] if out.exists() else True
    assert debris(tmp_path / "tmp", tmp_path) == []
    for fmu in out.glob("*.fmu") if out.exists() else ():
        assert zipfile.ZipFile(fmu).testzip() is None  # each one whole


def test_sigterm_in_identify_exits_143_and_keeps_what_it_recorded(system, tmp_path):
    out = tmp_path / "id"
    status, latency, err = signal_in_phase(tmp_path, "orchestrator.identify.api", "_experiment",
                                           ["identify", system, "--backend", "inprocess", "--out", out],
                                           sig="SIGTERM", delay=1.0)
    assert status == 143 and latency < LATENCY_S, (status, latency, err)
    meta = read_meta(out / "meta.json")
    assert meta is not None and meta["status"] == "interrupted" and set(meta["members"]) == {"experiment.csv"}
    assert sorted(p.name for p in out.iterdir()) == ["experiment.csv", "meta.json"]
    assert debris(tmp_path / "tmp", tmp_path) == []


@pytest.mark.slow
def test_a_signal_in_identify_s_fit_exits_130_and_leaves_no_old_results_beside_the_new_recording(system, tmp_path):
    out = tmp_path / "id"
    out.mkdir()
    # the previous run's set, as a completed identify leaves it
    for name, text in (("parameters.json", "{}"), ("report.md", "old"), ("experiment.csv", '"time"\n0\n')):
        (out / name).write_text(text)
    (out / "meta.json").write_text(json.dumps({"status": "completed", "members": {
        n: {"bytes": (out / n).stat().st_size} for n in ("parameters.json", "report.md", "experiment.csv")}}))
    status, latency, err = signal_in_phase(tmp_path, "orchestrator.identify.api", "analyse",
                                           ["identify", system, "--backend", "inprocess", "--out", out], delay=0.3)
    assert status == 130 and latency < LATENCY_S, (status, latency, err)
    meta = read_meta(out / "meta.json")
    assert meta["status"] == "interrupted" and meta["phase"] == "fit" and set(meta["members"]) == {"experiment.csv"}
    assert sorted(p.name for p in out.iterdir()) == ["experiment.csv", "meta.json"]  # no old parameters beside it


@pytest.mark.slow
def test_two_identify_on_one_folder_the_second_is_refused(system, tmp_path):
    out = tmp_path / "id"
    first = process(["identify", system, "--backend", "inprocess", "--out", out], tmp_path)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (tmp_path / "id.lock").exists():
            time.sleep(0.05)
        second = process(["identify", system, "--backend", "inprocess", "--out", out], tmp_path)
        _, err = second.communicate(timeout=120)
        assert second.returncode == 2 and "is being written by another run (pid" in err, err
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)
    assert first.returncode == 143


def test_a_signal_at_start_up_ends_the_command_at_once(system, tmp_path):
    """Before the work starts there is nothing to clean up: the process ends right away."""
    latencies = []
    for k, delay in enumerate((0.15, 0.3, 0.45)):
        tmpdir = tmp_path / f"t{k}"
        tmpdir.mkdir()
        p = process(["compare", "--system", system, "--out", tmp_path / f"c{k}"], tmpdir)
        time.sleep(delay)
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
        latencies.append(time.monotonic() - t0)
        assert p.returncode in (143, -signal.SIGTERM), err
        assert "Traceback" not in err and debris(tmpdir, tmp_path) == []
    assert max(latencies) < LATENCY_S, latencies


# -- outputs that never lie ----------------------------------------------------------------------------
def test_a_csv_and_a_mat_have_their_own_meta(system, tmp_path):
    from orchestrator.cosim.system import run_system

    for suffix in ("csv", "mat"):
        run_system(system, stop_time=0.02, output=tmp_path / f"a.{suffix}", backend="inprocess", record=["plant.q"])
    csv, mat = read_meta(tmp_path / "a.csv.meta.json"), read_meta(tmp_path / "a.mat.meta.json")
    assert set(csv["members"]) == {"a.csv"} and set(mat["members"]) == {"a.mat"}
    assert csv["members"]["a.csv"]["bytes"] == (tmp_path / "a.csv").stat().st_size
    assert not (tmp_path / "a.meta.json").exists()


def test_a_run_stopped_while_loading_leaves_the_previous_set_untouched(system, tmp_path):
    from orchestrator.cosim.components import ModelComponent
    from orchestrator.cosim.system import run_system

    out = tmp_path / "hil.csv"
    run_system(system, stop_time=0.01, output=out, backend="inprocess", session=_session_with_timing)
    before = snapshot(tmp_path)
    assert {"hil.csv", "hil.csv.meta.json", "hil.csv.timing.json"} <= set(before)

    def stopped_while_loading(name):
        if getattr(stopped_while_loading, "called", False):  # the preview made one; the run's load is stopped
            raise signals.Stopped(signal.SIGINT)
        stopped_while_loading.called = True
        return ModelComponent(name, "BallScrewPlant")

    with pytest.raises(signals.Stopped):
        run_system(system, stop_time=0.01, output=out, backend="inprocess", replace={"plant": stopped_while_loading},
                   session=_session_with_timing)
    assert snapshot(tmp_path) == before  # the data, its meta and its timing: all the previous run's


def _session_with_timing(system, step):
    import contextlib

    @contextlib.contextmanager
    def session():
        yield {"samples": 1}

    return session()


@pytest.mark.slow
def test_a_torn_last_row_of_runs_csv_is_dropped_and_its_run_done_again(system, tmp_path):
    from orchestrator.study.sweep import Study, sweep

    study = Study(system=str(system), vary={"plant.friction_scale": [0.8, 1.4]}, modes=["ABFO"], samples=3,
                  stop_time=0.2, backend="inprocess", seed=3)
    out = tmp_path / "sw"
    sweep(study, out, jobs=1, show_progress=False)
    table = (out / "runs.csv").read_bytes()
    lines = table.split(b"\n")
    header, rows = lines[0], [ln for ln in lines[1:] if ln]
    last = rows[-1].split(b",")
    index = header.split(b",").index(b"rms_error")
    value = last[index]
    assert len(value) > 6
    # a crash in the middle of the last row: the number cut short (0.0001 for 1.427e-4) and no newline;
    # and a row whose status field is torn, before it
    torn = b",".join(last[:index] + [value[:6]])
    damaged = b"\n".join([header, *rows[:-2], rows[-2].replace(b"completed", b"compl"), torn])
    (out / "runs.csv").write_bytes(damaged)
    summary = sweep(study, out, jobs=1, show_progress=False)
    again = (out / "runs.csv").read_text().splitlines()
    assert summary["completed"] == 3 and len(again) == 4 and (out / "runs.csv").read_bytes().endswith(b"\n")
    assert [ln.encode() for ln in again[1:]][:-2] == rows[:-2]  # the whole rows were kept, not run again
    redone = {int(r.split(",")[0]): r.split(",")[index] for r in again[1:]}
    assert redone[int(last[0])] == value.decode()  # run again: the same number, whole


def test_a_full_meta_still_fits_when_the_disk_is_full(tmp_path):
    """The meta's room is taken when the set is opened: a disk filled by the data still has it."""
    disk = _mount_tiny(tmp_path)
    try:
        target = disk / "out.csv"
        with OutputFile(target) as outset:
            with open(outset.partial(), "wb", buffering=0) as f:
                with pytest.raises(OSError):
                    while True:
                        f.write(b"1.0,2.0\n" * 1024)
                        f.flush()
            outset.publish("failed", error="No space left on device")
        assert read_meta(meta_path(target))["status"] == "failed"
    finally:
        _umount(disk)


def _mount_tiny(tmp_path: Path, size: str = "200k") -> Path:
    disk = tmp_path / "tiny"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(disk)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({r.stderr.strip() or 'mount refused'}; needs root)")
    return disk


def _umount(disk: Path) -> None:
    subprocess.run(["umount", str(disk)], capture_output=True)


@pytest.mark.slow
def test_full_disks_one_line_and_the_previous_results_untouched(system, tmp_path):
    disk = _mount_tiny(tmp_path)
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    try:
        # a .mat that cannot be written: the previous one and its meta are untouched, no traceback
        mat = disk / "run.mat"
        mat.write_bytes(b"previous")
        meta_path(mat).write_text('{"status": "completed"}')
        r = process(["run", system, "--stop-time", "2", "--output", mat], tmpdir)
        _, err = r.communicate(timeout=120)
        assert r.returncode == 1 and "No space left on device" in err and "Traceback" not in err, err
        assert mat.read_bytes() == b"previous" and meta_path(mat).read_text() == '{"status": "completed"}'
        for p in (mat, meta_path(mat)):
            p.unlink()
        # compare's report on a full disk: one line, nothing published, no truncated PNG
        r = process(["compare", "--system", system, "--scenario", "S1", "--stop-time", "0.2", "--out", disk / "c"],
                    tmpdir)
        _, err = r.communicate(timeout=300)
        assert r.returncode == 1 and "No space left on device" in err and "Traceback" not in err, err
        assert not (disk / "c").exists() and list(disk.iterdir()) == []
        # shadow, demo-plant and build the same way
        log = tmp_path / "log.csv"
        log.write_text('"time","plant.q","plant.u_applied"\n' + "".join(f"{k * 1e-3!r},0.0,0.01\n" for k in range(3000)))
        for argv in (["shadow", log, "--system", system, "--out", disk / "s"],
                     ["demo-plant", "--stop-time", "60", "--out", disk / "d"], ["build", "--out", disk / "b"]):
            r = process(argv, tmpdir)
            _, err = r.communicate(timeout=300)
            assert r.returncode == 1 and "No space left on device" in err and "Traceback" not in err, err
            assert debris(tmpdir, disk) == []
            if argv[0] == "build":  # the FMUs built before the disk filled (the first is small) stay, each whole
                left = list((disk / "b").glob("*")) if (disk / "b").exists() else []
                assert all(p.suffix == ".fmu" and zipfile.ZipFile(p).testzip() is None for p in left), left
                shutil.rmtree(disk / "b", ignore_errors=True)
            assert list(disk.iterdir()) == []
    finally:
        _umount(disk)


def test_a_full_temporary_disk_is_said_as_such(system, tmp_path):
    disk = _mount_tiny(tmp_path)
    try:
        r = process(["run", system, "--stop-time", "0.1"], disk)
        _, err = r.communicate(timeout=120)
        assert r.returncode == 1 and "cannot extract" in err and "No space left" in err, err
        assert "damaged" not in err and list(disk.iterdir()) == []
    finally:
        _umount(disk)


# -- the lock --------------------------------------------------------------------------------------------
def test_three_processes_on_one_lock_never_overlap():
    """2000 acquisitions here (bench/bench_lock.py runs 10 000: 0 overlaps); the lock as it was
    (the file removed before the lock is released, no check after it is granted) overlaps
    within a few hundred, so the count can see an overlap."""
    from bench_lock import overlaps, race

    n, bad, _ = race(3, 2000)
    assert n == 2000 and bad == 0
    n, bad, _ = race(3, 600, broken=True)
    assert bad > 0
    assert overlaps(b"A 1\nR 1\nA 2\nA 3\nR 2\nR 3\n") == 1 and overlaps(b"A 1\nR 1\nA 2\nR 2\n") == 0


# -- memory: the pacer keeps a histogram, not a list ----------------------------------------------------
def test_the_pacer_s_lateness_is_a_fixed_histogram_with_exact_count_and_max():
    from orchestrator.cosim.realtime import LogHistogram

    rng = np.random.default_rng(21)
    late = np.concatenate([rng.lognormal(np.log(2e-5), 1.0, 200_000), np.zeros(1000), [3.7e-3]])
    h = LogHistogram()
    size = len(h.counts)
    for x in late:
        h.add(float(x))
    assert len(h.counts) == size and h.n == len(late) and h.max == late.max()
    for p in (50, 95, 99):
        exact = float(np.percentile(late, p, method="inverted_cdf"))
        assert h.percentile(p) == pytest.approx(exact, rel=0.012), p  # half a bin of 10^(1/100)
