"""The shipped SSP system through the master, libcosim and fmpy.ssp; the command line."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.outputs import meta_path, sibling

from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.ssp import SSPArchive
from orchestrator.cosim.system import open_system, run_system
from orchestrator.study.experiment import RECORD

from loops import hand_written_loop  # tests/ is on sys.path (pytest rootdir-relative import)

ROOT = Path(__file__).resolve().parent.parent


def cosim(*args, timeout=300, tmpdir=None, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if tmpdir is not None:  # where the run extracts FMUs and archives (to check the clean-up)
        env["TMPDIR"] = str(tmpdir)
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=kw.get("cwd", ROOT))


def fresh_tmpdir(tmp_path: Path) -> Path:
    d = tmp_path / "TMPDIR"
    d.mkdir()
    return d


# -- the system file ---------------------------------------------------------------------
def test_system_file_structure(system):
    with SSPArchive(system) as desc:
        assert [c.name for c in desc.components] == ["trajectory", "plant", "controller", "estimator"]
        assert desc.step == 1e-3 and desc.stop_time == 40.0
        assert ("controller", "u", "plant", "u") in desc.connections
        assert {"S1", "S2", "S3", "S4", "R1", "R2", "R3", "AB", "ABFO", "ABFORO", "oracle-S2"} <= set(
            desc.parameter_set_names())
        s2 = desc.start_values(["S2", "AB"])
        assert s2["plant"]["friction_scale"] == 1.4 and s2["controller"]["mode"] == 0
        assert desc.start_values()["controller"]["mode"] == 2  # ABFORO by default
        oracle = desc.start_values(["S3", "oracle-S3"])["controller"]
        assert oracle["mode"] == 3 and oracle["T_c"] == pytest.approx(0.088 * 1.3)


def test_ssd_is_schema_valid_for_fmpy(system):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(system))  # validates against the SSP 1.0 schema
    assert [e.name for e in ssd.system.elements] == ["trajectory", "plant", "controller", "estimator"]


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_fmus_through_the_master_equal_the_in_process_loop(system, algorithm):
    # the four FMUs (fmpy) against the same models in process, same algorithm: 1e-9
    kw = dict(stop_time=3.0, algorithm=algorithm, parameter_sets=["S4"], record=RECORD)
    fmu, _ = run_system(system, backend="fmu", **kw)
    inproc, _ = run_system(system, backend="inprocess", **kw)
    for name in RECORD:
        np.testing.assert_allclose(fmu[name], inproc[name], rtol=0, atol=1e-9, err_msg=name)


def test_in_process_system_equals_the_hand_written_loop(system):
    # the system file in process (its connections, its S2 and AB parameter sets) against the
    # loop written out by hand with S2's plant (friction x1.4, docs/benchmark.md) and AB;
    # 1e-12: the components see t_n + h where the hand loop has (n + 1) h (one ulp)
    from fmus.models import PlantParams

    n = 2000
    a, _ = run_system(system, backend="inprocess", stop_time=n * 1e-3, parameter_sets=["S2", "AB"], record=RECORD)
    q, u = hand_written_loop(n, plant=PlantParams.from_flat(friction_scale=1.4), mode=0)
    np.testing.assert_allclose(a["plant.q"][:n], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a["controller.u"][:n], u, rtol=0, atol=1e-12)
    assert np.max(np.abs(u)) > 0.05  # the loop did something (friction compensation at reversals)


def test_abfo_without_the_estimator_is_the_same_run(system):
    # the ABFO set turns the estimator off (a run does not pay for the network); ABFO's law
    # does not read T_d_hat, so with the estimator running (mode 1 set alone) the run is the
    # same to the last bit, while the network does output something there (S4: the load)
    kw = dict(stop_time=3.0, backend="inprocess", record=["plant.q", "controller.u", "estimator.T_d_hat"])
    off, _ = run_system(system, parameter_sets=["S4", "ABFO"], **kw)
    on, _ = run_system(system, parameter_sets=["S4"], overrides={"controller.mode": 1}, **kw)
    np.testing.assert_array_equal(off["plant.q"], on["plant.q"])
    np.testing.assert_array_equal(off["controller.u"], on["controller.u"])
    assert np.all(off["estimator.T_d_hat"] == 0.0) and np.max(np.abs(on["estimator.T_d_hat"])) > 1e-4


def test_runs_unchanged_in_libcosim(system):
    # libcosim (C++) reads the same .ssp: its first parameter set per component (S1, R1,
    # ABFORO) and its fixed step from the OSP annotation. Its fixed-step algorithm is
    # Jacobi: compare with the master's Jacobi run. Tolerance 1e-9: libcosim counts
    # time in integer nanoseconds, so the components see t_n to within 1e-9 s.
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    n = 2000
    ex = CosimExecution.from_ssp_file(str(system))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    infos = {s.name.decode(): s.index for s in ex.slave_infos()}
    variables = {name: {v.name.decode(): v.reference for v in ex.slave_variables(idx)} for name, idx in infos.items()}
    watch = [("plant", "q"), ("plant", "q_true"), ("controller", "u"), ("estimator", "T_d_hat")]
    rows = []
    for k in range(n):
        assert ex.step(1), f"libcosim step {k} failed"
        rows.append([obs.last_real_values(infos[c], [variables[c][v]])[0] for c, v in watch])
    ours, _ = run_system(system, backend="fmu", stop_time=n * 1e-3, algorithm="jacobi",
                         record=[f"{c}.{v}" for c, v in watch])
    rows = np.array(rows)
    for j, (c, v) in enumerate(watch):
        # after libcosim's step k the outputs are those of t_(k+1); ours are sampled at t_(k+1)
        np.testing.assert_allclose(rows[:, j], ours[f"{c}.{v}"][1:n + 1], rtol=0, atol=1e-9, err_msg=f"{c}.{v}")


def test_runs_unchanged_in_fmpy_ssp(system):
    # fmpy.ssp.simulate_ssp: a basic Jacobi master that starts from zero inputs and
    # applies no parameter bindings of its own, so pass the default sets. It must run and
    # track like our Jacobi master.
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    with SSPArchive(system) as desc:
        start = desc.start_values()
    ps = ParameterSet(name="defaults")
    ps.parameters = [Parameter(name=f"{c}.{k}", value=v) for c, vals in start.items() for k, v in vals.items()]
    theirs = simulate_ssp(str(system), stop_time=2.0, step_size=1e-3, parameter_set=ps)
    ours, _ = run_system(system, backend="fmu", stop_time=2.0, algorithm="jacobi", record=["plant.q_true"])
    assert len(theirs) == 2001
    # fmpy.ssp labels the values after its step k with t_k (they belong to t_k+1)
    # (the different first step leaves the quantized loops a few 1e-5 rad apart: 1e-4)
    np.testing.assert_allclose(theirs["plant.q_true"][-501:-1], ours["plant.q_true"][-500:], atol=1e-4)
    assert np.max(np.abs(theirs["plant.q"] - theirs["trajectory.q_d"])) < 2e-3


# -- recording, metadata, interruption, clean-up ------------------------------------------
def test_run_writes_csv_and_metadata_and_cleans_up(system, tmp_path):
    from fmpy.util import read_csv

    tmpdir = fresh_tmpdir(tmp_path)
    out = tmp_path / "run.csv"
    t0 = time.monotonic()
    r = cosim("run", system, "--stop-time", "1", "--output", out, "--record", "plant.q,controller.u",
              "--parameter-set", "S2", "--set", "controller.k_1=25", tmpdir=tmpdir)
    elapsed = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    data = read_csv(out)
    assert data.dtype.names == ("time", "plant.q", "controller.u") and len(data) == 1001
    meta = json.loads(meta_path(out).read_text())
    assert meta["status"] == "completed" and meta["steps"] == 1000 and meta["algorithm"] == "gauss-seidel"
    assert meta["parameters"]["controller"]["k_1"] == 25.0 and meta["parameters"]["plant"]["friction_scale"] == 1.4
    assert set(meta["fmu_sha256"]) == {"trajectory", "plant", "controller", "estimator"}
    assert "fmpy" in meta["versions"]
    # the run's wall time in seconds: within what the clock outside the command saw, and
    # at least the time 1000 steps of four FMUs take (10 us each is a generous floor)
    assert 1000 * 10e-6 < meta["wall_time_s"] < elapsed
    assert list(tmpdir.iterdir()) == []  # the archive and the four FMUs were extracted there


def test_mat_output(system, tmp_path):
    from scipy.io import loadmat

    out = tmp_path / "run.mat"
    result, info = run_system(system, stop_time=0.5, output=out, record=["plant.q", "controller.u"])
    mat = loadmat(out, squeeze_me=True, struct_as_record=False)
    np.testing.assert_array_equal(mat["time"], result["time"])
    np.testing.assert_array_equal(mat["plant"].q, result["plant.q"])
    np.testing.assert_array_equal(mat["controller"].u, result["controller.u"])
    assert json.loads(meta_path(out).read_text())["status"] == "completed"


def test_ctrl_c_keeps_what_was_recorded(system, tmp_path):
    from fmpy.util import read_csv

    tmpdir = fresh_tmpdir(tmp_path)
    out = tmp_path / "long.csv"
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmpdir))
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", str(system), "--stop-time", "600",
                          "--output", str(out), "--record", "plant.q"], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = out.with_name(out.name + ".partial")  # the rows stream there; renamed when the run ends
    deadline = time.time() + 60
    while time.time() < deadline and (not partial.exists() or partial.stat().st_size < 2000):
        time.sleep(0.2)
    rows_while_running = len(read_csv(partial))  # readable while the run goes on
    assert rows_while_running > 10
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    data = read_csv(out)
    assert len(data) >= rows_while_running and not partial.exists()
    assert json.loads(meta_path(out).read_text())["status"] == "interrupted"
    assert list(tmpdir.iterdir()) == []


def test_realtime_pacing_reports_rtf(system):
    r = cosim("run", system, "--stop-time", "0.5", "--realtime", "2", "--backend", "inprocess")
    assert r.returncode == 0, r.stderr
    assert "target RTF 2" in r.stdout and "measured" in r.stdout and "p99" in r.stdout


# -- bad input: one line, exit status 2 ----------------------------------------------------
def _broken(tmp_path: Path, system: Path, name: str, edit) -> Path:
    folder = tmp_path / name
    with zipfile.ZipFile(system) as z:
        z.extractall(folder)
    edit(folder)
    return folder


def _loop(folder: Path) -> None:
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text().replace('startElement="plant" startConnector="q" endElement="estimator"',
                                   'startElement="controller" startConnector="u" endElement="estimator"')
    ssd.write_text(text)


BAD = {
    "unknown component": (["--set", "robot.x=1"], "no component 'robot'"),
    "unknown variable": (["--set", "plant.sigma_9=1"], "no variable 'sigma_9'"),
    "out of range": (["--set", "plant.J=-1"], "PlantParams.J = -1 kg.m2 is out of range"),
    "integer expected": (["--set", "plant.dac_bits=12.5"], "dac_bits"),
    "recorded twice": (["--record", "plant.q,plant.q"], "named twice"),
    "output is a folder": (["--output", "/tmp"], "is a folder"),
    "not a whole number of steps": (["--stop-time", "0.0025"], "whole number"),
    "not a number": (["--set", "plant.J=nan"], "finite"),
    "negative stop time": (["--stop-time", "-1"], "positive"),
    "zero step": (["--step", "0"], "positive"),
    "unknown parameter set": (["--parameter-set", "S9"], "no parameter set 'S9'"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_run_arguments(system, case):
    args, message = BAD[case]
    r = cosim("run", system, *args, *([] if "--stop-time" in args else ["--stop-time", "0.1"]))
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr, r.stderr


def _strip_binaries(folder: Path) -> None:
    fmu = folder / "resources" / "BallScrewPlant.fmu"
    with zipfile.ZipFile(fmu) as z:
        items = [(i, z.read(i)) for i in z.infolist() if not i.filename.startswith("binaries/")]
    with zipfile.ZipFile(fmu, "w") as z:
        for i, data in items:
            z.writestr(i, data)


@pytest.mark.parametrize("case", ["missing", "not a zip", "no ssd", "bad xml", "missing fmu", "fmu without binary",
                                  "algebraic loop"])
def test_bad_system_files(system, tmp_path, case):
    if case == "missing":
        path, message = tmp_path / "nope.ssp", "does not exist"
    elif case == "not a zip":
        path = tmp_path / "text.ssp"
        path.write_text("hello")
        message = "not an SSP archive"
    elif case == "no ssd":
        path = tmp_path / "empty.ssp"
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("readme.txt", "x")
        message = "no SystemStructure.ssd"
    elif case == "bad xml":
        path = _broken(tmp_path, system, "badxml", lambda f: (f / "SystemStructure.ssd").write_text("<ssd:Sys"))
        message = "not a valid SSP system description"
    elif case == "missing fmu":
        path = _broken(tmp_path, system, "nofmu", lambda f: (f / "resources" / "BallScrewPlant.fmu").unlink())
        message = "BallScrewPlant.fmu is missing"
    elif case == "fmu without binary":
        path = _broken(tmp_path, system, "nobinary", _strip_binaries)
        message = "BallScrewPlant.fmu cannot be loaded here"
    else:
        path = _broken(tmp_path, system, "loop", _loop)
        message = "algebraic loop"
    r = cosim("run", path, "--stop-time", "0.1")
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("args, message", [
    (["--scenario", "S9"], "S9"),
    (["--jobs", "0"], "at least 1"),
    (["--stop-time", "nan"], "positive finite"),
])
def test_bad_compare_arguments(system, tmp_path, args, message):
    r = cosim("compare", "--system", system, "--out", tmp_path, *args)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and message in r.stderr, r.stderr


def test_bad_demo_arguments(tmp_path):
    r = cosim("demo-plant", "--stop-time", "-1", "--out", tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "positive" in r.stderr


def test_compare_ctrl_c_in_one_process(system, tmp_path):
    tmpdir = fresh_tmpdir(tmp_path)
    out = tmp_path / "cmp"
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmpdir))
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", "compare", "--system", str(system), "--jobs", "1",
                          "--scenario", "S1", "--out", str(out)], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(tmpdir.iterdir()) and p.poll() is None:
        time.sleep(0.02)  # the first run is extracting its FMUs
    assert any(tmpdir.iterdir()), f"the compare run never started: {p.poll()=} {p.stderr.read() if p.poll() is not None else ''}"
    time.sleep(1.0)  # and stepping (loading takes ~0.3 s)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == ("cosim: compare stopped by SIGINT; no results written; the previous ones "
                                            "are untouched")
    assert not (out / "results.json").exists() and list(tmpdir.iterdir()) == []


def test_oracle_row_follows_plant_overrides():
    # one rule for the oracle: its nominal model is the plant's true friction, with the
    # user's plant overrides; the system file's oracle sets come from the same rule
    from orchestrator.study.experiment import parameter_sets, run_values

    got = run_values("S3", "R1", "oracle", {"plant.T_c_scale": 1.2})
    assert got["controller.T_c"] == pytest.approx(0.088 * 1.2)  # the override replaces S3's 1.3
    assert got["controller.T_s"] == pytest.approx(0.11 * 1.3) and got["controller.sigma_2"] == pytest.approx(0.02)
    assert run_values("S3", "R1", "oracle", {"controller.T_c": 0.1})["controller.T_c"] == 0.1  # explicit wins
    assert "controller.T_c" not in run_values("S3", "R1", "ABFO", {"plant.T_c_scale": 1.2})
    sets = dict(parameter_sets()["controller"])
    plain = run_values("S3", "R1", "oracle")
    assert sets["oracle-S3"] == {k.split(".", 1)[1]: v for k, v in plain.items() if k.startswith("controller.")}


def test_algebraic_loop_is_named(system, tmp_path):
    path = _broken(tmp_path, system, "loop2", _loop)
    with pytest.raises(UsageError, match=r"algebraic loop .*estimator\.T_d_hat.*controller\.u|"
                                         r"algebraic loop .*controller\.u.*estimator\.T_d_hat"):
        run_system(path, stop_time=0.1, backend="inprocess")


# -- the comparison -------------------------------------------------------------------------
@pytest.mark.slow
def test_compare_writes_results_and_report(system, tmp_path):
    r = cosim("compare", "--scenario", "S4", "--system", system, "--out", tmp_path, "--stop-time", "4")
    assert r.returncode == 0, r.stderr
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["reference"] == "R1" and results["window"] == [2.0, 4.0]
    assert set(results["scenarios"]["S4"]) == {"AB", "ABFO", "ABFORO", "oracle", "composite"}
    for row in results["scenarios"]["S4"].values():
        assert set(row) >= {"rms_error", "max_error", "rms_u"} and all(np.isfinite(list(row.values())))
    # every claim check agrees with the table, recomputed here from the claim's own words
    rms = {m: row["rms_error"] for m, row in results["scenarios"]["S4"].items()}
    checks = results["checks"]
    assert {c["scenario"] for c in checks} == {"S4"} and len(checks) >= 2
    for c in checks:  # "MODE <= F x VERSUS" or "MODE <= F x min(A, B, C)"
        mode, _, limit, _, versus = c["claim"].split(" ", 4)
        versus = versus.removeprefix("min(").removesuffix(")").split(", ")
        ratio, limit = rms[mode] / min(rms[m] for m in versus), float(limit)
        assert c["ratio"] == pytest.approx(ratio, rel=1e-12) and c["passed"] == (ratio <= limit), c
    report = (tmp_path / "report.md").read_text()
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(pngs) == 6 and all(f"]({p})" in report for p in pngs)
    assert "S4" in r.stdout and "report:" in r.stdout


@pytest.mark.slow
def test_compare_on_every_reference_writes_one_report(system, tmp_path):
    # --reference all: the 12 runs in one pool; DIR/<ref>/ in the one-reference shape, the
    # claims each reference makes (S4 <= 0.7 only on R1), one report with every table
    r = cosim("compare", "--scenario", "S4", "--reference", "all", "--system", system, "--out", tmp_path,
              "--stop-time", "2", "--mode", "ABFO,ABFORO,oracle,composite")
    assert r.returncode == 0, r.stderr
    results = json.loads((tmp_path / "results.json").read_text())
    assert list(results["references"]) == ["R1", "R2", "R3"] and results["window"] == [1.0, 2.0]
    summary = (tmp_path / "report.md").read_text()
    for ref, res in results["references"].items():
        alone = json.loads((tmp_path / ref / "results.json").read_text())
        assert alone["reference"] == ref and alone["scenarios"] == res["scenarios"]
        assert list(res["scenarios"]["S4"]) == ["ABFO", "ABFORO", "oracle", "composite"]  # --mode: no AB
        claims = {c["claim"] for c in res["checks"]}
        assert ("ABFORO <= 0.7 x ABFO" in claims) == (ref == "R1") and "ABFORO <= 1.01 x ABFO" in claims
        assert {"composite <= 1.05 x oracle", "composite <= 1 x ABFORO"} <= claims
        assert f"]({ref}/report.md)" in summary and f"reference {ref}," in summary and f"reference {ref}," in r.stdout
        assert len(list((tmp_path / ref).glob("S4_*.png"))) == 6
    # the three references ran different trajectories
    assert len({res["scenarios"]["S4"]["ABFO"]["rms_error"] for res in results["references"].values()}) == 3
    failed = [c for res in results["references"].values() for c in res["checks"] if not c["passed"]]
    assert ("Every claim holds." in summary) == (not failed)
    bad = cosim("compare", "--reference", "R4", "--system", system, "--out", tmp_path / "x")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "R4" in bad.stderr
    bad = cosim("compare", "--mode", "ABFO,PID", "--system", system, "--out", tmp_path / "x")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "'PID'" in bad.stderr


def test_the_python_api_names_every_command(system, tmp_path):
    # the README's Python API: one import for what each command does
    import orchestrator.api as api

    for name in api.__all__:
        assert callable(getattr(api, name)), name
    paths = api.build_all(tmp_path / "dist", identifiers=["Trajectory"])
    assert [p.name for p in paths] == ["Trajectory.fmu"] and paths[0].stat().st_size > 10_000
    with pytest.raises(UsageError, match="no DCP rig answers at udp://127.0.0.1:9"):
        api.run_hil(system, "udp://127.0.0.1:9", stop_time=0.01)
