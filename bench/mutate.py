"""Mutation testing of the models, the master and the hardware adapter (mutmut 3).

    make mutate           # or: .venv/bin/python bench/mutate.py [--quick] [--max-children 2]

The repository is never touched: the tracked (and new, not ignored) files are copied to
``<out>/work``, mutmut's configuration is appended to the copy's pyproject.toml, and
``mutmut run`` works there (its ``mutants/`` tree is ``<out>/work/mutants``). The results
are read back from mutmut's meta files and written to ``<out>/report.md`` and
``<out>/report.json``: the mutation score per file and per area, the counts by status and
every surviving mutant with its diff.

mutmut 3 imports the code it mutates from its ``mutants/`` copy through trampolines, so
only tests that run the code in the pytest process can kill a mutant; tests that drive
compiled FMUs or a rig in another process see the original code. The selection below is
the in-process unit tests without the slow ones (DESELECTED, with the reason), and a
mutant of a file runs only the tests of TESTS_FOR for that file (bench/MUTATION.md gives
the rationale and the measured times).
``--keep`` reuses the previous work tree: mutmut then re-tests only the mutants of
functions (and of tests) that changed, which is for iterating on tests, not for the
score of record.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: what is mutated, by area (files relative to the repository)
AREAS = {
    "fmus/models": sorted(str(p.relative_to(ROOT)) for p in (ROOT / "fmus" / "models").glob("*.py")),
    "master": ["orchestrator/cosim/master.py", "orchestrator/cosim/schedule.py"],
    "adapter": ["hardware/adapter.py"],
}

#: the in-process unit tests that exercise the mutated code (all run in the pytest process)
TESTS = [
    "tests/test_plant.py", "tests/test_friction.py", "tests/test_controller.py", "tests/test_dob.py",
    "tests/test_estimator.py", "tests/test_projection.py", "tests/test_rnn_dekf.py", "tests/test_velocity.py",
    "tests/test_trajectory.py", "tests/test_params.py", "tests/test_dependencies.py", "tests/test_master.py",
    "tests/test_adapter.py",
    # the one vendor test that drives the adapter (the others test the hardware/vendors package, some in real time)
    "tests/test_vendors.py::test_labjack_read_error_through_the_adapter_ends_in_the_safe_state",
    "tests/test_mutants_models.py",
]
_MODELS_OWN = "tests/test_mutants_models.py"
#: which of the selected test files run a mutant of each file: the tests of the module itself and
#: of the ones it is a part of at most one level up. mutmut runs, for a mutant, every selected test
#: that reaches the mutated function, however deep: the controller's closed-loop tests reach the
#: plant, the friction model and the parameter records through five layers and would run for each of
#: their mutants (29 s of a plant mutant's 40). The filter is a pytest plugin (PLUGIN below) that
#: drops, in a mutant's process, the tests outside this list; mutmut's own selection still decides
#: which tests reach the function. A file not listed here keeps every test that reaches it.
TESTS_FOR = {
    "fmus/models/contract.py": ["tests/test_dependencies.py", "tests/test_params.py", "tests/test_plant.py",
                                "tests/test_trajectory.py", _MODELS_OWN],
    "fmus/models/params.py": ["tests/test_params.py", "tests/test_dependencies.py", "tests/test_plant.py",
                              "tests/test_friction.py", _MODELS_OWN],
    "fmus/models/paper.py": ["tests/test_params.py", _MODELS_OWN],
    "fmus/models/plant.py": ["tests/test_plant.py", "tests/test_velocity.py", "tests/test_dob.py", _MODELS_OWN],
    "fmus/models/sensors.py": ["tests/test_plant.py", "tests/test_velocity.py", _MODELS_OWN],
    "fmus/models/friction.py": ["tests/test_friction.py", "tests/test_plant.py", _MODELS_OWN],
    "fmus/models/velocity.py": ["tests/test_velocity.py", "tests/test_plant.py", _MODELS_OWN],
    "fmus/models/dob.py": ["tests/test_dob.py", "tests/test_estimator.py", _MODELS_OWN],
    "fmus/models/controller.py": ["tests/test_controller.py", _MODELS_OWN],
    "fmus/models/trajectory.py": ["tests/test_trajectory.py", _MODELS_OWN],
    "fmus/models/estimator.py": ["tests/test_estimator.py", "tests/test_projection.py", _MODELS_OWN],
    "fmus/models/projection.py": ["tests/test_projection.py", "tests/test_estimator.py", _MODELS_OWN],
    "fmus/models/dekf.py": ["tests/test_rnn_dekf.py", "tests/test_estimator.py", _MODELS_OWN],
    "fmus/models/rnn.py": ["tests/test_rnn_dekf.py", "tests/test_estimator.py", _MODELS_OWN],
    "fmus/models/rnn_learner.py": ["tests/test_rnn_dekf.py", "tests/test_estimator.py", _MODELS_OWN],
    "fmus/models/instance.py": ["tests/test_dependencies.py", "tests/test_master.py", "tests/test_adapter.py",
                                _MODELS_OWN],
    "orchestrator/cosim/master.py": ["tests/test_master.py", "tests/test_dependencies.py"],
    "orchestrator/cosim/schedule.py": ["tests/test_master.py", "tests/test_dependencies.py"],
    "hardware/adapter.py": ["tests/test_adapter.py", "tests/test_vendors.py"],
}
#: tests left out of the selection, with the reason: each mutant re-runs every selected test that
#: reaches its function, so a survivor costs the sum of their times (seconds: under mutmut's stats run)
DESELECTED = {
    "tests/test_controller.py::test_drift_300_s_keeps_everything_bounded":
        "80 s: 300 s of closed loop; the short closed-loop tests reach the same code",
    "tests/test_controller.py::test_lyapunov_test_catches_each_flipped_sign":
        "26 s: checks that the Lyapunov test fails for a controller with a flipped sign (a test of the test)",
    "tests/test_controller.py::test_lyapunov_test_with_the_network_still_catches_each_flipped_sign":
        "60 s: the same test of the test with the network in the loop; the Lyapunov check itself stays",
    "tests/test_rnn_dekf.py::test_covariances_stay_symmetric_positive_definite[defaults-changes0-100000]":
        "9 s: 1e5 DEKF updates; the 1e4-update case stays",
    "tests/test_rnn_dekf.py::test_covariances_stay_symmetric_positive_definite[tiny R, Q at floor-changes1-100000]":
        "9 s: 1e5 DEKF updates; the 1e4-update case stays",
    "tests/test_estimator.py::test_learns_a_position_ripple_online": "9 s: 40 s of learning (module fixture)",
    "tests/test_estimator.py::test_aligned_inputs_avoid_learning_the_lag": "6 s: two more 40 s learning runs",
    "tests/test_plant.py::test_encoder_counter_wrap_is_undone":
        "7 s: 30000 steps of two plants; a 16-bit unwrapper test in test_mutants_models.py covers the unwrapper",
}
#: --quick: the models only, with their own tests
QUICK_TESTS = [t for t in TESTS if t.split("::")[0] not in ("tests/test_master.py", "tests/test_adapter.py",
                                                              "tests/test_vendors.py")]

#: the packages copied into mutmut's mutants/ tree (whole, so that imports resolve there)
PACKAGES = ["fmus", "orchestrator", "hardware"]
#: mutmut exit codes by status, as mutmut.stats.status_by_exit_code has them (anything else: suspicious)
STATUS_BY_EXIT_CODE = {
    1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 2: "interrupted",
    None: "not checked", 34: "skipped", 35: "suspicious", 36: "timeout", 37: "caught by type check",
    -24: "timeout", 24: "timeout", 152: "timeout", 255: "timeout", -11: "segfault", -9: "segfault",
}


def project_files(root: Path) -> list[str]:
    """The files of the repository: tracked ones and new ones not ignored (git), relative to root."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=root,
                         capture_output=True, check=True).stdout.decode()
    return sorted(f for f in out.split("\0") if f and (root / f).is_file())


