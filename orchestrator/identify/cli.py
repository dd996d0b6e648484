"""``cosim identify``: the command line's options and its entry point.

The lead wires them into ``orchestrator.cli`` as

    p = sub.add_parser("identify", help="identify the friction: nominal model for the controller")
    add_arguments(p)
    p.set_defaults(func=main_identify)

``main_identify`` raises :class:`orchestrator.cosim.errors.UsageError` for bad input
(the command line prints its one line and exits with status 2).
"""
from __future__ import annotations

import argparse
import contextlib
import sys

from orchestrator.cosim.system import overrides_from

from .api import identify
from .report import format_estimates

__all__ = ["add_arguments", "main_identify"]


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add identify's options to a (sub-)parser."""
    parser.add_argument("system", help="the system file (.ssp, SSP folder or .ssd); its component 'plant' is used")
    parser.add_argument("--parameter-set", action="append", metavar="NAME",
                        help="apply a named parameter set of the system (repeatable), e.g. S2")
    parser.add_argument("--set", action="append", metavar="COMP.VAR=VALUE",
                        help="a start value (repeatable): plant.* for the plant, experiment.* for the experiment "
                             "(q_limit, v_limit, u_max, t_budget, v_min, v_max, n_speeds, J, ...)")
    parser.add_argument("--rig", metavar="URL", default=None,
                        help="identify a real rig through the hardware-in-the-loop adapter (udp://host:port)")
    parser.add_argument("--out", metavar="DIR", default="results/identify",
                        help="output folder (default results/identify)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstraps (default 0)")
    parser.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu",
                        help="the plant FMU (default) or the same model in process")
    return parser


def main_identify(args: argparse.Namespace) -> int:
    """Run the identification of ``args``; prints the estimates and where the report is.

    With ``--rig URL`` the experiments run on the rig through the hardware adapter (the
    system's plant parameter sets describe its actuator and encoder); the rig is left in
    its safe state on every way out."""
    overrides = overrides_from(args.set)
    rig, realtime = None, contextlib.nullcontext()
    if args.rig is not None:
        from hardware.adapter import RigComponent
        from hardware.backends import open_backend
        from hardware.realtime import RealTime

        backend = open_backend(args.rig)
        rig = RigComponent("plant", backend, backend.period)
        realtime = RealTime()  # as cosim hil: a host at normal priority falls behind the rig's clock under load
    try:
        with realtime:
            result = identify(args.system, parameter_sets=args.parameter_set or [], overrides=overrides,
                              backend=args.backend, out=args.out, seed=args.seed, plant=rig)
    finally:
        if rig is not None:
            rig.close()
    print(format_estimates(result))
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"\nreport: {result.files['report']}  (parameters: {result.files['parameters']}, "
          f"controller set: {result.files['controller']})")
    return 0
