"""Plant the deliberate one-line bugs of issue 16's audit and check that the tests catch them.

Each bug is applied to a scratch copy of the tracked files (``git ls-files``), then the
test files named for it run there (``python -m pytest`` from the copy, so the copy's
sources shadow the installed ones). A bug is *caught* when at least one of those tests
fails; the script prints a table, writes results/bug_audit.md and exits 1 if any bug
survives or if the unmodified copy does not pass (a broken baseline proves nothing).

    python bench/bug_audit.py            # all bugs (~4 min here)
    python bench/bug_audit.py --only pacer,anti-windup
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Bug:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]
    what: str
    marks: str = ""  # a -m expression for the tests (e.g. "not soak")


_HAND_STEPPED = "tests/test_master.py::test_recorded_rows_are_those_of_a_hand_stepped_loop"

BUGS = [
    Bug("pacer", "orchestrator/cosim/realtime.py",
        "deadline = self.wall0 + (t - self.t0) / self.rtf", "deadline = self.wall0 + (t - self.t0) * self.rtf",
        ("tests/test_pacing_and_claims.py",), "pacer deadline multiplied by the real-time factor"),
    Bug("claims", "orchestrator/study/experiment.py",
        '"passed": bool(a <= c.factor * b)', '"passed": True',
        ("tests/test_pacing_and_claims.py",), "compare's claim checks forced to pass"),
    Bug("oracle-claim", "orchestrator/study/experiment.py",
        "a, b = rows[c.mode][\"rms_error\"], min(versus)", "a, b = rows[c.mode][\"rms_error\"], max(versus)",
        ("tests/test_pacing_and_claims.py",), "a claim against several modes (the oracle floor) checked against the highest"),
    Bug("multisine", "fmus/models/trajectory.py",
        "qdd -= a * w * w * s", "qdd -= a * w * s",
        ("tests/test_trajectory.py",), "wrong multisine acceleration"),
    Bug("dekf-R", "fmus/models/dekf.py",
        "gamma = 1.0 / (a + self.r)", "gamma = 1.0 / (a + self.params.R)",
        ("tests/test_rnn_dekf.py",), "DEKF gain with the nominal R instead of the annealed one"),
    Bug("encoder-offset", "fmus/models/sensors.py",
        "return math.floor(q / self._delta + 0.5)", "return math.floor(q / self._delta)",
        ("tests/test_plant.py", "tests/test_velocity.py"), "encoder without the half-count offset"),
    Bug("anti-windup", "fmus/models/controller.py",
        "        if self.saturated:  # conditional integration: no wind-up while the command saturates\n"
        "            return\n", "",
        ("tests/test_controller.py",), "anti-windup disabled"),
    Bug("bristle-velocity", "fmus/models/plant.py",
        "z_new, z_bar = f.z_step(z, v_mid, h)", "z_new, z_bar = f.z_step(z, q_dot, h)",
        ("tests/test_plant.py",), "LuGre bristle update on the start-of-sub-step velocity"),
    Bug("bristle-sign", "fmus/models/plant.py",
        "z_new, z_bar = f.z_step(z, v_mid, h)", "z_new, z_bar = f.z_step(z, -v_mid, h)",
        ("tests/test_plant.py",), "LuGre bristle update on the wrong velocity (sign)"),
    # issue 25's blind spots: each caught by a test in the module's own test file (not only far away)
    Bug("gs-record", "orchestrator/cosim/schedule.py",
        "ready = max((avail[comp, i] + 1 for i", "ready = max((avail[comp, i] for i",
        (_HAND_STEPPED,), "Gauss-Seidel records a feedthrough output before its inputs are set"),
    Bug("jacobi-record", "orchestrator/cosim/schedule.py",
        "            phase = 0\n", "            phase = final\n",
        (_HAND_STEPPED,), "Jacobi records outputs after the exchange (new, not sampled)"),
    Bug("last-row-time", "orchestrator/cosim/master.py",
        't = clock["t"] = start_time + n * h', 't = clock["t"] = start_time + (n - 1) * h',
        (_HAND_STEPPED,), "the last recorded row stamped one step early"),
    Bug("lhs-levels", "orchestrator/study/sweep.py",
        "v[min(int(x * len(v)), len(v) - 1)]", "v[min(round(x * (len(v) - 1)), len(v) - 1)]",
        ("tests/test_sweep.py::test_a_latin_hypercube_gives_every_level_equally_often_and_every_stratum_once",),
        "a discrete factor's levels drawn unevenly (end levels half as often)"),
    Bug("short-window", "orchestrator/study/experiment.py",
        "return (min(WINDOW[0], stop_time / 2), stop_time)", "return (WINDOW[0], stop_time)",
        ("tests/test_experiment.py",), "the metrics window of a run shorter than 40 s"),
    Bug("T_s-std", "orchestrator/identify/static.py",
        "to_values[1, 0] = 1.0", "to_values[1, 0] = 0.0",
        ("tests/test_identify.py::test_the_uncertainty_of_each_parameter_matches_the_bootstrap_spread_of_the_same_fit",
         "tests/test_identify.py::test_static_fit_recovers_a_known_map_from_noisy_points"),
        "the derived T_s's uncertainty without var(T_c) and the covariance"),
    Bug("regressor-sample", "fmus/models/controller.py",
        '"alpha0_hat": -(p.gamma_0 / J) * y_2 * self.z0_hat,', '"alpha0_hat": -(p.gamma_0 / J) * y_2 * law.z0_next,',
        ("tests/test_controller.py::test_one_step_of_every_law_against_a_hand_computation",),
        "alpha0_hat's law with the regressor of the next sample"),
    Bug("lost-skipped", "hardware/adapter.py",
        "lost = 0 if lost >= 0x80000000 else lost - skipped", "lost = 0 if lost >= 0x80000000 else lost",
        ("tests/test_adapter.py::test_lost_and_skipped_samples_are_counted_as_the_device_dropped_them",),
        "samples skipped by the hold policy counted as lost too"),
    Bug("watchdog-unit", "hardware/hil.py",
        "watchdog_steps=max(1, round(watchdog / period))", "watchdog_steps=max(1, round(watchdog * 1e3 / period))",
        ("tests/test_virtual_rig.py",), "the rig's --watchdog taken as milliseconds"),
    Bug("safe-enable", "hardware/backends.py",
        "self.master.send_inputs((0, 0, command_for))", "self.master.send_inputs((0, 1, command_for))",
        ("tests/test_backends.py",), "the DCP safe command leaves the amplifier enabled"),
]


def scratch_copy(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def run_tests(copy: Path, tests: tuple[str, ...], marks: str = "") -> tuple[bool, list[str], float]:
    """(passed, failed test ids, seconds) of the tests in the copy."""
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                        "-p", "no:randomly", "-o", "addopts=", "-rf", *(["-m", marks] if marks else []), *tests],
                       cwd=copy, capture_output=True, text=True, timeout=1800)
    failed = re.findall(r"^FAILED (\S+)", r.stdout, flags=re.M)
    return r.returncode == 0, failed, time.monotonic() - t0


def audit(bugs: list[Bug], copy: Path) -> list[dict]:
    rows = []
    for bug in bugs:
        target = copy / bug.path
        original = target.read_text()
        if original.count(bug.old) != 1:
            raise SystemExit(f"bug_audit: {bug.name}: the line to change is not in {bug.path} exactly once; "
                             f"update BUGS to the current code")
        target.write_text(original.replace(bug.old, bug.new))
        try:
            passed, failed, seconds = run_tests(copy, bug.tests, bug.marks)
        finally:
            target.write_text(original)
        rows.append({"bug": bug.name, "what": bug.what, "where": bug.path, "caught": not passed,
                     "caught_by": failed, "seconds": seconds})
        print(f"{bug.name:18s} {'caught' if not passed else 'NOT CAUGHT':10s} {len(failed):3d} failing  "
              f"{seconds:6.1f} s  {', '.join(f.split('::')[-1] for f in failed[:3])}", flush=True)
    return rows


def write_report(rows: list[dict], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# Deliberate bugs and the tests that catch them", "",
             "| bug | where | caught | failing tests (first 5) |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['what']} | {r['where']} | {'yes' if r['caught'] else '**no**'} | "
                     f"{'<br>'.join(r['caught_by'][:5]) or '-'} |")
    out.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated bug names: " + ", ".join(b.name for b in BUGS))
    ap.add_argument("--out", default=str(ROOT / "results" / "bug_audit.md"))
    args = ap.parse_args(argv)
    bugs = BUGS
    if args.only:
        wanted = set(args.only.split(","))
        unknown = wanted - {b.name for b in BUGS}
        if unknown:
            print(f"bug_audit: unknown bug {', '.join(sorted(unknown))}; use "
                  f"{', '.join(b.name for b in BUGS)}", file=sys.stderr)
            return 2
        bugs = [b for b in BUGS if b.name in wanted]
    with tempfile.TemporaryDirectory(prefix="bug_audit_") as tmp:
        copy = Path(tmp)
        scratch_copy(copy)
        baseline = sorted({t for b in bugs for t in b.tests})
        ok, failed, seconds = run_tests(copy, tuple(baseline))
        print(f"{'baseline':18s} {'passes' if ok else 'FAILS':10s} {len(failed):3d} failing  {seconds:6.1f} s")
        if not ok:
            print(f"bug_audit: the unmodified tests fail ({', '.join(failed)}); fix them first", file=sys.stderr)
            return 1
        rows = audit(bugs, copy)
    write_report(rows, Path(args.out))
    print(f"report: {args.out}")
    return 0 if all(r["caught"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