def sync_tree(root: Path, work: Path, files: list[str]) -> None:
    """Make ``work`` hold exactly ``files`` of ``root`` (copies keep their mtime, unchanged
    files are left alone, so that mutmut's cache sees which sources changed)."""
    wanted = set(files)
    if work.exists():
        for p in sorted(work.rglob("*"), reverse=True):
            rel = p.relative_to(work).as_posix()
            if rel == "mutants" or rel.startswith("mutants/"):
                continue
            if p.is_file() and rel not in wanted:
                p.unlink()
            elif p.is_dir() and not any(p.iterdir()):
                p.rmdir()
    for rel in files:
        src, dst = root / rel, work / rel
        if dst.is_file() and dst.stat().st_size == src.stat().st_size and dst.read_bytes() == src.read_bytes():
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)


def toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(x) for x in items) + "]"


def mutmut_config(paths: list[str], tests: list[str], deselected: list[str], isolation: str) -> str:
    """The [tool.mutmut] section (mutmut 3.10's keys, mutmut/configuration.py)."""
    selection = list(tests)
    for node in deselected:
        selection += ["--deselect", node]
    lines = [
        "", "", "# appended by bench/mutate.py (in the copy only)", "[tool.mutmut]",
        f"source_paths = {toml_list(PACKAGES)}",
        f"only_mutate = {toml_list(paths)}",
        f"pytest_add_cli_args_test_selection = {toml_list(selection)}",
        # no xdist (a mutant's tests run in its own process; an addopts "-n" would start workers that
        # import the original code), the per-file filter (TESTS_FOR)
        f'pytest_add_cli_args = ["-p", "no:cacheprovider", "-p", "no:xdist", "-p", "{PLUGIN_MODULE}"]',
        f'also_copy = ["{PLUGIN_MODULE}.py", "{SELECTION_FILE}"]',
        # a mutant that makes a loop run forever is a timeout, after 5 x (its tests' time + 1 s); the
        # estimate is of every test reaching the function, before the filter, so it is generous
        "timeout_multiplier = 5.0",
        # the copy sits inside the repository's work tree: git would answer for the repository
        "use_git_change_detection = false",
        f'process_isolation = "{isolation}"',
    ]
    if isolation == "forkserver":
        # the fork server imports the third-party modules only; each mutant's process imports
        # our code (and the tests) afresh with the mutant active, so that code run at import
        # (class creation, module constants) and memos (Params.flat_params) see the mutant
        lines += ['forkserver_warmup = "import"', f'preload_modules_file = "{PRELOAD}"']
    return "\n".join(lines + [""])


