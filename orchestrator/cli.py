"""The ``cosim`` command line."""
from __future__ import annotations

import argparse
import os
import sys

from .errors import CosimError, UsageError
from fmus.models.errors import ModelError

EXIT_USAGE = 2
EXIT_FAILURE = 1


def _cmd_demo_plant(args: argparse.Namespace) -> int:
    from .demo import run_plant_demo

    run_plant_demo(args.out, stop_time=args.stop_time)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cosim",
        description="Ball-screw friction control as FMI co-simulation: build FMUs, run systems, "
        "reproduce the paper's comparison.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("demo-plant", help="simulate the plant under a torque profile, print a summary, write a plot")
    p.add_argument("--out", default="results/plant", help="output folder (default: results/plant)")
    p.add_argument("--stop-time", type=float, default=10.0, help="seconds to simulate (default 10)")
    p.set_defaults(func=_cmd_demo_plant)
    return parser


def run(argv: list[str] | None = None) -> int:
    """Parse and run one command; returns the exit status (2 for bad input)."""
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
        print(f"cosim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CosimError as exc:
        print(f"cosim: failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("cosim: interrupted; results written so far are kept", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> None:
    status = run(argv)
    # pythonfmu's shared library can abort the interpreter during its own clean-up at
    # exit (a use-after-free in its finalization; DESIGN.md section 8). Everything the
    # command writes is flushed and closed by now, so leave without running the
    # interpreter's finalization: the exit status is then the command's, every time.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
