"""The hardware commands of ``cosim``: ``hil``, ``rig`` and ``shadow``, behind the front door.

Each is an :class:`orchestrator.frontdoor.Command` whose check looks at everything
before anything starts: the rig's URL (parsed by :func:`hardware.backends.parse_rig_url`,
its host resolved, its description file or serial device there), the system read in
place with every value (the rig in the plant's place), the outputs.
"""
from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from orchestrator.cosim.errors import UsageError
from orchestrator.frontdoor import Command, positive_float, seed

__all__ = ["COMMANDS", "check_rig_url"]

DEFAULT_LISTEN = "udp://127.0.0.1:8090"
DEFAULT_SYSTEM = "systems/ballscrew.ssp"
RESOLVE_TIMEOUT_S = 5.0


def check_rig_url(url: str, what: str = "--rig") -> tuple[str, str, dict]:
    """A rig URL that can be used (:func:`hardware.backends.check_rig_url`: the kind, the
    host resolved to an IPv4 address, the description read and checked, the serial device
    present and its baud), within RESOLVE_TIMEOUT_S (a name server can be slow); returns
    (scheme, where, query)."""
    from .backends import check_rig_url as check, parse_rig_url

    found: dict = {}

    def look() -> None:
        try:
            check(url)
        except UsageError as exc:
            found["error"] = exc

    t = threading.Thread(target=look, daemon=True)
    t.start()
    t.join(RESOLVE_TIMEOUT_S)
    if t.is_alive():
        raise UsageError(f"{what} {url}: the host did not resolve within {RESOLVE_TIMEOUT_S:g} s; check the name "
                         "or give the address")
    if "error" in found:
        raise found["error"]
    return parse_rig_url(url)


def _rig_shape(name: str):
    """The rig as the master sees it, without a rig (for the checks)."""
    from orchestrator.cosim.components import ModelComponent

    from .adapter import BallScrewRig

    return ModelComponent(name, BallScrewRig)


def _rig_period(url: str) -> float:
    """The rig's sample period as its backend states it (nothing is opened)."""
    from .backends import open_backend

    return open_backend(url).period


# -- hil ---------------------------------------------------------------------------------------------
def _add_hil(p: argparse.ArgumentParser) -> None:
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
    p.add_argument("--priority", type=_priority, default=50,
                   help="SCHED_FIFO priority when permitted (0: none; default 50)")
    from orchestrator.scope.cli import add_scope_options

    add_scope_options(p)


def _check_hil(args) -> dict:
    from orchestrator.cosim.system import RunOptions, check_run, overrides_from

    from .adapter import OVERRUN_POLICIES

    check_rig_url(args.rig)
    step = args.step if args.step is not None else _rig_period(args.rig)
    overrides = overrides_from(args.set)
    check_run(args.system, RunOptions(
        stop_time=args.stop_time, step=step, parameter_sets=args.parameter_set or [], record=_record(args),
        overrides={f"{args.component}.overrun": OVERRUN_POLICIES[args.overrun], **overrides}, output=args.output,
        replace={args.component: _rig_shape}))
    from orchestrator.scope.cli import check_scope_option

    check_scope_option(args)
    return overrides


def _record(args):
    return args.record.split(",") if args.record else None


def _cmd_hil(args: argparse.Namespace, overrides: dict) -> int:
    from orchestrator.cosim.system import exit_status
    from orchestrator.scope.cli import scope_for

    from .hil import run_hil

    with scope_for(args, "hil") as tap:
        result, info = run_hil(args.system, args.rig, component=args.component, stop_time=args.stop_time,
                               step=args.step, parameter_sets=args.parameter_set or [], overrides=overrides,
                               output=args.output, record=_record(args), overrun=args.overrun,
                               priority=args.priority or None, warn=lambda line: print(line, file=sys.stderr), tap=tap)
    print(f"{info['status']}: {info['steps']} steps of {info['step']:g} s on the rig at {args.rig} "
          f"in {info['wall_time_s']:.2f} s wall")
    files = info.get("files")
    if files:
        print(f"wrote {', '.join(files.values())}")
    if info["status"] == "interrupted":
        print(f"cosim: interrupted at t = {info['stop_reached']:.6g} s; the rig is in its safe state; "
              "results written so far are kept", file=sys.stderr)
    return exit_status(info)


# -- rig ----------------------------------------------------------------------------------------------
def _add_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="URL",
                   help=f"udp://HOST:PORT (PORT 0: a free one, printed) or serial://PATH (serial://pty: a new "
                        f"pseudo-terminal); default {DEFAULT_LISTEN}")
    p.add_argument("--describe", action="store_true", help="print the rig's DCP slave description (.dcpx) and exit")
    p.add_argument("--fault", action="append", metavar="KIND[=VALUE][@TIME]",
                   help="drop=P, delay=D, lag=D, stuck, wrap, silent, die; from TIME s of rig time (repeatable)")
    p.add_argument("--system", help=f"take the plant's parameter sets from this system (e.g. {DEFAULT_SYSTEM})")
    p.add_argument("--parameter-set", action="append", metavar="NAME", help="a plant parameter set, e.g. S2")
    p.add_argument("--set", action="append", metavar="plant.VAR=VALUE", help="a plant parameter (repeatable)")
    p.add_argument("--log", metavar="RIG.csv", help="the rig's own log: every sample and the command in force")
    p.add_argument("--capture", metavar="WIRE.txt", help="every PDU received and sent, one line each (time, "
                   "direction, bytes)")
    p.add_argument("--watchdog", type=positive_float, default=0.05, help="0 V after this long without a command, s")
    p.add_argument("--limit", type=positive_float, default=20.0, help="hardware limit switches at +-LIMIT rad")
    p.add_argument("--seed", type=seed, default=0, help="seed of the drop fault")
    p.add_argument("--once", action="store_true", help="exit when the master deregisters")
    p.add_argument("--priority", type=_priority, default=50, help="SCHED_FIFO priority when permitted")