PRELOAD = "mutate-preload.txt"
PLUGIN_MODULE = "mutate_select"
SELECTION_FILE = "mutate-selection.json"
#: the pytest plugin that applies TESTS_FOR in a mutant's process (and does nothing in mutmut's
#: clean, forced-fail and stats runs, whose MUTANT_UNDER_TEST is not a mutant's name)
PLUGIN = f"""\"\"\"Written by bench/mutate.py: a mutant's tests are those of its file (TESTS_FOR).\"\"\"
import json
import os
from pathlib import Path

_TESTS_FOR = json.loads((Path(__file__).parent / "{SELECTION_FILE}").read_text())


def pytest_collection_modifyitems(config, items):
    allowed = _TESTS_FOR.get(module_file(os.environ.get("MUTANT_UNDER_TEST", "")))
    if allowed is None:
        return
    keep = [i for i in items if i.nodeid.split("::")[0] in allowed]
    if len(keep) < len(items):
        config.hook.pytest_deselected(items=[i for i in items if i not in keep])
        items[:] = keep


def module_file(mutant):
    \"\"\"'fmus.models.plant.x\u01c1BallScrewPlant\u01c1_integrate__mutmut_3' -> 'fmus/models/plant.py'.\"\"\"
    if "__mutmut_" not in mutant:
        return ""
    parts = mutant.split(".")
    n = next((k for k, part in enumerate(parts) if part.startswith(("x_", "x\u01c1"))), len(parts))
    return "/".join(parts[:n]) + ".py"
"""
_LIST_MODULES = """
import json, sys
from pathlib import Path
import pytest
work = str(Path.cwd().resolve())
pytest.main(["-q", "--collect-only", "-p", "no:cacheprovider", *json.loads(sys.argv[1])])
ours = ("fmus", "orchestrator", "hardware", "conftest", "__main__")
for name, m in list(sys.modules.items()):
    top, file = name.split(".")[0], getattr(m, "__file__", None) or ""
    if not (top in ours or top.startswith(("test_", "mutmut")) or file.startswith(work)):
        print("MODULE", name)
"""


