"""The ``cosim`` executable's entry point.

Importing this module is the first thing the process does (the console script and
``python -m orchestrator``), so it takes SIGINT and SIGTERM at once, before the rest of
the command is even imported: its first statements put a handler in place that ends the
process with one line and 130 / 143 (nothing has started yet), using only what the
interpreter has loaded already; then the policy proper (orchestrator/cosim/signals.py)
replaces it, and from then on a signal stops the command at its next safe point instead
of killing it mid-import. What is left is the interpreter's own start-up (its ``site``
and the environment's ``.pth`` files, about 20 ms here), which no code of ours can
reach: a signal then ends Python as Python ends, with its traceback (docs/cli.md).
"""
import os as _os
import signal as _signal


def _before_anything(signum, frame):  # tests/test_architecture.py: installed before any import of ours
    _os.write(2, f"cosim: stopped by {_signal.Signals(signum).name} before anything started\n".encode())
    _os._exit(128 + signum)  # 130 for SIGINT, 143 for SIGTERM, as the policy's EXIT phase


for _sig in (_signal.SIGINT, _signal.SIGTERM):
    _signal.signal(_sig, _before_anything)

from orchestrator.cosim import signals as _signals  # noqa: E402

_signals.install()

from orchestrator.cli import main  # noqa: E402  (after the handlers)

__all__ = ["main"]