def _check_rig(args) -> dict:
    from orchestrator.cosim.outputs import check_writable
    from orchestrator.cosim.system import overrides_from

    from .backends import parse_rig_url, udp_address
    from .hil import rig_plant_params
    from .virtual_rig import parse_fault

    scheme, where, query = parse_rig_url(args.listen)
    if scheme == "udp":
        udp_address(where, args.listen, any_port=True)
    elif scheme != "serial":
        raise UsageError(f"--listen {args.listen!r}: the virtual rig listens on udp://HOST:PORT or serial://PATH "
                         "(serial://pty makes a pseudo-terminal)")
    elif not str(query.get("baud", "115200")).isdigit():
        raise UsageError(f"--listen {args.listen}: baud={query['baud']!r} is not a whole number of bit/s")
    faults = [parse_fault(f) for f in args.fault or []]
    if args.log:
        check_writable(Path(args.log), "--log")
    overrides = overrides_from(args.set)
    plant = rig_plant_params(args.system, args.parameter_set or [], overrides)
    return {"faults": faults, "plant": plant}


def _cmd_rig(args: argparse.Namespace, checked: dict) -> int:
    import contextlib

    from orchestrator.cosim.outputs import OutputLock

    from .backends import parse_rig_url, udp_address
    from .hil import serve_rig
    from .rig import rig_description

    if args.describe:
        scheme, where, _ = parse_rig_url(args.listen)
        host, port = udp_address(where, args.listen, any_port=True) if scheme == "udp" else ("0.0.0.0", 1)
        sys.stdout.write(rig_description(host, port).to_xml().decode())
        return 0
    with OutputLock(Path(args.log), "--log") if args.log else contextlib.nullcontext():
        return serve_rig(args.listen, checked["plant"], faults=checked["faults"], log_path=args.log,
                         watchdog=args.watchdog, limit=args.limit, seed=args.seed, once=args.once,
                         priority=args.priority or None, capture=args.capture)


# -- shadow -------------------------------------------------------------------------------------------
def _add_shadow(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="HIL.csv", help="a cosim hil output")
    p.add_argument("--out", default="results/shadow", help="output folder (default results/shadow)")
    p.add_argument("--system", default=DEFAULT_SYSTEM, help=f"system with the plant (default {DEFAULT_SYSTEM})")
    p.add_argument("--parameter-set", action="append", metavar="NAME", help="a plant parameter set, e.g. S2")
    p.add_argument("--set", action="append", metavar="plant.VAR=VALUE", help="a plant parameter (repeatable)")


def _check_shadow(args) -> dict:
    from orchestrator.cosim.inputs import check_input_file
    from orchestrator.cosim.outputs import check_writable_folder
    from orchestrator.cosim.system import RunOptions, check_run, overrides_from

    check_input_file(Path(args.log), "the HIL log", "table")
    check_writable_folder(Path(args.out), "--out")
    overrides = overrides_from(args.set)
    plan = check_run(args.system, RunOptions(parameter_sets=args.parameter_set or [], overrides=overrides))
    if "plant" not in {c.name for c in plan.system.components}:
        raise UsageError(f"{args.system} has no component 'plant' to shadow the rig with")
    return overrides


def _cmd_shadow(args: argparse.Namespace, overrides: dict) -> int:
    from orchestrator.cosim.errors import OutputError
    from orchestrator.cosim.outputs import OutputFolder

    from .shadow import format_shadow, shadow

    with OutputFolder(Path(args.out), "--out") as outset:
        try:
            report = shadow(args.log, outset.staging, system=args.system, parameter_sets=args.parameter_set or [],
                            overrides=overrides)
        except OSError as exc:
            raise OutputError(f"cannot write {args.out}: {exc.strerror or exc}; the previous report there is "
                              "untouched") from None
        outset.publish("completed", command="shadow", log=str(args.log), system=str(args.system))
    print(format_shadow(report))
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{text} must be in 0..99 (0: no real-time priority)")
    return value


KEPT = ("the rig is in its safe state; what was recorded is kept, marked interrupted in its meta.json (nothing "
        "recorded: the previous output is untouched)")
COMMANDS = [
    Command("hil", "run a system with a rig (real or virtual) in the plant's place", _add_hil, _cmd_hil, _check_hil,
            stopped=KEPT),
    Command("rig", "the virtual rig: the plant model behind a DCP slave, on its own clock", _add_rig, _cmd_rig,
            _check_rig, stopped="the rig is in its safe state"),
    Command("shadow", "replay a HIL log's commands through the plant model; model-rig residual", _add_shadow,
            _cmd_shadow, _check_shadow, stopped="no report written; the previous one is untouched"),
]

