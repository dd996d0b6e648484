"""The front door: every ``cosim`` command goes through it, so the policy is written once.

A command is a :class:`Command`: its options (``add_arguments``), a ``check`` that
looks at every argument, file, URL, study and parameter and returns what the work
needs, creating nothing, and a ``run`` that does the work. :func:`main` takes a command
line through four phases:

1. **parse** (argparse): bad usage is one line and exit status 2.
2. **check**, in the EXIT phase of :mod:`orchestrator.cosim.signals` (a signal ends the
   process at once: nothing has started, there is nothing to clean up): the COSIM_*
   environment, then the command's ``check``. Bad input is one line and exit status 2,
   and nothing exists yet: no output touched, no temporary folder, no worker.
3. **run**, in the RAISE phase: a signal stops the command where it is (its ``finally``
   blocks and output sets clean up), except inside FMU calls and while an output set is
   renamed into place, where it waits for the next safe point (milliseconds).
4. **the end**: every way out is one line and one exit status, decided here
   (:func:`outcome`): 0 done, 1 failed (while stepping, writing, building), 2 bad
   input, 130 SIGINT, 143 SIGTERM; a signal that arrived during a command that then
   finished still ends it with 130 or 143.

A command added by ``sub.add_parser(...).set_defaults(func=f)`` alone (no Command) goes
through phases 1, 3 and 4; its checks then live in ``f``.
"""
from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import traceback
from dataclasses import dataclass
from typing import Any, Callable

from .cosim import signals
from .cosim.errors import CosimError, UsageError
from .cosim.inputs import SEED_RANGE, check_environment

__all__ = ["Command", "main", "run", "outcome", "positive_float", "positive_int", "seed", "jobs", "EXIT_USAGE",
           "EXIT_FAILURE"]

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


@dataclass(frozen=True)
class Command:
    """One ``cosim`` command.

    ``check(args)`` raises UsageError for bad input and returns what ``run(args,
    checked)`` needs; it may read files but must create nothing. ``stopped`` says, after
    "stopped by SIGINT", what the command leaves behind (e.g. "what was recorded is
    kept, marked interrupted").
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace, Any], int]
    check: Callable[[argparse.Namespace], Any] | None = None
    stopped: str = "outputs are as they were before, or marked interrupted"


class Parser(argparse.ArgumentParser):
    """argparse that reports bad usage in one line (and exit status 2)."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# -- argument types shared by the commands ------------------------------------------------
def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"{text} must be a positive finite number")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be at least 1")
    return value


MAX_JOBS = 256  # local processes at once: each loads its own FMUs (about 100 MB)


def jobs(text: str) -> int:
    value = positive_int(text)
    if value > MAX_JOBS:
        raise argparse.ArgumentTypeError(f"{text} processes at once is more than {MAX_JOBS}; give fewer")
    return value


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not SEED_RANGE[0] <= value <= SEED_RANGE[1]:
        raise argparse.ArgumentTypeError(f"{text} is not in [{SEED_RANGE[0]}, {SEED_RANGE[1]}]")
    return value


