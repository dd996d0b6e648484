"""The virtual rig (`cosim rig`, hardware/virtual_rig.py) as its command line configures it,
in its own process, driven through the product's DCP backend over UDP on loopback."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hardware.backends import open_backend
from hardware.device import RigStatus

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


@pytest.fixture
def rig_process():
    """start(*args) -> (process, url): `cosim rig --listen udp://127.0.0.1:0 ARGS`,
    once it printed where it listens; stopped at the end."""
    procs = []

    def start(*args: str):
        p = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", "udp://127.0.0.1:0", *args],
                             env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        ready, _, _ = select.select([p.stdout], [], [], 30)
        line = p.stdout.readline() if ready else ""
        assert "listening on " in line, line
        return p, line.split("listening on ", 1)[1].split(" (")[0]

    yield start
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            p.wait(20)
        finally:
            if p.poll() is None:
                p.kill()


def _samples_from_command_to_trip(url: str) -> tuple[int, int] | None:
    """One session: the backend's start, one command, none after it; (sample that applied
    it, sample that tripped), or None when the watchdog tripped before the command came
    (this test process held up longer than the watchdog: load, not the rig)."""
    backend = open_backend(url)
    backend.open(1e-3, 1.0)
    try:
        first = backend.start(1.0)
        backend.write(40, True, first.sample)
        applied = None
        while True:
            s = backend.read(1.0)
            if applied is None and s.applied_for == first.sample and s.status & RigStatus.AMPLIFIER_ENABLED:
                applied = s.sample
            if s.status & RigStatus.WATCHDOG_TRIPPED:
                assert not s.status & RigStatus.AMPLIFIER_ENABLED  # 0 V, amplifier off
                return None if applied is None else (applied, s.sample)
            assert s.sample - first.sample < 1000, "no watchdog trip within 1 s"
    finally:
        backend.safe()
        backend.close()


@pytest.mark.parametrize("watchdog", [0.02, 0.08])
def test_the_watchdog_trips_after_the_time_given_on_the_command_line(rig_process, watchdog):
    # --watchdog is in seconds, the rig counts its 1 ms ticks: one command, then none; the
    # tick that applied it resets the count, the watchdog_steps-th tick without a command
    # trips (status bit, 0 V). Expected: watchdog / 1 ms - 1 samples between the two,
    # counted on the rig's own sample counter (host lateness moves neither); +-1 for the
    # tick the command happened to reach. A session in which this process was held up past
    # the watchdog before its command went out is tried again (up to 5 sessions).
    _, url = rig_process("--watchdog", str(watchdog))
    for _ in range(5):
        got = _samples_from_command_to_trip(url)
        if got is not None:
            break
    assert got is not None, "in 5 sessions the watchdog always tripped before the command arrived"
    applied, tripped = got
    assert abs((tripped - applied) - (round(watchdog / 1e-3) - 1)) <= 1, got


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_the_rig_with_its_status_and_one_line(rig_process, tmp_path, sig, status):
    # a rig waiting for a master is ended by a signal, as a user ends it: the command line's
    # status and one "cosim:" line that says so (bench/soak_signals.py's rule for every command)
    log = tmp_path / "rig.csv"
    p, _ = rig_process("--log", str(log))
    p.send_signal(sig)
    _, err = p.communicate(timeout=20)
    assert p.returncode == status
    said = [ln for ln in err.splitlines() if ln.startswith("cosim")]
    assert said == [f"cosim: rig stopped by {signal.Signals(sig).name}; its log: {log}"], err