def write_preload(work: Path, tests: list[str]) -> None:
    """The modules the selected tests import that are not ours, for the fork server to preload."""
    files = sorted({t.split("::")[0] for t in tests})
    env = {**os.environ, "COSIM_TEST_NORMAL_EXIT": "1"}
    out = subprocess.run([sys.executable, "-c", _LIST_MODULES, json.dumps(files)], cwd=work, env=env,
                         capture_output=True, text=True, check=True).stdout
    (work / PRELOAD).write_text("".join(line[7:] + "\n" for line in out.splitlines() if line.startswith("MODULE ")))


def prepare(work: Path, paths: list[str], tests: list[str], deselected: list[str], keep: bool,
            isolation: str) -> None:
    if work.exists() and not keep:
        shutil.rmtree(work)
    files = [f for f in project_files(ROOT) if f.split("/")[0] in (*PACKAGES, "tests") or f == "pyproject.toml"]
    sync_tree(ROOT, work, files)
    pyproject = work / "pyproject.toml"
    text = pyproject.read_text()
    pyproject.write_text(text + mutmut_config(paths, tests, deselected, isolation))
    (work / f"{PLUGIN_MODULE}.py").write_text(PLUGIN)
    (work / SELECTION_FILE).write_text(json.dumps(TESTS_FOR, indent=1))
    if isolation == "forkserver":
        write_preload(work, tests)


def run_mutmut(work: Path, max_children: int, log: Path) -> tuple[int, float]:
    """``mutmut run`` in the work tree; returns its exit code and wall time (s)."""
    env = dict(os.environ)
    # tests/conftest.py otherwise ends every pytest process with os._exit(last session's status),
    # which is the forced-fail run's 1 in mutmut's process; the selected tests load no FMU
    env["COSIM_TEST_NORMAL_EXIT"] = "1"
    env.pop("PYTHONPATH", None)
    # the mutated modules are large and (with the fork server) imported by every mutant's process:
    # compile them once, into the work tree's __pycache__
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cmd = [sys.executable, "-c", "from mutmut.__main__ import cli; cli()", "run", "--max-children", str(max_children)]
    t0 = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run(cmd, cwd=work, env=env, stdout=f, stderr=subprocess.STDOUT).returncode
    return rc, time.perf_counter() - t0


def area_of(path: str) -> str:
    return next(a for a, files in AREAS.items() if path in files)


#: what pytest's collection of a test module does first: import it, after conftest.py, with tests/ on
#: sys.path (its default "prepend" import mode); an exception there is a collection error (exit 2)
_IMPORT_CHECK = """
import importlib, sys
sys.path[:0] = ['.', 'tests']
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except BaseException:
        sys.exit(2)
"""


def breaks_import(work: Path, name: str, tests: list[str]) -> bool:
    """Whether mutant ``name`` makes importing one of its test modules fail.

    mutmut runs a mutant's tests by node id; when the mutant breaks the import of a test
    module (a module-level record built with the mutant active), pytest finds "no collectors"
    for the ids, exits with 4 and mutmut files the mutant as suspicious, although every test
    of that module fails with it. One Python process imports conftest.py and the test modules
    as pytest's collection would; a pytest --collect-only per module (the former check) gave
    the same verdicts and took 13 minutes after mutmut's 28 in the first run of record."""
    env = {**os.environ, "MUTANT_UNDER_TEST": name, "COSIM_TEST_NORMAL_EXIT": "1"}
    env.pop("PYTHONPATH", None)
    modules = ["conftest"] + sorted({Path(t.split("::")[0]).stem for t in tests})
    r = subprocess.run([sys.executable, "-c", _IMPORT_CHECK, *modules], cwd=work / "mutants", env=env,
                       capture_output=True)
    return r.returncode == 2


