"""Running many independent runs: one process per run on this machine, or a Dask cluster.

One interface, :class:`Executor`, which ``compare`` and ``sweep`` both use: ``run(tasks,
on_progress)`` takes :class:`Task` s and yields an :class:`Outcome` per task as it
finishes: ``completed`` (with the function's result), ``failed`` (one line that says
why: its exception, or how its process died) or ``interrupted`` (a signal, or the study
was stopped). A failed run never loses the others. A task's function is called as
``fn(*args, progress=p, **kwargs)``; ``p.add(n)`` reports n more steps done (the
executor sums them for ``on_progress``) and is where a cancelled task learns that it
must stop. Executors are context managers; ``close()`` releases them.

- :class:`LocalExecutor`: at most ``jobs`` runs at once, each in its own forked process
  (a run that crashes or is killed takes only itself down; what a run loads, FMUs
  included, is freed with its process). Children die with the parent
  (PR_SET_PDEATHSIG) and stop at their next step on SIGINT/SIGTERM, like any run
  (orchestrator/cosim/signals.py): the executor passes the signal on and waits for them.
- :class:`DaskExecutor`: ``dask://HOST:PORT``, a dask.distributed scheduler; the tasks
  run in its workers' processes (the project and the system file must be reachable
  there: the same environment and a shared file system). Before anything is submitted
  the address is checked to be a Dask scheduler (a few seconds at most: something else
  listening there is refused, not read) with at least one worker. A worker that dies is
  retried by Dask; a cluster left with no worker is an error within seconds. When the
  study stops (a signal, an error), its tasks are cancelled and the running ones stop
  at their next step (they watch a Dask Event).
"""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import socket
import struct
import time
import traceback
import uuid
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from typing import Any, Callable, Iterator, NamedTuple, Sequence

from . import signals
from .errors import CosimError, UsageError

__all__ = ["Executor", "LocalExecutor", "DaskExecutor", "Task", "Outcome", "Progress", "ExecutorSpec",
           "parse_executor", "open_executor", "stopped"]

PR_SET_PDEATHSIG = 1
COMPLETED, FAILED, INTERRUPTED = "completed", "failed", "interrupted"
PROBE_TIMEOUT_S = 3.0     # to connect to a scheduler and read its greeting
WORKER_WAIT_S = 5.0       # for a first worker
NO_WORKER_GRACE_S = 10.0  # a cluster without any worker this long has lost them
STOP_GRACE_S = 2.0        # for the running tasks to report that a signal stopped them


@dataclass(frozen=True)
class Task:
    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


class Outcome(NamedTuple):
    index: int
    status: str  # completed, failed, interrupted
    value: Any   # the result, or one line saying why not

    @property
    def ok(self) -> bool:
        return self.status == COMPLETED


class Progress:
    """What a task reports its steps to (and learns from that it must stop: ``add``
    raises :class:`.signals.Stopped` in a task whose study was stopped; a run returns
    interrupted then, and the task must raise Stopped, see :func:`stopped`)."""

    def add(self, steps: int) -> None:  # noqa: B027 - the default counts nothing
        """``steps`` more steps done."""


def stopped(info: dict) -> None:
    """In a task: raise Stopped when the run of ``info`` did not complete because of a
    signal or a stop of the study (a truncated run is not a result)."""
    if info.get("status") == "interrupted":
        name = info.get("signal") or "SIGTERM"
        raise signals.Stopped(getattr(signal, name, signal.SIGTERM))


class Executor(ABC):
    url: str

    @abstractmethod
    def run(self, tasks: Sequence[Task], on_progress: Callable[[int], None] | None = None) -> Iterator[Outcome]:
        """An Outcome per task as it finishes; ``on_progress(steps)`` every 50 ms or so
        with the steps reported so far. A signal stops the tasks (their outcomes are
        not yielded) and raises Stopped."""

    def close(self) -> None:  # noqa: B027 - nothing to release by default
        """Release what the executor holds (a cluster connection)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- local processes ------------------------------------------------------------------------------
def _die_with_parent() -> None:
    try:
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


class _CountedProgress(Progress):
    """A task's own slot of a shared array (no lock: a child killed mid-add blocks nobody)."""

    def __init__(self, slots, k: int):
        self.slots, self.k = slots, k

    def add(self, steps: int) -> None:
        self.slots[self.k] += steps


def _child(conn, task: Task, slots, k: int) -> None:
    _die_with_parent()
    signals.reset()
    signals.install()  # a child works like a command (also under library use): a signal stops it where it is,
    signals.set_mode(signals.RAISE)  # its temporary folders removed on the way out
    try:
        result = (COMPLETED, task.fn(*task.args, progress=_CountedProgress(slots, k), **task.kwargs))
    except signals.Stopped as exc:
        result = (INTERRUPTED, f"stopped by {signal.Signals(exc.signum).name}")
    except BaseException as exc:  # noqa: BLE001 - a failed run is a result
        result = (FAILED, traceback.format_exception_only(type(exc), exc)[-1].strip())
    try:
        conn.send(result)
    except BaseException:  # noqa: BLE001 - the parent is gone or stopping
        pass
    finally:
        conn.close()
        os._exit(0)  # no interpreter finalization: pythonfmu's exit path (tests/conftest.py)


