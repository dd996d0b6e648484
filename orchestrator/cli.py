"""The ``cosim`` command line."""
from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from .cosim import signals

EXIT_USAGE = 2
EXIT_FAILURE = 1


def _cmd_demo_plant(args: argparse.Namespace) -> int:
    from .study.demo import run_plant_demo

    run_plant_demo(args.out, stop_time=args.stop_time)
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from fmus.build import build_all

    from .study.systems import build_system

    fmus = build_all(args.fmu_dir, force=args.force, standalone=getattr(args, "standalone", False),
                     fmi_version=int(getattr(args, "fmi_version", 2)))
    for f in fmus:
        print(f"  {f}")
    ssp = build_system(args.fmu_dir, args.system)
    print(f"  {ssp}")
    return 0




def _cmd_run(args: argparse.Namespace) -> int:
    from .cosim.realtime import format_report
    from .cosim.system import exit_status, overrides_from, run_system, values_from_set_files

    record = args.record.split(",") if args.record else None
    result, info = run_system(
        args.system, stop_time=args.stop_time, step=args.step, algorithm=args.algorithm,
        parameter_sets=args.parameter_set or [],
        overrides={**values_from_set_files(args.set_file), **overrides_from(args.set)}, record=record,
        output=args.output, realtime=args.realtime, backend=args.backend, keep=False, max_steps=args.max_steps,
    )
    print(f"{info['status']}: {info['steps']} steps of {info['step']:g} s in {info['wall_time_s']:.2f} s wall "
          f"({info['algorithm']}, {info['backend']})")
    if info.get("realtime"):
        print(format_report(info["realtime"]))
    if info["status"] == "interrupted":
        print(f"cosim: interrupted at t = {info['stop_reached']:.6g} s; results written so far are kept",
              file=sys.stderr)
    if args.output:
        print(f"wrote {args.output} and {Path(args.output).with_suffix('.meta.json')}")
    return exit_status(info)


def _cmd_compare(args: argparse.Namespace) -> int:
    from .cosim.system import overrides_from, values_from_set_files
    from .study.compare import compare
    from .study.experiment import SCENARIOS
    from .study.report import format_table

    scenarios = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    if args.system == DEFAULT_SYSTEM and not Path(DEFAULT_SYSTEM).exists():
        _cmd_build(argparse.Namespace(fmu_dir="fmus/dist", force=False, system=DEFAULT_SYSTEM))
    try:
        results = compare(scenarios, args.reference, overrides_from(args.set), args.out, args.system,
                          backend=args.backend, stop_time=args.stop_time, jobs=args.jobs,
                          nominal=values_from_set_files(args.set_file), modes=args.mode)
    except (KeyboardInterrupt, signals.Stopped) as exc:
        print("cosim: compare interrupted; no results written", file=sys.stderr)
        return getattr(exc, "exit_status", 130)
    print(format_table(results))
    print(f"\nreport: {Path(args.out) / 'report.md'}  (results: {Path(args.out) / 'results.json'})")
    return 0