def collect(work: Path, paths: list[str]) -> list[dict]:
    """Every mutant: name, file, status, line, and for the ones not killed the diff."""
    mutants, suspicious = [], []
    cwd = os.getcwd()
    os.chdir(work)  # mutmut's functions read the configuration and the mutants/ tree from the cwd
    try:
        from mutmut.mutation.diff_apply import get_diff_for_mutant
        from mutmut.utils.format_utils import mangled_name_from_mutant_name

        stats = json.loads((work / "mutants" / "mutmut-stats.json").read_text())
        tests_of = stats["tests_by_mangled_function_name"]
        for path in paths:
            meta = work / "mutants" / (path + ".meta")
            if not meta.exists():
                continue
            data = json.loads(meta.read_text())
            spans = data.get("source_span_by_key", {})
            for name, code in data["exit_code_by_key"].items():
                status = STATUS_BY_EXIT_CODE.get(code, "suspicious")
                tests = sorted((t for t in tests_of.get(mangled_name_from_mutant_name(name), [])
                                if t.split("::")[0] in TESTS_FOR.get(path, [t.split("::")[0]])),
                               key=lambda t: stats["duration_by_test"].get(t, 0.0))
                entry = {"name": name, "file": path, "area": area_of(path), "status": status, "exit_code": code,
                         "line": spans[name][0] if name in spans else None, "tests": len(tests)}
                if not status.startswith("killed"):
                    entry["diff"] = get_diff_for_mutant(name, path=path)
                mutants.append(entry)
                suspicious += [(entry, tests)] if status == "suspicious" else []
    finally:
        os.chdir(cwd)
    with ThreadPoolExecutor(os.cpu_count() or 2) as pool:  # one import check per suspicious mutant
        for (entry, _), broken in zip(suspicious, pool.map(lambda et: breaks_import(work, et[0]["name"], et[1]),
                                                           suspicious)):
            if broken:
                entry["status"] = "killed at import"
                del entry["diff"]
    return mutants


def score(counts: Counter) -> float | None:
    """Killed (with the timeouts and the crashes, which stop the tests) over all that were tested."""
    killed = counts["killed"] + counts["killed at import"] + counts["timeout"] + counts["segfault"]
    tested = killed + counts["survived"] + counts["suspicious"]
    return None if tested == 0 else 100.0 * killed / tested


def summarize(mutants: list[dict], key: str) -> dict[str, dict]:
    groups: dict[str, Counter] = {}
    for m in mutants:
        groups.setdefault(m[key], Counter())[m["status"]] += 1
    return {k: {"total": sum(c.values()), **dict(c), "score": score(c)} for k, c in groups.items()}


COLUMNS = ["killed", "killed at import", "survived", "timeout", "suspicious", "no tests", "segfault", "not checked"]


def table(rows: dict[str, dict], title: str) -> list[str]:
    lines = [f"| {title} | total | " + " | ".join(COLUMNS) + " | score |",
             "|---|" + "---:|" * (len(COLUMNS) + 2)]
    for name, r in rows.items():
        s = "-" if r["score"] is None else f"{r['score']:.1f} %"
        lines.append(f"| {name} | {r['total']} | " + " | ".join(str(r.get(c, 0)) for c in COLUMNS) + f" | {s} |")
    return lines


