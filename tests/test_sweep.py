"""cosim sweep: studies on local processes and on a Dask cluster, failures, resume, Ctrl-C."""
from __future__ import annotations

import collections
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.cosim.executors import LocalExecutor, Task
from orchestrator.study.sweep import Study, sweep

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def rows(out: Path) -> list[dict]:
    with open(out / "runs.csv") as f:
        return list(csv.DictReader(f))


def small(system, **kw) -> Study:
    base = dict(system=str(system), vary={"plant.friction_scale": [0.8, 1.4], "plant.J_load": [0.0, 0.05]},
                modes=["AB", "ABFO"], samples=3, stop_time=2.0, seed=7)
    return Study(**{**base, **kw})


@pytest.mark.slow
def test_a_study_runs_every_sample_and_mode_reproducibly(system, tmp_path):
    summary = sweep(small(system), tmp_path / "a", jobs=2, show_progress=False)
    assert summary["completed"] == 6 and summary["failed"] == 0
    got = rows(tmp_path / "a")
    assert sorted(int(r["run"]) for r in got) == list(range(6))
    assert {r["mode"] for r in got} == {"AB", "ABFO"}
    for r in got:
        assert 0.8 <= float(r["plant.friction_scale"]) <= 1.4 and 0 <= float(r["plant.J_load"]) <= 0.05
        assert float(r["rms_error"]) > 0
    # the same study, seed and all: the same values and the same numbers
    sweep(small(system), tmp_path / "b", jobs=1, show_progress=False)
    key = lambda r: int(r["run"])  # noqa: E731
    for a, b in zip(sorted(got, key=key), sorted(rows(tmp_path / "b"), key=key)):
        assert a["plant.friction_scale"] == b["plant.friction_scale"] and a["rms_error"] == b["rms_error"]
    # AB is worse than ABFO on every sample (the paper's ranking)
    by = {(r["sample"], r["mode"]): float(r["rms_error"]) for r in got}
    assert all(by[s, "ABFO"] < by[s, "AB"] for s in ("0", "1", "2"))
    assert (tmp_path / "a" / "summary.png").stat().st_size > 1000
    assert "median RMS error" in (tmp_path / "a" / "report.md").read_text()


def test_a_failed_run_is_recorded_and_the_others_go_on(system, tmp_path):
    # the network's input overflows at the first step with q_scale = 1e-160: a run that fails while stepping
    study = Study(system=str(system), vary={"estimator.q_scale": [1e-160, 0.1]}, levels={"estimator.q_scale": True},
                  modes=["ABFORO"], design="grid", stop_time=1.0)
    summary = sweep(study, tmp_path / "f", jobs=2, show_progress=False)
    got = {float(r["estimator.q_scale"]): r for r in rows(tmp_path / "f")}
    assert got[1e-160]["status"] == "failed" and "estimator" in got[1e-160]["message"]
    assert got[0.1]["status"] == "completed" and summary["failed"] == 1


def test_a_value_out_of_range_is_refused_before_any_run(system, tmp_path):
    from orchestrator.cosim.errors import UsageError

    study = Study(system=str(system), vary={"plant.J": [-1.0, 0.246]}, levels={"plant.J": True}, modes=["ABFO"],
                  design="grid", stop_time=1.0)
    with pytest.raises(UsageError, match="J = -1"):
        sweep(study, tmp_path / "f", jobs=2, show_progress=False)
    assert not (tmp_path / "f").exists()


def test_a_killed_run_takes_only_itself_down():
    results = {o.index: o for o in LocalExecutor(2).run([Task(_pid), Task(_kill_self), Task(_pid)])}
    assert results[0].ok and results[2].ok
    assert results[1][1:] == ("failed", "the run's process died (killed by SIGKILL)")


def _pid(progress):
    return os.getpid()


