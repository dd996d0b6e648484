"""No way out loses data or leaves debris: signals in every phase, limits, shared outputs,
archive hygiene. Each test drives the real `cosim` process.

The signal trials are seeded: the moments are drawn from a fixed generator over the
start-up (import, extraction, loading, initialization) and the first steps; TMPDIR is a
fresh folder per trial, so every extracted file the run made is seen.
"""
from __future__ import annotations

import json
import os
import random
import resource
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.outputs import meta_path, sibling

ROOT = Path(__file__).resolve().parent.parent
TRIALS = 10


def cosim_process(args, tmpdir: Path, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmpdir), **kw.pop("env", {}))
    return subprocess.Popen([sys.executable, "-m", "orchestrator", *map(str, args)], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def cosim(args, tmpdir: Path, timeout=120, **kw) -> subprocess.CompletedProcess:
    p = cosim_process(args, tmpdir, **kw)
    out, err = p.communicate(timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def one_line_error(r, message: str) -> None:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr, r.stderr


def no_debris(tmpdir: Path, out: Path) -> None:
    assert list(tmpdir.iterdir()) == [], list(tmpdir.iterdir())  # no extracted archive or FMU left
    leftovers = [p.name for p in out.parent.iterdir() if p.name.endswith((".partial", ".lock", ".tmp"))]
    assert leftovers == []


def readable(out: Path) -> int:
    """Rows of the CSV (0 when the run was stopped before it recorded); raises if unreadable."""
    from fmpy.util import read_csv

    if not out.exists():
        return 0
    return len(read_csv(str(out)))


# -- 1, 2: a signal at any moment of a run's start-up or stepping ------------------------------
@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.slow
def test_a_signal_at_a_random_moment(system, tmp_path, sig, status):
    rng = random.Random(1234 + sig)
    early = 0
    for trial in range(TRIALS):
        tmpdir = tmp_path / f"tmp{trial}"
        tmpdir.mkdir()
        out = tmp_path / f"run{trial}.csv"
        p = cosim_process(["run", system, "--stop-time", 60, "--output", out], tmpdir)
        time.sleep(rng.uniform(0.05, 1.0))  # import, extraction, FMU loading, initialization, stepping
        t0 = time.monotonic()
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
        assert time.monotonic() - t0 < 5.0  # at the next safe point (0.5 s; margin for a loaded machine)
        if p.returncode == -sig:
            # the signal came before the interpreter reached the entry point (~30 ms of start-up
            # here, longer on a loaded machine): the default action ended it, which a shell
            # reports as the same status; by then it cannot have started anything
            assert err == "" and not out.exists() and not meta_path(out).exists(), (trial, err)
            no_debris(tmpdir, out)
            early += 1
            continue
        assert p.returncode == status, (trial, err)
        assert "Traceback" not in err and "Fatal" not in err, err
        no_debris(tmpdir, out)
        readable(out)
        meta = meta_path(out)
        if meta.exists():  # no meta: stopped before the command knew its output
            assert json.loads(meta.read_text())["status"] == "interrupted"
    assert early <= TRIALS // 4, early  # the delays are 0.05-1 s: most signals reach the policy


# -- the policy's own rule: one signal raises, once --------------------------------------------------
ONE_RAISE = """
import os, signal, sys
from orchestrator.cosim import signals
signals.install()
signals.set_mode(signals.RAISE)
with signals.deferred(reraise=sys.argv[1] == "reraise"):
    os.kill(os.getpid(), signal.SIGINT)  # a run that returns interrupted: the stop is reported
print("returned", signals.requested() == signal.SIGINT, flush=True)
try:
    os.kill(os.getpid(), signal.SIGINT)  # the same signal passed on again (a parent stopping its workers)
    print("clean-up ran to its end", flush=True)
except signals.Stopped:
    print("raised in the clean-up", flush=True)
"""


@pytest.mark.parametrize("reraise, expected", [
    ("quiet", ["returned True", "clean-up ran to its end"]),  # the block's report was the one stop
    ("reraise", []),  # leaving the block raises the recorded signal: nothing after it runs
])
def test_a_stop_reported_by_a_run_is_the_one_raise(reraise, expected):
    # a compare worker's run returned interrupted, then its parent passed the signal on
    # again while the worker removed its extracted system: a second raise there left the
    # folder half removed (tests above, in about half of the trials)
    r = subprocess.run([sys.executable, "-c", ONE_RAISE, reraise], env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.stdout.split("\n")[:-1] == expected, r.stdout + r.stderr
    assert ("Stopped" in r.stderr) == (reraise == "reraise"), r.stderr


FINISHED_ANYWAY = """
import os, signal, sys
from orchestrator.cosim import signals
from orchestrator.frontdoor import Command, build_parser, run

def publish(args, checked):  # a command whose last step (publishing) holds a signal back
    with signals.deferred(reraise=False):
        os.kill(os.getpid(), getattr(signal, sys.argv[1]))
    print("written", flush=True)
    return 0

def stepped(args, checked):  # a command whose run was stopped by the signal and says so itself
    with signals.deferred(reraise=False):
        os.kill(os.getpid(), getattr(signal, sys.argv[1]))
    print("cosim: interrupted at t = 1 s; results written so far are kept", file=sys.stderr)
    return signals.EXIT_STATUS[signals.requested()]

signals.install()
commands = [Command("publish", "a test command", lambda p: None, publish),
            Command("stepped", "another", lambda p: None, stepped)]
sys.exit(run(build_parser(commands), [sys.argv[2]]))
"""


@pytest.mark.parametrize("sig, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_held_back_while_a_command_finished_is_said_in_one_line(sig, status):
    # the soak's hil trial stopped at 5.6 s: the signal came while the run published its
    # outputs, the command finished, exit 130 and no line said why
    r = subprocess.run([sys.executable, "-c", FINISHED_ANYWAY, sig, "publish"],
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == status and r.stdout == "written\n", r.stdout + r.stderr
    said = [ln for ln in r.stderr.splitlines() if ln.startswith("cosim")]
    assert said == [f"cosim: publish stopped by {sig} as it finished; its work is complete and written"], r.stderr


def test_an_error_in_the_clean_up_of_a_stopped_command_is_the_stop():
    # the soak: identify stopped inside matplotlib's layout, whose clean-up then raised
    # ValueError("Invalid bounding box"): "internal error", exit 1, instead of the stop
    from orchestrator.cosim import signals
    from orchestrator.frontdoor import outcome

    try:
        try:
            raise signals.Stopped(signal.SIGTERM)
        finally:
            raise ValueError("Invalid bounding box")
    except ValueError as exc:
        status, line = outcome(exc, "identify", stopped="nothing was written")
    assert (status, line) == (143, "cosim: identify stopped by SIGTERM; nothing was written")
    try:
        raise ValueError("a failure of its own")
    except ValueError as exc:
        assert outcome(exc, "identify")[0] == 1


@pytest.mark.parametrize("sig, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_command_that_reported_its_stop_is_not_said_to_have_finished(sig, status):
    # hil stopped while stepping said "interrupted at t = 3.75 s", then the front door added
    # "stopped by SIGTERM as it finished; its work is complete": the second line was false
    r = subprocess.run([sys.executable, "-c", FINISHED_ANYWAY, sig, "stepped"],
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == status, r.stdout + r.stderr
    assert r.stderr == "cosim: interrupted at t = 1 s; results written so far are kept\n"


IN_A_FINALIZER = """
import os, signal, sys, time
from orchestrator.cosim import signals

class Finalized:
    def __del__(self):  # where an exception cannot leave: it would be "ignored" and the signal lost
        os.kill(os.getpid(), getattr(signal, sys.argv[1]))
        sum(range(10000))  # the handler runs here, inside the finalizer

signals.install()
signals.set_mode(signals.RAISE)
try:
    Finalized()
    for _ in range(500):
        time.sleep(0.001)
    print("not stopped")
except signals.Stopped as exc:
    print("stopped", exc.exit_status)
"""


@pytest.mark.parametrize("sig, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_that_lands_in_a_finalizer_still_stops_the_command(sig, status):
    # the soak: compare's signal landed in a weakref callback the collector ran
    # (WeakSet._remove): "Exception ignored", the command went on to its end
    r = subprocess.run([sys.executable, "-c", IN_A_FINALIZER, sig], env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert (r.stdout, r.stderr) == (f"stopped {status}\n", "")


SIGNAL_IN_MKDTEMP = """
import os, signal, sys, tempfile
from orchestrator.cosim import signals

real = tempfile.mkdtemp
def mkdtemp(*args, **kw):  # the signal arrives just as the folder exists, before its name is kept
    folder = real(*args, **kw)
    os.kill(os.getpid(), signal.SIGTERM)
    return folder
tempfile.mkdtemp = mkdtemp
signals.install()
signals.set_mode(signals.RAISE)
"""

TEMP_FOLDER = SIGNAL_IN_MKDTEMP + """
from orchestrator.cosim.fmu import FMUComponent
from orchestrator.cosim.ssp import SSPArchive
try:
    if sys.argv[1] == "fmu":
        FMUComponent("plant", sys.argv[2])
    else:
        with SSPArchive(sys.argv[2]):
            pass
    print("not stopped")
except signals.Stopped:
    print("stopped")
print(sorted(os.listdir(tempfile.gettempdir())))
"""


CLOSING = """
import os, shutil, signal, sys, tempfile
from orchestrator.cosim import signals
from orchestrator.cosim.system import open_system

real = shutil.rmtree
calls = []
def rmtree(*args, **kw):  # the signal arrives while the first FMU's folder is removed
    calls.append(args[0])
    if len(calls) == 1:
        os.kill(os.getpid(), signal.SIGTERM)
    return real(*args, **kw)
shutil.rmtree = rmtree
signals.install()
signals.set_mode(signals.RAISE)
try:
    with open_system(sys.argv[1]) as system:
        print(len(system.components), "loaded")
    print("not stopped")
except signals.Stopped:
    print("stopped")
print(sorted(os.listdir(tempfile.gettempdir())))
"""


def test_a_signal_while_a_system_is_closed_closes_every_component(system, tmp_path):
    # the soak: a compare worker stopped as its run ended left three of its four extracted
    # FMUs: the signal, held while the first FMU's folder was removed, was raised at the
    # end of that one's close and left the loop over the others
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = subprocess.run([sys.executable, "-c", CLOSING, str(system)], cwd=ROOT, capture_output=True, text=True,
                       timeout=60, env=dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp)))
    assert r.stdout.splitlines() == ["4 loaded", "stopped", "[]"], r.stdout + r.stderr


BUILDING = SIGNAL_IN_MKDTEMP + """
from fmus.build import build_all
try:
    build_all(sys.argv[1], force=True, identifiers=["Trajectory"])
    print("not stopped")
except signals.Stopped:
    print("stopped")
print(sorted(os.listdir(tempfile.gettempdir())), os.path.exists(sys.argv[1]))
"""


def test_a_build_stopped_as_its_folder_is_made_leaves_none(tmp_path):
    # the soak's build trial 70: stopped at 0.66 s, left ballscrew_fmu_build_...
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = subprocess.run([sys.executable, "-c", BUILDING, str(tmp_path / "dist")], cwd=ROOT, capture_output=True,
                       text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp)))
    assert r.stdout.splitlines() == ["stopped", "[] False"], r.stdout + r.stderr


@pytest.mark.parametrize("what", ["fmu", "ssp"])
def test_a_signal_as_a_temporary_folder_is_made_leaves_none(system, tmp_path, what):
    # the soak: a compare worker stopped while it opened an FMU left fmu_Trajectory_...,
    # a hil run stopped while it loaded its system left cosim_ssp_...: the signal came
    # between the folder's creation and the line that keeps its name for the clean-up
    path = ROOT / "fmus" / "dist" / "Trajectory.fmu" if what == "fmu" else system
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = subprocess.run([sys.executable, "-c", TEMP_FOLDER, what, str(path)], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp)))
    assert r.stdout.splitlines() == ["stopped", "[]"], r.stdout + r.stderr


# -- 3: compare: workers die with their parent -------------------------------------------------------
@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_compare_stops_with_its_workers(system, tmp_path, sig, status):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    out = tmp_path / "cmp"
    p = cosim_process(["compare", "--system", system, "--scenario", "S1", "--out", out, "--jobs", 2], tmpdir)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(tmpdir.iterdir())) < 2:  # both workers loading FMUs
        time.sleep(0.05)
    time.sleep(0.5)
    children = _children(p.pid)
    assert children, "no worker processes"
    t0 = time.monotonic()
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == status and time.monotonic() - t0 < 5.0, err
    time.sleep(0.5)
    assert [c for c in children if _alive(c)] == []
    assert list(tmpdir.iterdir()) == [] and not (out / "results.json").exists()
    assert not out.with_name("cmp.lock").exists()


def _children(pid: int) -> list[int]:
    r = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(x) for x in r.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    status = Path(f"/proc/{pid}/status")
    return status.exists() and "zombie" not in status.read_text()


# -- 4: slow motion still stops at once ------------------------------------------------------------
def test_slow_motion_stops_at_once(system, tmp_path):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    out = tmp_path / "slow.csv"
    p = cosim_process(["run", system, "--stop-time", 1, "--realtime", "1e-5", "--output", out], tmpdir)
    deadline = time.monotonic() + 30
    partial = out.with_name(out.name + ".partial")
    while time.monotonic() < deadline and not partial.exists():
        time.sleep(0.05)
    time.sleep(0.5)  # inside the first 100 s step
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=30)
    assert p.returncode == 143 and time.monotonic() - t0 < 2.0
    no_debris(tmpdir, out)
    assert readable(out) >= 1


# -- 5, 6: numbers that would wrap or overflow: one line, exit 2 ---------------------------------
@pytest.mark.parametrize("args, message", [
    (["--set", "plant.dac_bits=4294967308"], "32-bit FMI integer"),
    (["--set", "plant.dac_bits=1e30"], "32-bit FMI integer"),
    (["--stop-time", "1e308", "--step", "1e-3"], "more steps than can be counted"),
    (["--stop-time", "1e308", "--step", "1e-10"], "below 1e-06 s"),
    (["--step", "1e-200", "--stop-time", "1e-199"], "below 1e-06 s"),
    (["--realtime", "1e-300", "--stop-time", "0.1"], "real-time factor 1e-300 is out of range"),
    (["--stop-time", "1e7"], "more than the limit"),
])
def test_numbers_that_would_wrap_or_overflow(system, tmp_path, args, message):
    one_line_error(cosim(["run", system, *args], tmp_path), message)


def test_compare_out_must_be_a_writable_folder(system, tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    one_line_error(cosim(["compare", "--system", system, "--out", f], tmp_path), "is a file")
    # a read-only place, even for root: sysfs
    r = cosim(["compare", "--system", system, "--out", "/sys/cosim_results"], tmp_path)
    one_line_error(r, "cannot write --out /sys/cosim_results")


# -- 7: memory does not grow with the run ---------------------------------------------------------
@pytest.mark.soak
def test_memory_does_not_grow_with_the_span(system, tmp_path):
    peaks = []
    for span in (5, 40):
        out = tmp_path / f"m{span}.csv"
        r = subprocess.run(["/usr/bin/time", "-f", "%M", sys.executable, "-m", "orchestrator", "run", str(system),
                            "--stop-time", str(span), "--output", str(out), "--backend", "inprocess"],
                           env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr
        peaks.append(int(r.stderr.strip().splitlines()[-1]))  # kB
        assert readable(out) == span * 1000 + 1
    assert peaks[1] < 1.1 * peaks[0] + 5000, peaks  # 8 x the span, the same memory (within 10 %)


# -- 8: shared outputs ------------------------------------------------------------------------------------
def test_two_runs_on_one_output_the_second_is_refused(system, tmp_path):
    out = tmp_path / "same.csv"
    first = cosim_process(["run", system, "--stop-time", 30, "--output", out], tmp_path)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not out.with_name("same.csv.lock").exists():
        time.sleep(0.05)
    second = cosim(["run", system, "--stop-time", 1, "--output", out], tmp_path)
    one_line_error(second, "is being written by another run (pid")
    first.send_signal(signal.SIGINT)
    first.communicate(timeout=30)
    rows = np_time = readable(out)
    from fmpy.util import read_csv
    np_time = read_csv(str(out))["time"]
    assert rows > 1 and np.all(np.diff(np_time) > 0)  # one writer: time never goes back


def test_a_failed_run_leaves_its_own_file_and_bad_input_none(system, tmp_path):
    out = tmp_path / "run.csv"
    assert cosim(["run", system, "--stop-time", 2, "--output", out], tmp_path).returncode == 0
    assert readable(out) == 2001
    # fails while stepping (the network's input overflows at the first step): its own CSV
    failed = cosim(["run", system, "--stop-time", 2, "--output", out, "--set", "estimator.q_scale=1e-160"], tmp_path)
    assert failed.returncode == 1, failed.stderr
    assert readable(out) < 2001 and json.loads(meta_path(out).read_text())["status"] == "failed"
    # bad input: nothing is created or touched
    fresh = tmp_path / "never.csv"
    bad = cosim(["run", system, "--stop-time", 1, "--output", fresh, "--set", "plant.J=-1"], tmp_path)
    assert bad.returncode == 2 and not fresh.exists() and not meta_path(fresh).exists()


# -- 9: archives ---------------------------------------------------------------------------------------
def test_an_archive_that_expands_too_much_is_not_extracted(system, tmp_path):
    bomb = tmp_path / "bomb.ssp"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", "<x/>")
        z.writestr("resources/zeros.bin", b"\0" * (8 * 1024 * 1024))  # 8 MiB of zeros, ~8 kB compressed
    r = cosim(["run", bomb, "--stop-time", 1], tmp_path, env={"COSIM_MAX_EXTRACTED_BYTES": str(4 * 1024 * 1024)})
    one_line_error(r, "would expand to")
    assert bomb.stat().st_size < 100_000


def test_component_sources_stay_inside_the_archive(system, tmp_path):
    evil = tmp_path / "evil.ssp"
    with zipfile.ZipFile(system) as src, zipfile.ZipFile(evil, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b'source="resources/BallScrewPlant.fmu"', b'source="../BallScrewPlant.fmu"')
            dst.writestr(item, data)
    one_line_error(cosim(["run", evil, "--stop-time", 0.1], tmp_path), "points outside the system")


def test_a_full_disk_keeps_whole_lines(system, tmp_path):
    disk = tmp_path / "tiny"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(disk)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        out = disk / "run.csv"
        r = cosim(["run", system, "--stop-time", 5, "--output", out], tmp_path)
        assert r.returncode == 1 and "No space left on device" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert 100 < readable(out) < 5001  # whole lines up to the full disk
        # no partial, lock or temp file left; the run's own meta says it failed (its room was kept from the start)
        assert sorted(p.name for p in disk.iterdir()) == ["run.csv", "run.csv.meta.json"]
        meta = json.loads(meta_path(out).read_text())
        assert meta["status"] == "failed" and "No space left" in meta["error"], meta
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def test_an_fmu_whose_guid_differs_from_its_builds_is_refused(system, tmp_path):
    from orchestrator.cosim.errors import UsageError
    from orchestrator.cosim.fmu import FMUComponent

    with zipfile.ZipFile(system) as z:
        original = z.read("resources/BallScrewPlant.fmu")
    src = tmp_path / "orig.fmu"
    src.write_bytes(original)
    bad = tmp_path / "BallScrewPlant.fmu"
    with zipfile.ZipFile(src) as a, zipfile.ZipFile(bad, "w") as b:
        for item in a.infolist():
            data = a.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'guid="', b'guid="0', 1)
            b.writestr(item, data)
    with pytest.raises(UsageError, match="mixes two builds"):
        FMUComponent("plant", bad)
    FMUComponent("plant", src).close()  # the original loads
