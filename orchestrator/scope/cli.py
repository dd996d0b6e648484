"""The scope on the command line: ``--scope`` for ``cosim run`` and ``cosim hil``, and
``cosim scope RESULT.csv [OTHER.csv]`` for recorded runs."""
from __future__ import annotations

import argparse
import asyncio
import os
import sys

from orchestrator.cosim import signals
from orchestrator.frontdoor import Command

__all__ = ["add_scope_options", "check_scope_option", "scope_for", "COMMAND"]


def add_scope_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scope", metavar="[HOST:]PORT",
                        help="serve a live scope of the run at http://127.0.0.1:PORT (0: a free port; the address "
                             "is printed); it can stop the run like Ctrl-C")
    parser.add_argument("--scope-remote", action="store_true",
                        help="allow --scope on an address other than loopback (the page then needs the random "
                             "token printed in its URL)")


def scope_for(args: argparse.Namespace, kind: str):
    """The live scope of this command (a context manager yielding the tap, or None)."""
    from .live import HIL_COLUMNS, live_scope

    spec = getattr(args, "scope", None)
    if spec is not None and kind == "run" and getattr(args, "realtime", None) is None:
        print("cosim: note: --scope without --realtime: the run goes as fast as it can and the page shows "
              "what it keeps up with", file=sys.stderr)
    describe = {"kind": kind, "system": str(args.system), "output": getattr(args, "output", None),
                "rig": getattr(args, "rig", None), "target_rtf": getattr(args, "realtime", None),
                "command": " ".join(["cosim", *sys.argv[1:]]), "pid": os.getpid()}
    return live_scope(spec, remote=getattr(args, "scope_remote", False), describe=describe,
                      extra=HIL_COLUMNS if kind == "hil" else (), announce=lambda line: print(line, flush=True))


def _add_scope(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RESULT.csv|DIR",
                   help="a run's CSV (cosim run, hil or shadow), another to overlay, or a results folder")
    p.add_argument("--port", default="0", metavar="[HOST:]PORT", help="where to serve (default: a free port on "
                                                                      "127.0.0.1; the address is printed)")
    p.add_argument("--remote", action="store_true",
                   help="allow an address other than loopback (the page then needs the token in its URL)")


def check_scope_option(args: argparse.Namespace) -> None:
    """``--scope [HOST:]PORT`` of run and hil, before any work (nothing is bound yet)."""
    if getattr(args, "scope", None) is not None:
        from .address import parse_address
        from .server import check_page

        check_page()
        parse_address(args.scope, "--scope")


def _check_scope(args: argparse.Namespace):
    """The page's files, the address's form and every run, read before anything is served."""
    from .address import parse_address
    from .runs import load_runs
    from .server import check_page

    check_page()
    parse_address(args.port, "--port")
    return load_runs(args.runs)


def _cmd_scope(args: argparse.Namespace, runs) -> int:
    from .address import bind
    from .server import Security, serve
    from .views import VIEWS, rig_conventions

    address = bind(args.port, remote=args.remote, option="--port", remote_flag="--remote")
    conventions = rig_conventions()
    described = [r.describe(conventions["histogram_edges_ms"]) for r in runs]
    state = {"security": Security(address.port, address.token), "runs": runs,
             "info": lambda: {"mode": "recorded", "views": VIEWS, "conventions": conventions, "runs": described}}

    async def run() -> None:
        serve(address.sock, state)
        print(f"scope: {address.url}  ({', '.join(r.label for r in runs)}; Ctrl-C ends)", flush=True)
        while not signals.requested():
            await asyncio.sleep(0.05)

    asyncio.run(run())
    return signals.exit_status(signals.requested())


COMMAND = Command("scope", "the scope's page on recorded runs: zoom, pan, pick signals, overlay runs", _add_scope,
                  _cmd_scope, _check_scope, stopped="the page's server is closed; the runs' files are untouched")