def write_report(out: Path, mutants: list[dict], info: dict) -> None:
    by_area, by_file = summarize(mutants, "area"), summarize(mutants, "file")
    overall = summarize([{**m, "all": "all"} for m in mutants], "all")
    (out / "report.json").write_text(json.dumps({**info, "areas": by_area, "files": by_file, "overall": overall,
                                                 "mutants": mutants}, indent=1))
    lines = ["# Mutation testing report (bench/mutate.py, mutmut 3)", "",
             f"- run: {info['date']}, mutmut {info['mutmut']}, wall time {info['wall_time_s'] / 60:.1f} min "
             f"({info['max_children']} children), mutmut exit code {info['mutmut_exit_code']}",
             f"- tests: {' '.join(info['tests'])}",
             f"- deselected: {' '.join(info['deselected']) or 'none'}", "",
             "Score: killed / (killed + survived + suspicious), where killed counts the timeouts, the "
             "segfaults (a mutant that crashes the test process is detected) and the mutants that break "
             "the import of their tests (mutmut's 'suspicious' ones, checked by importing their test "
             "modules with the mutant active, as pytest's collection does); 'no tests' (no selected test "
             "reaches the function, or none of the ones that do is in TESTS_FOR for its file) is left out.", ""]
    lines += table({**by_area, **overall}, "area") + [""] + table(by_file, "file") + [""]
    lines += ["## Mutants not killed", ""]
    for m in sorted((m for m in mutants if not m["status"].startswith("killed")),
                    key=lambda m: (m["file"], m["line"] or 0)):
        lines += [f"### {m['name']} ({m['status']}, {m['file']}:{m['line']})", "", "```diff",
                  m["diff"].rstrip(), "```", ""]
    (out / "report.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--paths", nargs="+", help="files to mutate (default: every file of the three areas)")
    ap.add_argument("--tests", nargs="+", help="test files/node ids to run (default: the in-process unit tests)")
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 2, help="mutants tested at once")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "mutate")
    ap.add_argument("--quick", action="store_true", help="the models only (fmus/models), with their tests")
    ap.add_argument("--isolation", choices=["forkserver", "fork"], default="forkserver",
                    help="forkserver: every mutant imports our code afresh (default); fork: faster, but code\n"
                         "run at import and memos filled before the fork never see a mutant")
    ap.add_argument("--keep", action="store_true", help="reuse the last work tree and mutmut's cached results")
    ap.add_argument("--report-only", action="store_true", help="write the report of the last run again")
    args = ap.parse_args(argv)

    everything = [f for files in AREAS.values() for f in files]
    paths = args.paths or (AREAS["fmus/models"] if args.quick else everything)
    unknown = [p for p in paths if p not in everything]
    if unknown:
        ap.error(f"not in a mutated area: {', '.join(unknown)}; choose from {', '.join(everything)}")
    tests = args.tests or (QUICK_TESTS if args.quick else TESTS)
    tests = [t for t in tests if (ROOT / t.split("::")[0]).exists()]
    deselected = [d for d in DESELECTED if d.split("::")[0] in tests]  # of the files selected
    out = args.out.resolve()
    work = out / "work"
    out.mkdir(parents=True, exist_ok=True)
    info_path = out / "run.json"
    if args.report_only:
        info = json.loads(info_path.read_text())
    else:
        prepare(work, paths, tests, deselected, args.keep, args.isolation)
        rc, wall = run_mutmut(work, args.max_children, out / "mutmut.log")
        from importlib.metadata import version

        info = {"date": time.strftime("%Y-%m-%d %H:%M"), "mutmut": version("mutmut"), "wall_time_s": wall,
                "max_children": args.max_children, "isolation": args.isolation, "mutmut_exit_code": rc,
                "paths": paths, "tests": tests,
                "deselected": deselected}
        info_path.write_text(json.dumps(info, indent=1))
    mutants = collect(work, info["paths"])
    if not mutants:
        print(f"mutmut produced no results; see {out / 'mutmut.log'}", file=sys.stderr)
        return 1
    write_report(out, mutants, info)
    for name, r in summarize(mutants, "area").items():
        print(f"{name:12s} {r['score']:.1f} %  ({r.get('survived', 0)} survived of {r['total']})"
              if r["score"] is not None else f"{name:12s} no mutant tested")
    print(f"wall time {info['wall_time_s'] / 60:.1f} min; report: {out / 'report.md'}")
    return 0 if info["mutmut_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
