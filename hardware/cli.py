"""The hardware commands of ``cosim``: ``hil``, ``rig`` and ``shadow`` (DESIGN.md section 5)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_commands"]

DEFAULT_LISTEN = "udp://127.0.0.1:8090"


def _cmd_hil(args: argparse.Namespace) -> int:
    from orchestrator.cosim.system import exit_status, overrides_from
    from orchestrator.scope.cli import scope_for

    from .adapter import format_timing
    from .hil import run_hil, write_timing

    record = args.record.split(",") if args.record else None
    with scope_for(args, "hil") as tap:
        result, info = run_hil(args.system, args.rig, component=args.component, stop_time=args.stop_time,
                               step=args.step, parameter_sets=args.parameter_set or [],
                               overrides=overrides_from(args.set), output=args.output, record=record,
                               overrun=args.overrun, priority=args.priority or None,
                               warn=lambda line: print(line, file=sys.stderr), tap=tap)
    print(f"{info['status']}: {info['steps']} steps of {info['step']:g} s on the rig at {args.rig} "
          f"in {info['wall_time_s']:.2f} s wall")
    if info.get("hardware"):
        print(format_timing(info["hardware"]))
    timing = write_timing(args.output, info)
    if args.output:
        print(f"wrote {args.output}, {Path(args.output).with_suffix('.meta.json')} and {timing}")
    if info["status"] == "interrupted":
        print(f"cosim: interrupted at t = {info['stop_reached']:.6g} s; the rig is in its safe state; "
              "results written so far are kept", file=sys.stderr)
    return exit_status(info)


def _cmd_rig(args: argparse.Namespace) -> int:
    from orchestrator.cosim.system import overrides_from

    from .backends import parse_rig_url, udp_address
    from .dcp import rig_description
    from .hil import rig_plant_params, serve_rig
    from .virtual_rig import parse_fault

    if args.describe:
        scheme, where, _ = parse_rig_url(args.listen)
        host, port = udp_address(where, args.listen) if scheme == "udp" else ("0.0.0.0", 1)
        sys.stdout.write(rig_description(host, port).to_xml().decode())
        return 0
    faults = [parse_fault(f) for f in args.fault or []]
    plant = rig_plant_params(args.system, args.parameter_set or [], overrides_from(args.set))
    return serve_rig(args.listen, plant, faults=faults, log_path=args.log, watchdog=args.watchdog, limit=args.limit,
                     seed=args.seed, once=args.once, priority=args.priority or None)


def _cmd_shadow(args: argparse.Namespace) -> int:
    from orchestrator.cosim.system import overrides_from

    from .shadow import format_shadow, shadow

    report = shadow(args.log, args.out, system=args.system, parameter_sets=args.parameter_set or [],
                    overrides=overrides_from(args.set))
    print(format_shadow(report))
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{text} must be in 0..99 (0: no real-time priority)")
    return value


def add_commands(sub, positive_float, default_system: str) -> None:
    """Add hil, rig and shadow to the cosim sub-parsers."""
    p = sub.add_parser("hil", help="run a system with a rig (real or virtual) in the plant's place")
    p.add_argument("system", help="the system file (.ssp, SSP folder or .ssd)")
    p.add_argument("--rig", required=True, metavar="URL",
                   help="udp://HOST:PORT (DCP over UDP), serial:///dev/ttyX?baud=N, RIG.dcpx, labjack://ID, "
                        "nidaqmx://DEVICE")
    p.add_argument("--component", default="plant", help="the component the rig replaces (default plant)")
    p.add_argument("--stop-time", type=positive_float, help="seconds (default: the system's DefaultExperiment)")
    p.add_argument("--step", type=positive_float, help="sample period in s (default: the rig's)")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="a parameter or start value (repeatable)")
    p.add_argument("--parameter-set", action="append", metavar="NAME", help="a named parameter set (repeatable)")
    p.add_argument("--output", metavar="HIL.csv", help="stream the recorded variables to a CSV (fmpy layout)")
    p.add_argument("--record", metavar="A,B,..", help="comma-separated comp.var to record (default: all outputs)")
    p.add_argument("--overrun", choices=["warn", "hold", "abort"], default="warn",
                   help="on a missed deadline: count it (warn), resynchronise on the newest sample (hold), "
                        "or stop in the safe state (abort)")
    p.add_argument("--priority", type=_nonnegative_int, default=50,
                   help="SCHED_FIFO priority when permitted (0: none; default 50)")
    from orchestrator.scope.cli import add_scope_options
    add_scope_options(p)
    p.set_defaults(func=_cmd_hil)

    p = sub.add_parser("rig", help="the virtual rig: the plant model behind a DCP slave, on its own clock")
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="URL",
                   help=f"udp://HOST:PORT or serial://PATH (serial://pty: a new pseudo-terminal); default "
                        f"{DEFAULT_LISTEN}")
    p.add_argument("--describe", action="store_true", help="print the rig's DCP slave description (.dcpx) and exit")
    p.add_argument("--fault", action="append", metavar="KIND[=VALUE][@TIME]",
                   help="drop=P, delay=D, stuck, wrap, silent, die; from TIME s of rig time (repeatable)")
    p.add_argument("--system", help=f"take the plant's parameter sets from this system (e.g. {default_system})")
    p.add_argument("--parameter-set", action="append", metavar="NAME", help="a plant parameter set, e.g. S2")
    p.add_argument("--set", action="append", metavar="plant.VAR=VALUE", help="a plant parameter (repeatable)")
    p.add_argument("--log", metavar="RIG.csv", help="the rig's own log: every sample and the command in force")
    p.add_argument("--watchdog", type=positive_float, default=0.05, help="0 V after this long without a command, s")
    p.add_argument("--limit", type=positive_float, default=20.0, help="hardware limit switches at +-LIMIT rad")
    p.add_argument("--seed", type=int, default=0, help="seed of the drop fault")
    p.add_argument("--once", action="store_true", help="exit when the master deregisters")
    p.add_argument("--priority", type=_nonnegative_int, default=50, help="SCHED_FIFO priority when permitted")
    p.set_defaults(func=_cmd_rig)

    p = sub.add_parser("shadow", help="replay a HIL log's commands through the plant model; model-rig residual")
    p.add_argument("log", metavar="HIL.csv", help="a cosim hil output")
    p.add_argument("--out", default="results/shadow", help="output folder (default results/shadow)")
    p.add_argument("--system", default=default_system, help=f"system with the plant (default {default_system})")
    p.add_argument("--parameter-set", action="append", metavar="NAME", help="a plant parameter set, e.g. S2")
    p.add_argument("--set", action="append", metavar="plant.VAR=VALUE", help="a plant parameter (repeatable)")
    p.set_defaults(func=_cmd_shadow)