DEFAULT_SYSTEM = "systems/ballscrew.ssp"


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text} must be a positive finite number")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad usage in one line (and exit status 2)."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be at least 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    from hardware.cli import add_commands

    parser = _Parser(
        prog="cosim",
        description="Ball-screw friction control as FMI co-simulation: build FMUs, run systems, "
        "reproduce the paper's comparison, swap in a rig.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_build(sub)
    _add_run(sub)
    _add_compare(sub)
    _add_sweep(sub)
    add_commands(sub, _positive_float, DEFAULT_SYSTEM)
    from .identify.cli import add_arguments, main_identify

    p = sub.add_parser("identify", help="identify the LuGre friction of the plant (or a rig): the controller's "
                                        "nominal model, as parameters.json and SSV sets")
    add_arguments(p)
    p.set_defaults(func=main_identify)
    p = sub.add_parser("demo-plant", help="simulate the plant under a torque profile, print a summary, write a plot")
    p.add_argument("--out", default="results/plant", help="output folder (default: results/plant)")
    p.add_argument("--stop-time", type=_positive_float, default=10.0, help="seconds to simulate (default 10)")
    p.set_defaults(func=_cmd_demo_plant)
    return parser


def _add_build(sub) -> None:
    p = sub.add_parser("build", help="build the FMUs into fmus/dist/ and the system into systems/ballscrew.ssp")
    p.add_argument("--out", "--fmu-dir", dest="fmu_dir", default="fmus/dist", metavar="DIR",
                   help="where the FMUs go (default fmus/dist)")
    p.add_argument("--system", default=DEFAULT_SYSTEM, help=f"system file to write (default {DEFAULT_SYSTEM})")
    p.add_argument("--standalone", action="store_true",
                   help="FMUs a C/C++ host loads with no environment set-up (they bring this CPython and its numpy)")
    p.add_argument("--fmi-version", choices=["2", "3"], default="2", help="FMI 2.0 (default) or 3.0 co-simulation")
    p.add_argument("--force", action="store_true", help="rebuild even when up to date")
    p.set_defaults(func=_cmd_build)


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run a system file (.ssp, SSP folder or .ssd) with the master")
    p.add_argument("system", help="the system file")
    p.add_argument("--stop-time", type=_positive_float, help="seconds (default: the system's DefaultExperiment)")
    p.add_argument("--step", type=_positive_float, help="communication step in s (default: the system's, else 1 ms)")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="a parameter or start value (repeatable)")
    p.add_argument("--parameter-set", action="append", metavar="NAME",
                   help="apply a named parameter set of the system (repeatable), e.g. S2, R3, AB")
    p.add_argument("--set-file", action="append", metavar="[COMP=]FILE.ssv",
                   help="the values of an SSV parameter set (component: the file's stem), e.g. "
                        "results/identify/controller.ssv; --set wins over it")
    p.add_argument("--algorithm", choices=["gauss-seidel", "jacobi"], default="gauss-seidel")
    p.add_argument("--realtime", nargs="?", const=1.0, type=_positive_float, metavar="RTF",
                   help="pace to a real-time factor (default 1)")
    p.add_argument("--output", metavar="OUT.csv|OUT.mat",
                   help="stream the recorded variables to a CSV (fmpy layout), or write a MATLAB .mat at the end")
    p.add_argument("--record", metavar="A,B,..", help="comma-separated comp.var to record (default: all outputs)")
    p.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu",
                   help="run the FMUs (default) or the same models in process")
    p.add_argument("--max-steps", type=_positive_int, default=10**9,
                   help="refuse longer runs (default 1e9 steps, about a day)")
    p.set_defaults(func=_cmd_run)


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="a Monte Carlo or grid study: the comparison over plant variations, "
                                     "locally or on a Dask cluster")
    p.add_argument("system", nargs="?", default=DEFAULT_SYSTEM, help=f"the system file (default {DEFAULT_SYSTEM})")
    p.add_argument("--vary", action="append", metavar="COMP.VAR=LOW:HIGH|a,b,c", help="a varied parameter (repeatable)")
    p.add_argument("--mode", default="AB,ABFO,ABFORO", help="comma-separated modes (default AB,ABFO,ABFORO)")
    p.add_argument("--reference", default="R1", help="comma-separated references (default R1)")
    p.add_argument("--design", choices=["lhs", "mc", "grid"], default="lhs",
                   help="Latin hypercube (default), Monte Carlo, or a grid")
    p.add_argument("--samples", type=_positive_int, default=20, help="samples (lhs, mc; default 20)")
    p.add_argument("--levels", type=_positive_int, default=3, help="grid points per range (default 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the design (default 0)")
    p.add_argument("--stop-time", type=_positive_float, default=40.0, help="seconds per run (default 40)")
    p.add_argument("--study", metavar="STUDY.toml", help="the study in a file (the same keys)")
    p.add_argument("--out", default="results/sweep", help="output folder (default results/sweep)")
    p.add_argument("--executor", default="local", help="local (default) or dask://HOST:PORT")
    p.add_argument("--jobs", type=_positive_int, help="local processes at once (default: one per core)")
    p.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .study.sweep import study_from_args, sweep

    summary = sweep(study_from_args(args), args.out, executor=args.executor, jobs=args.jobs)
    print(f"{summary['runs']} runs: {summary['completed']} completed, {summary['failed']} failed")
    for k, v in summary["table"].items():
        print(f"  {k:12s} median RMS error {v['median']:.3e} rad (p10 {v['p10']:.3e}, p90 {v['p90']:.3e})")
    print(f"results: {Path(args.out) / 'runs.csv'}  report: {Path(args.out) / 'report.md'}")
    return 1 if summary["failed"] else 0


def _add_compare(sub) -> None:
    from .study.experiment import MODES, REFERENCES, SCENARIOS

    p = sub.add_parser("compare", help="the paper's comparison: AB, ABFO, ABFORO, oracle, composite per scenario")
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
    p.add_argument("--stop-time", type=_positive_float, default=40.0, help="seconds per run (default 40)")
    p.add_argument("--jobs", type=_positive_int, help="parallel processes (default: one per core)")
    p.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu")
    p.set_defaults(func=_cmd_compare)


def run(argv: list[str] | None = None) -> int:
    """Parse and run one command; returns the exit status (2 for bad input)."""
    logging.basicConfig(format="cosim: %(levelname)s: %(message)s", level=logging.WARNING, stream=sys.stderr)
    logging.addLevelName(logging.WARNING, "warning")
    logging.addLevelName(logging.ERROR, "error")
    try:
        return _dispatch(argv)
    except signals.Stopped as exc:
        print(f"cosim: {exc}; what was recorded is kept, extracted files removed", file=sys.stderr)
        return exc.exit_status


def _one_line(exc: BaseException) -> str:
    """The error's text on one line (a library's message can carry newlines)."""
    return " ".join(str(exc).split())


def _dispatch(argv) -> int:
    from fmus.models.errors import ModelError

    from .cosim.errors import CosimError, UsageError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one line
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except (UsageError, ModelError) as exc:
        print(f"cosim: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except CosimError as exc:
        where = f"at t = {exc.time:.6g} s: " if exc.time is not None else ""
        print(f"cosim: failed: {where}{_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as exc:  # noqa: BLE001 - the build's own error type, imported lazily
        if type(exc).__name__ != "BuildError":
            raise
        print(f"cosim: build failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("cosim: interrupted; results written so far are kept", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> None:
    signals.install()  # first: from here on SIGINT/SIGTERM stop at the next safe point (cosim/signals.py)
    status = run(argv)
    # pythonfmu's shared library can abort the interpreter during its own clean-up at
    # exit (a use-after-free in its finalization; DESIGN.md section 8). Everything the
    # command writes is flushed and closed by now, so leave without running the
    # interpreter's finalization: the exit status is then the command's, every time.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
