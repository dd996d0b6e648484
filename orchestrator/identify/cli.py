"""``cosim identify``: the command line's options, its checks and its entry point.

:data:`COMMAND` is what ``orchestrator.cli`` puts behind the front door
(orchestrator/frontdoor.py): :func:`add_arguments`, :func:`check` (everything before
the experiment starts: the system read in place, every value, the seed, the output
folder, the rig's URL) and :func:`main_identify`.
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from dataclasses import dataclass
from typing import Any

from orchestrator.cosim.system import overrides_from
from orchestrator.frontdoor import Command, seed

from .api import check_identify, identify
from .report import format_estimates

__all__ = ["add_arguments", "check", "main_identify", "COMMAND"]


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
    parser.add_argument("--seed", type=seed, default=0, help="seed of the bootstraps (default 0)")
    parser.add_argument("--backend", choices=["fmu", "inprocess"], default="fmu",
                        help="the plant FMU (default) or the same model in process")
    return parser


@dataclass
class _Checked:
    overrides: dict[str, Any]


def check(args: argparse.Namespace) -> _Checked:
    """Every argument, before anything starts (UsageError, exit status 2)."""
    overrides = overrides_from(args.set)
    if args.rig is not None:
        from hardware.cli import check_rig_url

        check_rig_url(args.rig, "--rig")
        check_identify(args.system, parameter_sets=args.parameter_set or [],
                       overrides={k: v for k, v in overrides.items() if not k.startswith("plant.")},
                       backend=args.backend, out=args.out, seed=args.seed, plant=_RigShape())
    else:
        check_identify(args.system, parameter_sets=args.parameter_set or [], overrides=overrides,
                       backend=args.backend, out=args.out, seed=args.seed)
    return _Checked(overrides)


class _RigShape:
    """The rig's name for the checks (its own values are checked when it opens)."""

    name = "plant"


def main_identify(args: argparse.Namespace, checked: _Checked | None = None) -> int:
    """Run the identification of ``args``; prints the estimates and where the report is.

    With ``--rig URL`` the experiments run on the rig through the hardware adapter (the
    system's plant parameter sets describe its actuator and encoder); the rig is left in
    its safe state on every way out."""
    overrides = checked.overrides if checked is not None else overrides_from(args.set)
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


COMMAND = Command("identify", "identify the LuGre friction of the plant (or a rig): the controller's nominal "
                  "model, as parameters.json and SSV sets", add_arguments, main_identify, check,
                  stopped="the previous results are untouched, or the experiment's rows so far are kept in "
                          "experiment.csv, marked interrupted in meta.json")
