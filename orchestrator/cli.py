"""The ``cosim`` command line: its commands, each behind the front door (orchestrator/frontdoor.py).

Every command is a :class:`orchestrator.frontdoor.Command`: its options, a check of
everything it is given before anything starts, and the work. This module has build,
run, compare, sweep and demo-plant; hardware/cli.py has hil, rig and shadow;
orchestrator/identify/cli.py has identify.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .frontdoor import Command, build_parser as _build_parser, main as _main, positive_float, positive_int, run as _run
from .frontdoor import jobs, seed

__all__ = ["build_parser", "run", "main", "commands", "DEFAULT_SYSTEM"]

DEFAULT_SYSTEM = "systems/ballscrew.ssp"
DEFAULT_FMU_DIR = "fmus/dist"
KEPT = "what was recorded is kept, marked interrupted in its meta.json (nothing recorded: the previous output is untouched)"
UNTOUCHED = "no results written; the previous ones are untouched"


# -- build ------------------------------------------------------------------------------------------
def _add_build(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", "--fmu-dir", dest="fmu_dir", default=None, metavar="DIR",
                   help=f"where the FMUs go (default {DEFAULT_FMU_DIR}); the system file then goes there too")
    p.add_argument("--system", default=None,
                   help=f"system file to write (default {DEFAULT_SYSTEM}, or DIR/ballscrew.ssp with --out)")
    p.add_argument("--standalone", action="store_true",
                   help="FMUs a C/C++ host loads with no environment set-up (they bring this CPython and its numpy)")
    p.add_argument("--fmi-version", choices=["2", "3"], default="2", help="FMI 2.0 (default) or 3.0 co-simulation")
    p.add_argument("--force", action="store_true", help="rebuild even when up to date")


def _check_build(args) -> Any:
    from .study.systems import BuildTarget

    return BuildTarget.check(args.fmu_dir, args.system, default_dir=DEFAULT_FMU_DIR, default_system=DEFAULT_SYSTEM,
                             standalone=args.standalone, fmi_version=int(args.fmi_version))


def _cmd_build(args, target) -> int:
    fmus, ssp = target.build(force=args.force)
    for f in fmus:
        print(f"  {f}")
    print(f"  {ssp}")
    return 0


BUILD = Command("build", "build the FMUs into fmus/dist/ and the system into systems/ballscrew.ssp (or both into "
                "--out DIR)", _add_build, _cmd_build, _check_build,
                stopped="the FMUs and the system file are each whole: the new ones, or the previous ones")


# -- run --------------------------------------------------------------------------------------------
def _add_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("system", help="the system file")
    p.add_argument("--stop-time", type=positive_float, help="seconds (default: the system's DefaultExperiment)")
    p.add_argument("--step", type=positive_float, help="communication step in s (default: the system's, else 1 ms)")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="a parameter or start value (repeatable)")
    p.add_argument("--parameter-set", action="append", metavar="NAME",
                   help="apply a named parameter set of the system (repeatable), e.g. S2, R3, AB")
    p.add_argument("--set-file", action="append", metavar="[COMP=]FILE.ssv",
                   help="the values of an SSV parameter set (component: the file's stem), e.g. "
                        "results/identify/controller.ssv; --set wins over it")
    p.add_argument("--algorithm", choices=["gauss-seidel", "jacobi"], default="gauss-seidel")
    p.add_argument("--realtime", nargs="?", const=1.0, type=positive_float, metavar="RTF",
                   help="pace to a real-time factor (default 1)")
    p.add_argument("--output", metavar="OUT.csv|OUT.mat",
                   help="stream the recorded variables to a CSV (fmpy layout), or write a MATLAB .mat at the end")
    p.add_argument("--record", metavar="A,B,..", help="comma-separated comp.var to record (default: all outputs)")
    p.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu",
                   help="run the FMUs (default) or the same models in process")
    p.add_argument("--max-steps", type=positive_int, default=10**9,
                   help="refuse longer runs (default 1e9 steps, about a day)")
    from .scope.cli import add_scope_options

    add_scope_options(p)


def _check_run(args) -> Any:
    from .cosim.system import RunOptions, check_run, overrides_from, values_from_set_files

    options = RunOptions(
        stop_time=args.stop_time, step=args.step, algorithm=args.algorithm, parameter_sets=args.parameter_set or [],
        overrides={**values_from_set_files(args.set_file), **overrides_from(args.set)},
        record=args.record.split(",") if args.record else None, output=args.output, realtime=args.realtime,
        backend=args.backend, keep=False, max_steps=args.max_steps)
    check_run(args.system, options)
    from .scope.cli import check_scope_option

    check_scope_option(args)
    return options


def _cmd_run(args, options) -> int:
    from .cosim.realtime import format_report
    from .cosim.system import exit_status, run_system
    from .scope.cli import scope_for

    with scope_for(args, "run") as tap:
        result, info = run_system(args.system, options, tap=tap)
    print(f"{info['status']}: {info['steps']} steps of {info['step']:g} s in {info['wall_time_s']:.2f} s wall "
          f"({info['algorithm']}, {info['backend']})")
    if info.get("realtime"):
        print(format_report(info["realtime"]))
    if info["status"] == "interrupted":
        print(f"cosim: interrupted at t = {info['stop_reached']:.6g} s; results written so far are kept",
              file=sys.stderr)
    if info.get("files"):
        print(f"wrote {info['files']['data']} and {info['files']['meta']}")
    return exit_status(info)


RUN = Command("run", "run a system file (.ssp, SSP folder or .ssd) with the master", _add_run, _cmd_run, _check_run,
              stopped=KEPT)


# -- compare ----------------------------------------------------------------------------------------
def _add_compare(p: argparse.ArgumentParser) -> None:
    from .study.experiment import MODES, REFERENCES, SCENARIOS, STOP_TIME

    p.add_argument("--scenario", choices=[*SCENARIOS, "all"], default="all")
    p.add_argument("--reference", choices=[*REFERENCES, "all"], default="R1",
                   help="R1 (default), R2, R3, or all: every reference in one report, DIR/<reference>/ each")
    p.add_argument("--mode", default="all", metavar="MODE[,MODE...]",
                   help=f"the modes to run, comma-separated, of {', '.join(MODES)} (default all)")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="override for every run (repeatable)")
    p.add_argument("--set-file", action="append", metavar="[COMP=]FILE.ssv",
                   help="the nominal model every row but the oracle is told, e.g. results/identify/controller.ssv")
    p.add_argument("--out", default="results/compare", help="output folder (default results/compare)")
    p.add_argument("--system", default=DEFAULT_SYSTEM, help=f"system file (default {DEFAULT_SYSTEM})")
    p.add_argument("--stop-time", type=positive_float, default=STOP_TIME,
                   help=f"seconds per run (default {STOP_TIME:g})")
    p.add_argument("--jobs", type=jobs, help="parallel processes (default: one per core)")
    p.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu")


@dataclass
class _Compare:
    job: Any
    build: Any  # the build of the default system when it is missing, else None


def _check_compare(args) -> _Compare:
    from .cosim.system import overrides_from, values_from_set_files
    from .study.compare import CompareJob
    from .study.experiment import SCENARIOS

    build = None
    if args.system == DEFAULT_SYSTEM and not Path(DEFAULT_SYSTEM).exists():
        from .study.systems import BuildTarget
        build = BuildTarget.check(None, None, default_dir=DEFAULT_FMU_DIR, default_system=DEFAULT_SYSTEM)
    job = CompareJob(scenarios=list(SCENARIOS) if args.scenario == "all" else [args.scenario],
                     references=args.reference, overrides=overrides_from(args.set), out=Path(args.out),
                     system=args.system, backend=args.backend, stop_time=args.stop_time, jobs=args.jobs,
                     nominal=values_from_set_files(args.set_file), modes=args.mode)
    job.check(system=build is None)  # a system still to build is checked once built
    return _Compare(job, build)


def _cmd_compare(args, checked: _Compare) -> int:
    from .study.compare import run_compare
    from .study.report import format_table

    if checked.build is not None:
        checked.build.build()
        checked.job.check()
    results = run_compare(checked.job)
    print(format_table(results))
    print(f"\nreport: {Path(args.out) / 'report.md'}  (results: {Path(args.out) / 'results.json'})")
    return 0


COMPARE = Command("compare", "the paper's comparison: AB, ABFO, ABFORO, oracle, composite per scenario", _add_compare,
                  _cmd_compare, _check_compare, stopped=UNTOUCHED)


# -- sweep ------------------------------------------------------------------------------------------
def _add_sweep(p: argparse.ArgumentParser) -> None:
    from .study.experiment import STOP_TIME

    p.add_argument("system", nargs="?", default=None, help=f"the system file (default {DEFAULT_SYSTEM})")
    p.add_argument("--vary", action="append", metavar="COMP.VAR=LOW:HIGH|a,b,c", help="a varied parameter (repeatable)")
    p.add_argument("--mode", default=None, help="comma-separated modes (default AB,ABFO,ABFORO)")
    p.add_argument("--reference", default=None, help="comma-separated references (default R1)")
    p.add_argument("--design", choices=["lhs", "mc", "grid"], default=None,
                   help="Latin hypercube (default), Monte Carlo, or a grid")
    p.add_argument("--samples", type=positive_int, default=None, help="samples (lhs, mc; default 20)")
    p.add_argument("--levels", type=positive_int, default=None, help="grid points per range (default 3)")
    p.add_argument("--seed", type=seed, default=None, help="seed of the design (default 0)")
    p.add_argument("--stop-time", type=positive_float, default=None, help=f"seconds per run (default {STOP_TIME:g})")
    p.add_argument("--study", metavar="STUDY.toml",
                   help="the study in a file (the same keys); options given on the command line win over it")
    p.add_argument("--out", default="results/sweep", help="output folder (default results/sweep)")
    p.add_argument("--executor", default="local", help="local (default) or dask://HOST:PORT")
    p.add_argument("--jobs", type=jobs, help="local processes at once (default: one per core)")
    p.add_argument("--backend", choices=["fmu", "inprocess"], default=None)


def _check_sweep(args) -> Any:
    from .cosim.executors import parse_executor
    from .cosim.outputs import check_writable_folder
    from .study.sweep import study_from_args

    study = study_from_args(args, DEFAULT_SYSTEM)
    study.check_runs()
    check_writable_folder(Path(args.out))
    return study, parse_executor(args.executor, args.jobs)


def _cmd_sweep(args, checked) -> int:
    from .study.sweep import sweep

    study, executor = checked
    summary = sweep(study, args.out, executor=executor)
    print(f"{summary['runs']} runs: {summary['completed']} completed, {summary['failed']} failed"
          + (f", {summary['interrupted']} interrupted" if summary.get("interrupted") else ""))
    for k, v in summary["table"].items():
        print(f"  {k:12s} median RMS error {v['median']:.3e} rad (p10 {v['p10']:.3e}, p90 {v['p90']:.3e})")
    print(f"results: {Path(args.out) / 'runs.csv'}  report: {Path(args.out) / 'report.md'}")
    return 1 if summary["failed"] else 0


SWEEP = Command("sweep", "a Monte Carlo or grid study: the comparison over plant variations, locally or on a Dask "
                "cluster", _add_sweep, _cmd_sweep, _check_sweep,
                stopped="every finished run is in runs.csv (the same command resumes)")


# -- demo-plant -------------------------------------------------------------------------------------
def _add_demo(p: argparse.ArgumentParser) -> None:
    from .study.demo import MAX_STOP_TIME

    p.add_argument("--out", default="results/plant", help="output folder (default: results/plant)")
    p.add_argument("--stop-time", type=positive_float, default=10.0,
                   help=f"seconds to simulate (default 10, at most {MAX_STOP_TIME:g})")


def _check_demo(args) -> None:
    from .cosim.outputs import check_writable_folder
    from .study.demo import MAX_STOP_TIME, check_span

    check_span(args.stop_time, MAX_STOP_TIME)
    check_writable_folder(Path(args.out))


def _cmd_demo(args, checked) -> int:
    from .study.demo import run_plant_demo

    run_plant_demo(args.out, stop_time=args.stop_time)
    return 0


DEMO = Command("demo-plant", "simulate the plant under a torque profile, print a summary, write a plot", _add_demo,
               _cmd_demo, _check_demo, stopped=UNTOUCHED)


# -- the parser -------------------------------------------------------------------------------------
def commands() -> list[Command]:
    from hardware.cli import COMMANDS as HARDWARE

    from .identify.cli import COMMAND as IDENTIFY
    from .scope.cli import COMMAND as SCOPE

    return [BUILD, RUN, COMPARE, SWEEP, *HARDWARE, IDENTIFY, DEMO, SCOPE]


def build_parser() -> argparse.ArgumentParser:
    return _build_parser(commands(), "cosim", "Ball-screw friction control as FMI co-simulation: build FMUs, run "
                         "systems, reproduce the paper's comparison, swap in a rig.")


def run(argv: list[str] | None = None) -> int:
    """Parse, check and run one command; returns the exit status (2 for bad input)."""
    return _run(build_parser(), argv)


def main(argv: list[str] | None = None) -> None:
    _main(build_parser, argv)
