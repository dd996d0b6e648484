"""Shared test-session set-up: a deterministic exit for processes that loaded an FMU.

pythonfmu 0.7.0's shared library (the binary inside every FMU built here) has a
use-after-free in its own exit path: its ELF destructor ``finalizePythonInterpreter``,
run by the C library's ``exit()`` (after ``Py_FinalizeEx``), reads a block that
``pythonfmu::createInstance`` allocated at the first fmi2Instantiate and that a C++
static destructor, run by the same ``exit()`` just before, has already deleted
(valgrind: "Invalid read of size 4 at finalizePythonInterpreter ... block free'd").
It happens in every process that instantiated such an FMU, whether the instances were
freed or not. Whether it then aborts depends on the heap: usually not, sometimes a
later destructor trips over the corruption (caught once in a core dump: "corrupted
double-linked list" in OpenBLAS's destructor, SIGABRT), after all tests have been
reported as passed (docs/fmus.md, "Exit"). Pre-importing packages only changes the heap
layout; it cannot remove the bug.

The remedy is to never run that destructor: once pytest has finished everything
(summary printed, cache and junit files written, capture and temporary folders
cleaned up), the process leaves with ``os._exit(exitstatus)``, which ends it without
``Py_FinalizeEx``, without the C library's exit handlers and without library
destructors. It is done from an ``atexit`` handler registered here, at conftest
import: atexit handlers run last-registered-first, so it runs after pytest returned
and after every handler registered later (fmpy, libcosimpy, numpy, ...); it flushes
the standard streams and the logging handlers itself. ``orchestrator.cli.main`` does
the same for the command line, and every subprocess in tests/test_fmus.py that loads
an FMU ends with ``os._exit`` too.

Set COSIM_TEST_NORMAL_EXIT=1 for the interpreter's normal exit (to measure the abort).
"""
from __future__ import annotations

import atexit
import logging
import os
import re
import sys
from pathlib import Path

import pytest

_session = None


@pytest.fixture(scope="session")
def system(tmp_path_factory) -> Path:
    """The shipped system (four FMUs and systems/ballscrew.ssp), freshly built for the session."""
    from fmus.build import build_all
    from orchestrator.study.systems import build_system

    out = tmp_path_factory.mktemp("system")
    build_all(out / "dist")
    return build_system(out / "dist", out / "ballscrew.ssp")


#: the modules a built FMU brings into the process (its slave, slave core and models, by hash)
_FMU_MODULE = re.compile(r"(ballscrew_\w*|\w+_slave)_[0-9a-f]{12}(\.|$)")


def _forget_fmu_modules(before: set) -> None:
    for name in [n for n in list(sys.modules) if n not in before and _FMU_MODULE.match(n)]:
        del sys.modules[name]


@pytest.fixture(autouse=True, scope="module")
def _fmu_modules_of_the_module():
    """All Python FMUs in a process share sys.modules: a module that a test file's FMUs loaded
    (a build of other content under the same name, in the isolation tests) would be found by
    the FMUs of every later test in that worker, whatever the order. Each file's and each
    test's are forgotten when it ends; FMUs still open keep theirs (found in a random order:
    test_standalone's builds before test_system's, 21 failures)."""
    before = set(sys.modules)
    yield
    _forget_fmu_modules(before)


@pytest.fixture(autouse=True)
def _fmu_modules_of_the_test():
    before = set(sys.modules)
    yield
    _forget_fmu_modules(before)


def pytest_collection_modifyitems(config, items):
    """The files with the longest tests first: those with benchmark tests, then those with
    soak tests, then the rest as collected (as written, or as pytest-randomly shuffled them;
    a stable sort). Under ``--dist loadfile --no-loadscope-reorder`` (make test) pytest-xdist
    hands the workers whole files in this order, so the long ones start at once on both
    cores and the short ones fill in at the end (xdist's own reorder, by number of tests,
    put the benchmark's few long tests last: one core then ran them alone)."""
    weight = {}
    for item in items:
        w = 0 if item.get_closest_marker("benchmark") else 1 if item.get_closest_marker("soak") else 2
        weight[item.path] = min(weight.get(item.path, 2), w)
    items.sort(key=lambda item: weight[item.path])


def pytest_sessionstart(session):
    global _session
    _session = session


def _exit_without_finalization() -> None:
    if _session is None:  # pytest did not get as far as a session: normal exit
        return
    status = int(getattr(_session, "exitstatus", 1))
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(status)


if not os.environ.get("COSIM_TEST_NORMAL_EXIT"):
    atexit.register(_exit_without_finalization)