def _kill_self(progress):
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.slow
def test_ctrl_c_keeps_what_finished_and_a_rerun_resumes(system, tmp_path):
    out = tmp_path / "r"
    args = [sys.executable, "-m", "orchestrator", "sweep", str(system), "--vary", "plant.friction_scale=0.8:1.4",
            "--mode", "ABFO", "--samples", "6", "--stop-time", "3", "--jobs", "1", "--out", str(out)]
    p = subprocess.Popen(args, env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not (out / "runs.csv").exists() or len(rows(out)) < 2):
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    finished = [r for r in rows(out) if r["status"] == "completed"]
    assert 2 <= len(finished) < 6
    r = subprocess.run(args, env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    final = rows(out)
    assert sorted(int(x["run"]) for x in final) == list(range(6)) and all(x["status"] == "completed" for x in final)
    for old in finished:  # not run again: the same row
        assert next(x for x in final if x["run"] == old["run"])["wall_time_s"] == old["wall_time_s"]


def test_another_study_in_the_same_folder_is_refused(system, tmp_path):
    from orchestrator.cosim.errors import UsageError

    sweep(small(system, samples=1, modes=["ABFO"]), tmp_path / "s", jobs=1, show_progress=False)
    with pytest.raises(UsageError, match="holds another study"):
        sweep(small(system, samples=2, modes=["ABFO"]), tmp_path / "s", jobs=1, show_progress=False)


@pytest.mark.slow
def test_dask_cluster_gives_the_local_numbers(system, tmp_path):
    distributed = pytest.importorskip("distributed")
    study = small(system, samples=2)
    local = sweep(study, tmp_path / "local", jobs=2, show_progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        remote = sweep(study, tmp_path / "dask", executor=c.scheduler_address.replace("tcp://", "dask://"),
                       show_progress=False)
    assert remote["completed"] == local["completed"] == 4
    a = {r["run"]: r["rms_error"] for r in rows(tmp_path / "local")}
    b = {r["run"]: r["rms_error"] for r in rows(tmp_path / "dask")}
    assert a == b  # the FMUs ran in the workers' own processes and gave the same numbers


@pytest.mark.slow
def test_study_file_and_bad_input(system, tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text(f'system = "{system}"\nmodes = ["ABFO"]\nsamples = 1\nstop_time = 1.0\n'
                    '[vary]\n"plant.friction_scale" = [0.9, 1.1]\n"plant.dac_bits" = {levels = [10, 12]}\n')
    r = subprocess.run([sys.executable, "-m", "orchestrator", "sweep", "--study", str(toml), "--out",
                        str(tmp_path / "t"), "--jobs", "1"], env=ENV, cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "t" / "study.json").read_text())["study"]["levels"]["plant.dac_bits"] is True
    with socket.socket() as nobody:  # bound, never listening (held: no scheduler can take the port meanwhile)
        nobody.bind(("127.0.0.1", 0))
        no_scheduler = f"dask://127.0.0.1:{nobody.getsockname()[1]}"
        for args, message in ((["--vary", "plant.x=2:1"], "LOW < HIGH"),
                              (["--mode", "XY", "--vary", "plant.J=0.2:0.3"], "--mode 'XY'"),
                              (["--vary", "plant.J=0.2:0.3", "--executor", no_scheduler], "no Dask scheduler")):
            r = subprocess.run([sys.executable, "-m", "orchestrator", "sweep", str(system), *args, "--out",
                                str(tmp_path / "bad")], env=ENV, cwd=ROOT, capture_output=True, text=True,
                               timeout=120)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr


@pytest.mark.parametrize("samples", [3, 30])
def test_a_latin_hypercube_gives_every_level_equally_often_and_every_stratum_once(samples):
    # the design's definition, counted: with n samples each of the n equal strata of a range
    # holds exactly one sample, and each of the k levels of a discrete factor (n a multiple
    # of k) appears n / k times, the lowest and the highest as often as the middle one
    study = Study(system="unused.ssp", vary={"plant.dac_bits": [10.0, 12.0, 14.0], "plant.friction_scale": [0.8, 1.4],
                                             "plant.J_load": [0.0, 0.05, 0.1]},
                  levels={"plant.dac_bits": True, "plant.J_load": True}, samples=samples, seed=11)
    table = study.samples_table()
    assert len(table) == samples
    for name in ("plant.dac_bits", "plant.J_load"):
        counts = collections.Counter(row[name] for row in table)
        assert sorted(counts) == study.vary[name] and set(counts.values()) == {samples // 3}, (name, counts)
    strata = sorted(int((row["plant.friction_scale"] - 0.8) / 0.6 * samples) for row in table)
    assert strata == list(range(samples))
