"""The exit soak: a plain C host (tests/fmi_host.c) that frees, unloads and returns from
main, run many times against our library and pythonfmu's, FMI 2.0 and 3.0.

    python bench/soak_native.py [--runs 100] [--theirs-runs 20]   (--theirs-runs 0: ours only)

Per configuration (1, 2 or 3 FMUs, instances freed, with or without dlclose, leaving by
return from main; and 3 FMUs leaving by exit()) it counts the runs that did not exit 0,
and then runs the load-instantiate-free-unload cycle 20 times in one process. The suite runs each of our
configurations twice (tests/test_native.py; COSIM_NATIVE_RUNS=100 for the full count).
pythonfmu's library needs libpython preloaded and numpy on PYTHONPATH in a C host; ours
is told the Python to run (COSIM_FMU_PYTHON). Exit status 1 when any run with our
library did not exit 0 (CI runs `--runs 100 --theirs-runs 0` once, .ci/run).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

FMUS = ["BallScrewPlant", "BacksteppingController", "Trajectory"]


def build(folder: Path, version: int, theirs: bool) -> dict[str, Path]:
    env = dict(os.environ, CC="/nonexistent/cc") if theirs else dict(os.environ)
    code = ("import sys; from fmus.build import build_all; "
            f"[print(p) for p in build_all(sys.argv[1], force=True, identifiers={FMUS!r}, fmi_version={version})]")
    run = subprocess.run([sys.executable, "-c", code, str(folder)], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=900)
    if run.returncode != 0:
        raise RuntimeError(run.stderr)
    out = {}
    for line in run.stdout.split():
        fmu = Path(line)
        out[fmu.stem] = folder / "unzipped" / fmu.stem
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(out[fmu.stem])
    return out


def environment(theirs: bool) -> dict[str, str]:
    import numpy

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD", "VIRTUAL_ENV")}
    env["COSIM_FMU_PYTHON"] = sys.executable
    if theirs:
        env["LD_PRELOAD"] = str(Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY"))
        env["PYTHONPATH"] = str(Path(numpy.__file__).resolve().parent.parent)
    return env


def soak(host: Path, version: int, folders: dict[str, Path], theirs: bool, runs: int) -> dict:
    env = environment(theirs)
    table = {}
    configurations = [(n, flags) for n in (1, 2, 3) for flags in ([], ["--dlclose"])] + [(3, ["--exit"])]
    for n, flags in configurations:
        args = [str(host), str(version), "run", *flags, *(str(folders[k]) for k in FMUS[:n])]
        codes: dict[int, int] = {}
        for _ in range(runs):
            code = subprocess.run(args, env=env, capture_output=True, timeout=300).returncode
            codes[code] = codes.get(code, 0) + 1
        how = " ".join(f.lstrip("-") for f in flags) or "kept, return"
        table[f"{n} FMU(s), {how}"] = {"not 0": runs - codes.get(0, 0), "exit codes": codes}
        print(f"  FMI {version} {'pythonfmu' if theirs else 'ours'}, {n} FMU(s), {how}: {runs - codes.get(0, 0)} of "
              f"{runs} runs did not exit 0 {codes}", flush=True)
    reload = subprocess.run([str(host), str(version), "reload", "20", str(folders["BallScrewPlant"])], env=env,
                            capture_output=True, text=True, timeout=600)
    table["20 load/free/unload cycles in one process"] = {"exit code": reload.returncode}
    return table


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100, help="runs of each configuration with our library")
    ap.add_argument("--theirs-runs", type=int, default=20, help="the same with pythonfmu's library")
    args = ap.parse_args(argv)
    cc = shutil.which("cc") or shutil.which("gcc")
    results = {"runs": args.runs, "theirs_runs": args.theirs_runs, "load_average_before": os.getloadavg()}
    with tempfile.TemporaryDirectory() as d:
        host = Path(d) / "fmi_host"
        subprocess.run([cc, "-O1", "-o", str(host), str(ROOT / "tests" / "fmi_host.c"), "-ldl"], check=True)
        for version in (2, 3):
            for theirs in (False, True) if args.theirs_runs else (False,):
                name = f"{'pythonfmu' if theirs else 'ours'} FMI {version}"
                folders = build(Path(d) / name.replace(" ", "_"), version, theirs)
                results[name] = soak(host, version, folders, theirs, args.theirs_runs if theirs else args.runs)
                print(name, json.dumps(results[name], indent=1))
                sys.stdout.flush()
    results["load_average_after"] = os.getloadavg()
    print(json.dumps({k: results[k] for k in ("load_average_before", "load_average_after")}))
    # ours must never fail (pythonfmu's library is measured, not judged: it aborts hosts)
    failed = [f"{name}: {config}" for name in ("ours FMI 2", "ours FMI 3") for config, row in results[name].items()
              if row.get("not 0", 0) or row.get("exit code", 0)]
    print(f"soak: {'every run of our library exited 0' if not failed else 'FAILED: ' + '; '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