# -- the phases -------------------------------------------------------------------------------
def build_parser(commands: list[Command], prog: str = "cosim", description: str = "",
                 extra: Callable[[Any], None] | None = None) -> argparse.ArgumentParser:
    parser = Parser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in commands:
        p = sub.add_parser(command.name, help=command.help)
        command.add_arguments(p)
        p.set_defaults(command=command.name, _command=command)
    if extra is not None:
        extra(sub)  # commands added the argparse way (set_defaults(func=...))
    return parser


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse, check and run one command; returns its exit status (see the module docstring)."""
    _logging()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one line
        return int(exc.code or 0)
    command: Command | None = getattr(args, "_command", None)
    if command is None and not getattr(args, "func", None):
        parser.print_help()
        return EXIT_OK
    name = command.name if command else args.command
    try:
        check_environment()
        checked = _check(command, args)
    except BaseException as exc:  # noqa: BLE001 - every way out of the check is one line
        status, line = outcome(exc, name, checking=True)
        print(line, file=sys.stderr)
        return status
    try:
        if signals.mode() == signals.EXIT:
            signals.set_mode(signals.RAISE)  # from here a signal stops the work where it is
        status = command.run(args, checked) if command else args.func(args)
    except BaseException as exc:  # noqa: BLE001 - every way out of a command is one line, one status
        status, line = outcome(exc, name, stopped=command.stopped if command else None)
        if line:
            print(line, file=sys.stderr)
        return status
    if signals.requested() and not status:  # a signal came and the command finished anyway: say so, in the
        # status and a line (a command that returned 130 / 143 was stopped by it and said so itself)
        print(f"cosim: {name} stopped by {signal.Signals(signals.requested()).name} as it finished; "
              "its work is complete and written", file=sys.stderr)
        return signals.EXIT_STATUS.get(signals.requested(), 130)
    return int(status or 0)


def _check(command: Command | None, args) -> Any:
    if command is None or command.check is None:
        return None
    try:
        return command.check(args)
    except (UsageError, signals.Stopped, KeyboardInterrupt):
        raise
    except (ValueError, TypeError, LookupError, OSError) as exc:  # a parser of a value gave up: still bad input
        raise UsageError(f"{_one_line(exc)} (while checking the arguments of {command.name})") from exc


def outcome(exc: BaseException, command: str, checking: bool = False, stopped: str | None = None) -> tuple[int, str]:
    """The exit status and the one line for a command that ended with ``exc``."""
    from fmus.build import BuildError
    from fmus.models.errors import ModelError

    exc = _the_stop_behind(exc)
    if isinstance(exc, signals.Stopped):
        return exc.exit_status, f"cosim: {command} stopped by {signal.Signals(exc.signum).name}; " \
                                f"{stopped or 'nothing was started'}"
    if isinstance(exc, KeyboardInterrupt):
        return 130, f"cosim: {command} interrupted; {stopped or 'nothing was started'}"
    if isinstance(exc, SystemExit):
        return int(exc.code or 0) if isinstance(exc.code, int) else EXIT_FAILURE, ""
    if isinstance(exc, (UsageError, ModelError)):
        return EXIT_USAGE, f"cosim: error: {_one_line(exc)}"
    if isinstance(exc, CosimError):
        where = f"at t = {exc.time:.6g} s: " if getattr(exc, "time", None) is not None else ""
        return EXIT_FAILURE, f"cosim: failed: {where}{_one_line(exc)}"
    if isinstance(exc, BuildError):
        return EXIT_FAILURE, f"cosim: build failed: {_one_line(exc)}"
    if isinstance(exc, OSError):
        what = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        return EXIT_FAILURE, f"cosim: failed: cannot go on{what}: {exc.strerror or _one_line(exc)}"
    if isinstance(exc, MemoryError):
        return EXIT_FAILURE, f"cosim: failed: out of memory in {command}; give a smaller run"
    if os.environ.get("COSIM_DEBUG"):
        traceback.print_exception(exc)
    return EXIT_FAILURE, (f"cosim: internal error in {command}: {type(exc).__name__}: {_one_line(exc)} "
                          "(COSIM_DEBUG=1 prints where; please report it)")


def _the_stop_behind(exc: BaseException) -> BaseException:
    """The signal an error was raised while unwinding from, if any, else the error: code
    that a signal stopped half-way can fail in its own clean-up (the soak: identify stopped
    inside matplotlib's layout, whose ``finally`` then raised "Invalid bounding box"), and
    that failure is the stop's, not a new one."""
    seen, e = set(), exc
    while e is not None and id(e) not in seen:
        if isinstance(e, (signals.Stopped, KeyboardInterrupt)):
            return e
        seen.add(id(e))
        e = e.__context__
    return exc


def _one_line(exc: BaseException) -> str:
    """The error's text on one line (a library's message can carry newlines)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _logging() -> None:
    logging.basicConfig(format="cosim: %(levelname)s: %(message)s", level=logging.WARNING, stream=sys.stderr)
    logging.addLevelName(logging.WARNING, "warning")
    logging.addLevelName(logging.ERROR, "error")


def main(parser_factory: Callable[[], argparse.ArgumentParser], argv: list[str] | None = None) -> None:
    """The console script: the policy installed first (if the entry point has not), one
    command run, then leave without the interpreter's finalization."""
    if signals.mode() != signals.EXIT:
        signals.install()
    try:
        parser = parser_factory()
    except BaseException as exc:  # noqa: BLE001 - an import that failed (a broken install)
        status, line = outcome(exc, "cosim", checking=True)
        print(line, file=sys.stderr)
        _leave(status)
    _leave(run(parser, argv))


def _leave(status: int) -> None:
    # pythonfmu's shared library can abort the interpreter during its own clean-up at
    # exit (a use-after-free in its finalization; docs/departures.md). Everything the command writes is
    # flushed and closed by now, so leave without the interpreter's finalization: the
    # exit status is then the command's, every time.
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)