class LocalExecutor(Executor):
    """Runs on this machine, ``jobs`` at a time, one forked process each."""

    def __init__(self, jobs: int | None = None):
        self.jobs = max(1, jobs or os.cpu_count() or 1)
        self._ctx = mp.get_context("fork")
        self.url = f"local:{self.jobs}"

    def run(self, tasks, on_progress=None):
        queue = list(enumerate(tasks))[::-1]
        running: dict = {}  # connection -> (index, process)
        slots = self._ctx.RawArray("q", max(1, len(queue)))  # steps reported, per task
        try:
            with signals.deferred():  # the loop looks every 50 ms; no fork is cut short
                while (queue or running) and not signals.requested():
                    while queue and len(running) < self.jobs and not signals.requested():
                        k, task = queue.pop()
                        parent, child = self._ctx.Pipe(duplex=False)
                        proc = self._ctx.Process(target=_child, args=(child, task, slots, k), daemon=True)
                        proc.start()
                        child.close()
                        running[parent] = (k, proc)
                    for conn in wait(list(running), timeout=0.05):
                        k, proc = running.pop(conn)
                        yield Outcome(k, *self._collect(conn, proc))
                    if on_progress is not None:
                        on_progress(sum(slots))
                if signals.requested():  # the running tasks get the signal: their outcomes say interrupted
                    self._signal(running, signals.requested())
                    end = time.monotonic() + STOP_GRACE_S
                    while running and time.monotonic() < end:
                        for conn in wait(list(running), timeout=0.05):
                            k, proc = running.pop(conn)
                            yield Outcome(k, *self._collect(conn, proc))
            signals.check()
        finally:
            self._stop(running)

    @staticmethod
    def _signal(running, sig) -> None:
        for _, proc in running.values():
            if proc.is_alive():
                try:
                    os.kill(proc.pid, sig)
                except ProcessLookupError:
                    pass

    @staticmethod
    def _collect(conn, proc) -> tuple[str, Any]:
        try:
            status, value = conn.recv()
        except (EOFError, OSError):
            proc.join(5)
            code = proc.exitcode
            why = f"killed by {signal.Signals(-code).name}" if code and code < 0 else f"exit status {code}"
            status, value = FAILED, f"the run's process died ({why})"
        conn.close()
        proc.join(5)
        return status, value

    @classmethod
    def _stop(cls, running, grace: float = 5.0) -> None:
        """Every child gone: the signal (or SIGTERM; they stop at their next step), then
        SIGKILL after ``grace``."""
        cls._signal(running, signals.requested() or signal.SIGTERM)
        end = time.monotonic() + grace
        for conn, (_, proc) in running.items():
            proc.join(max(0.0, end - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(1)
            conn.close()


# -- Dask -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExecutorSpec:
    """A checked ``--executor``: ``local`` (with ``jobs``) or ``dask://HOST:PORT``."""

    kind: str
    jobs: int | None = None
    host: str = ""
    port: int = 0

    @property
    def url(self) -> str:
        return f"dask://{self.host}:{self.port}" if self.kind == "dask" else "local"

    def open(self) -> Executor:
        return LocalExecutor(self.jobs) if self.kind == "local" else DaskExecutor(self)


def parse_executor(spec: str | None, jobs: int | None = None) -> ExecutorSpec:
    """``local`` (default) or ``dask://HOST:PORT``, checked (one line for anything else)."""
    if spec in (None, "", "local"):
        return ExecutorSpec("local", jobs)
    if not isinstance(spec, str) or not spec.startswith("dask://"):
        raise UsageError(f"--executor {spec!r}: use local or dask://HOST:PORT")
    where = spec[len("dask://"):]
    host, sep, port = where.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]  # an IPv6 literal
    if (not sep or not host or any(c.isspace() for c in host) or "/" in host or not port.isdigit()
            or not 0 < int(port) < 65536):
        raise UsageError(f"--executor {spec!r}: expected dask://HOST:PORT with a host name and a port in 1..65535")
    try:
        from distributed import Client  # noqa: F401
    except ImportError:
        raise UsageError("--executor dask:// needs dask.distributed: pip install 'ballscrew-cosim[dask]'") from None
    return ExecutorSpec("dask", jobs, host, int(port))


def open_executor(spec: str | ExecutorSpec | None, jobs: int | None = None) -> Executor:
    """``local`` (default) or ``dask://HOST:PORT`` (text, or an ExecutorSpec already checked)."""
    if not isinstance(spec, ExecutorSpec):
        spec = parse_executor(spec, jobs)
    return spec.open()


def probe_scheduler(host: str, port: int, timeout: float = PROBE_TIMEOUT_S) -> None:
    """A UsageError unless a Dask scheduler answers at host:port: a scheduler greets a
    new connection with its handshake, a length-prefixed message of a few hundred bytes;
    anything else (silence, an HTTP server, a bigger number) is refused without reading it."""
    url = f"dask://{host}:{port}"
    hint = "start one with 'dask scheduler' and workers with 'dask worker HOST:PORT'"
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise UsageError(f"--executor {url}: no Dask scheduler answers there ({exc.strerror or exc}); {hint}") from None
    try:
        sock.settimeout(timeout)
        head = _recv_exactly(sock, 8)
        size = struct.unpack("<Q", head)[0] if head is not None else None
        if size is None or not 8 <= size <= 1 << 20:
            raise UsageError(f"--executor {url}: what answers there is not a Dask scheduler (no Dask greeting "
                             f"within {timeout:g} s); {hint}")
        body = _recv_exactly(sock, size)
        if body is None or not _is_handshake(body):
            raise UsageError(f"--executor {url}: what answers there is not a Dask scheduler; {hint}")
    finally:
        sock.close()


def _recv_exactly(sock: socket.socket, n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        try:
            chunk = sock.recv(n - len(data))
        except (socket.timeout, OSError):
            return None
        if not chunk:
            return None
        data += chunk
    return data


def _is_handshake(body: bytes) -> bool:
    try:
        from distributed.protocol import loads
        from distributed.protocol.utils import unpack_frames

        frames, _ = unpack_frames(body, partial=True)
        msg = loads(frames, deserialize=False)
    except Exception:  # noqa: BLE001 - whatever it is, it is not a Dask greeting
        return False
    return isinstance(msg, dict) and "python" in msg and "compression" in msg


class _DaskProgress(Progress):
    """In a worker: stop the task (Interrupted) once the study's Event is set."""

    def __init__(self, event_name: str):
        self.event_name = event_name
        self._event = None
        self._next = 0.0

    def add(self, steps: int) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 0.25
        if self._event is None:
            from distributed import Event
            self._event = Event(self.event_name)
        if self._event.is_set():
            raise signals.Stopped(signal.SIGTERM)  # the run ends at this step, interrupted


def _dask_task(task: Task, event_name: str) -> tuple[str, Any]:
    try:
        return COMPLETED, task.fn(*task.args, progress=_DaskProgress(event_name), **task.kwargs)
    except signals.Stopped:
        return INTERRUPTED, "the study was stopped"


class DaskExecutor(Executor):
    """Runs on a dask.distributed cluster (``dask://HOST:PORT``)."""

    def __init__(self, spec: ExecutorSpec):
        from distributed import Client

        self.url = spec.url
        probe_scheduler(spec.host, spec.port)
        address = f"tcp://{spec.host}:{spec.port}"
        try:
            self.client = Client(address, timeout=f"{PROBE_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"--executor {self.url}: no Dask scheduler answers there ({exc})") from None
        try:
            self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError):
            self.close()
            raise UsageError(f"--executor {self.url}: the scheduler has no worker (none joined in {WORKER_WAIT_S:g} s); "
                             "start one with 'dask worker tcp://HOST:PORT'") from None
        except BaseException:
            self.close()
            raise

    def run(self, tasks, on_progress=None):
        from distributed import Event, as_completed

        event_name = f"cosim-stop-{uuid.uuid4().hex}"
        stop = Event(event_name, client=self.client)
        futures = {self.client.submit(_dask_task, t, event_name, pure=False, retries=1): k
                   for k, t in enumerate(tasks)}
        pending = set(futures)
        finished = as_completed(list(futures), loop=self.client.loop)
        alive = time.monotonic()
        try:
            while pending:
                done = finished.next_batch(block=False)
                for future in done:
                    pending.discard(future)
                    yield Outcome(futures[future], *self._result(future))
                if not done:
                    time.sleep(0.1)  # a signal (the RAISE phase) ends the sleep at once
                    alive = self._check_workers(alive, len(pending))
        except signals.Stopped:
            stop.set()  # the running tasks stop at their next step: their outcomes say interrupted
            end = time.monotonic() + STOP_GRACE_S
            while pending and time.monotonic() < end:
                for future in finished.next_batch(block=False):
                    pending.discard(future)
                    yield Outcome(futures[future], *self._result(future))
                time.sleep(0.05)
            raise
        finally:
            if pending:
                stop.set()  # the running tasks stop at their next step
                self.client.cancel(list(pending), force=True)

    @staticmethod
    def _result(future) -> tuple[str, Any]:
        try:
            return future.result()
        except Exception as exc:  # noqa: BLE001 - a failed run (or a worker that kept dying)
            return FAILED, traceback.format_exception_only(type(exc), exc)[-1].strip()

    def _check_workers(self, alive: float, pending: int) -> float:
        """The last time the cluster had a worker; a CosimError once it had none for a while."""
        if self.client.nthreads():
            return time.monotonic()
        if time.monotonic() - alive > NO_WORKER_GRACE_S:
            raise CosimError(f"the cluster at {self.url} has had no worker for {NO_WORKER_GRACE_S:g} s; {pending} "
                             "runs are not done (the same command resumes once workers are back)")
        return alive

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            try:
                client.close(timeout=2)
            except Exception:  # noqa: BLE001 - closing must not mask what led here
                pass
            self.client = None
