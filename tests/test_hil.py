"""Hardware in the loop against the real virtual-rig process: `cosim rig` in one process,
`cosim hil` in another, DCP over UDP on loopback (and over a pty), with faults.

Every process runs with a timeout (no test can hang); every fault test checks the exit
status, the one-line message, that the log up to the fault is readable, and, where the
rig survives, that the rig's own log ends with the safe command (0 V, amplifier off).
"""
from __future__ import annotations

import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.outputs import meta_path, sibling

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rig:
    """`cosim rig` as a separate process, ready once it printed where it listens."""

    def __init__(self, tmp: Path, *args: str, listen: str | None = None):
        self.log = tmp / f"rig_{free_port()}.csv"
        self.listen = listen or f"udp://127.0.0.1:{free_port()}"
        self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", self.listen,
                                      "--log", str(self.log), "--once", *args], env=ENV, cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self._readline(30)
        assert "listening on" in line, line + self.proc.stderr.read()
        self.url = line.split("listening on ", 1)[1].split(" (")[0]

    def _readline(self, timeout: float) -> str:
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        assert ready, "the rig did not start"
        return self.proc.stdout.readline()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(20)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()

    def records(self):
        from fmpy.util import read_csv

        return read_csv(str(self.log))


@pytest.fixture
def rig_factory(tmp_path):
    rigs: list[Rig] = []

    def make(*args, **kw) -> Rig:
        rigs.append(Rig(tmp_path, *args, **kw))
        return rigs[-1]

    yield make
    for r in rigs:
        r.stop()


def hil(system, url, out: Path, *args, timeout=90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator", "hil", str(system), "--rig", url,
                           "--output", str(out), "--parameter-set", "ABFO", *map(str, args)],
                          env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def read(path: Path):
    from fmpy.util import read_csv

    return read_csv(str(path))


def measured_rms(result, t0: float) -> float:
    sel = result["time"] >= t0
    e = result["plant.q"][sel] - result["trajectory.q_d"][sel]
    return float(np.sqrt(np.mean(e * e)))


def ends_safe(rig: Rig) -> bool:
    """The rig's own record: the last command in force was 0 V with the amplifier off."""
    rows = rig.records()
    return rows["dac_code"][-1] == 0 and rows["enable"][-1] == 0 and rows["torque"][-1] == 0.0


def one_line(stderr: str, must: str) -> None:
    errors = [ln for ln in stderr.splitlines() if ln.startswith("cosim: failed") or ln.startswith("cosim: error")]
    assert len(errors) == 1 and must in errors[0] and "Traceback" not in stderr, stderr


# -- the closed loop on the rig --------------------------------------------------------------
def test_hil_over_udp_tracks_like_the_simulation(system, rig_factory, tmp_path):
    # 10 s at 1 kHz on loopback; the measured tracking error over [5, 10] s against the
    # simulated run of the same scenario (S1, R1, ABFO, in process): within 2x (measured 1.0x)
    from orchestrator.study.runner import run_closed_loop

    rig = rig_factory()
    out = tmp_path / "hil.csv"
    r = hil(system, rig.url, out, "--stop-time", 10)
    assert r.returncode == 0, r.stderr
    result = read(out)
    assert len(result) == 10001
    simulated, _ = run_closed_loop("S1", "R1", "ABFO", stop_time=10.0)
    assert measured_rms(result, 5.0) <= 2.0 * measured_rms(simulated, 5.0)
    timing = json.loads(sibling(out, "timing.json").read_text())
    for key in ("cycle_ms", "lateness_ms"):
        assert set(timing[key]) == {"p50", "p99", "max"} and 0 <= timing[key]["p50"] <= timing[key]["max"]
    assert timing["samples"] == 10000 and "misses" in timing and timing["device_clock"] is True
    assert sum(timing["histogram_ms"]["cycle"]) == 10000
    assert "rig timing:" in r.stdout and "p99" in r.stdout and "missed deadlines" in r.stdout
    meta = json.loads(meta_path(out).read_text())
    assert meta["status"] == "completed" and meta["hardware"]["samples"] == 10000
    assert rig.proc.wait(10) == 0  # --once: the rig leaves after the master deregistered
    assert ends_safe(rig)
    # the shadow plant: the same commands through the plant FMU, open loop (the position
    # residual integrates; the velocity residual is the first look: measured 5 % on a quiet
    # machine, 21 % once in four full runs with the suite's other worker busy, cause not
    # investigated; half the signal still fails a shadow that does not follow the rig)
    shadow = subprocess.run([sys.executable, "-m", "orchestrator", "shadow", str(out), "--system", str(system),
                             "--out", str(tmp_path / "shadow")], env=ENV, cwd=ROOT, capture_output=True, text=True,
                            timeout=120)
    assert shadow.returncode == 0, shadow.stderr
    report = json.loads((tmp_path / "shadow" / "shadow.json").read_text())
    assert report["samples"] == 10001 and report["torque"] == "plant.u_applied"
    assert report["velocity_residual_rms_rad_s"] < 0.5 * report["rig_velocity_rms_rad_s"]
    assert (tmp_path / "shadow" / "shadow.png").stat().st_size > 1000


def test_the_rig_describes_itself():
    from hardware.dcp import SlaveDescription

    r = subprocess.run([sys.executable, "-m", "orchestrator", "rig", "--describe", "--listen", "udp://127.0.0.1:8093"],
                       env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    d = SlaveDescription.from_xml(r.stdout)
    assert (d.host, d.port) == ("127.0.0.1", 8093)
    assert [v.name for v in d.inputs] == ["dac_code", "enable", "command_for"]
    assert [v.name for v in d.outputs] == ["encoder_count", "status", "rig_time_ns", "sample", "applied_for"]


@pytest.mark.parametrize("args, message", [
    (["hil", "SYSTEM", "--rig", "tcp://x:1"], "unknown kind of rig"),
    (["hil", "SYSTEM", "--rig", "udp://127.0.0.1:99999"], "port in 1..65535"),
    (["hil", "SYSTEM", "--rig", "serial:///dev/nonexistent-tty"], "cannot open"),
    (["rig", "--fault", "explode"], "unknown fault"),
    (["rig", "--fault", "drop=2"], "[0, 1]"),
    (["rig", "--set", "plant.J=-1"], "J = -1"),
    (["shadow", "/nonexistent.csv"], "does not exist"),
])
def test_bad_hardware_arguments(system, args, message):
    args = [str(system) if a == "SYSTEM" else a for a in args]
    r = subprocess.run([sys.executable, "-m", "orchestrator", *args], env=ENV, cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_hil_over_a_serial_link(system, rig_factory, tmp_path):
    # the same PDUs over a pseudo-terminal (COBS + CRC-16 framing)
    rig = rig_factory(listen="serial://pty")
    assert rig.url.startswith("serial:///dev/")
    out = tmp_path / "serial.csv"
    r = hil(system, rig.url, out, "--stop-time", 3)
    assert r.returncode == 0, r.stderr
    result = read(out)
    assert len(result) == 3001 and measured_rms(result, 1.5) < 5e-4
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


# -- conformance: raw PDUs to the real rig process ----------------------------------------------
def test_the_rig_answers_the_standard_sequence_byte_by_byte(rig_factory):
    from hardware.dcp.description import RIG_UUID

    rig = rig_factory()
    host, port = rig.url[len("udp://"):].rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)

    def send(datagram: bytes) -> list[bytes]:
        sock.sendto(datagram, (host, int(port)))
        replies = [sock.recv(2048)]
        sock.settimeout(0.05)
        try:
            while True:
                replies.append(sock.recv(2048))
        except socket.timeout:
            pass
        sock.settimeout(5.0)
        return replies

    ack = lambda seq: struct.pack("<BHB", 0xB0, seq, 1)  # RSP_ack: type, resp_seq_id, sender  # noqa: E731
    state = lambda s: struct.pack("<BBB", 0xE0, 1, s)  # NTF_state_changed: type, sender, state  # noqa: E731
    # STC_register(seq 0, receiver 1, state ALIVE, uuid, SRT, 1.0): ack, then CONFIGURATION
    register = struct.pack("<BHBB", 0x01, 0, 1, 0) + RIG_UUID.bytes + bytes([1, 1, 0])
    assert send(register) == [ack(0), state(1)]
    # STC_run (seq 1) in CONFIGURATION is refused: RSP_nack, PDU not allowed in this state (0x1003)
    run = struct.pack("<BHBBq", 0x06, 1, 1, 1, 0)
    assert send(run) == [struct.pack("<BHBHH", 0xB1, 1, 1, 2, 0x1003)]
    # STC_prepare (seq 2) with the wrong state id (ALIVE): INVALID_STATE_ID (0x200D)
    assert send(struct.pack("<BHBB", 0x03, 2, 1, 0)) == [struct.pack("<BHBHH", 0xB1, 2, 1, 3, 0x200D)]
    # a wrong sequence id (7 instead of 3): INVALID_SEQUENCE_ID (0x2013), expecting 3
    assert send(struct.pack("<BHBB", 0x02, 7, 1, 1)) == [struct.pack("<BHBHH", 0xB1, 7, 1, 3, 0x2013)]
    # INF_state (seq 3): RSP_state_ack with CONFIGURATION
    assert send(struct.pack("<BHB", 0x80, 3, 1)) == [struct.pack("<BHBB", 0xB2, 3, 1, 1)]
    # STC_deregister (seq 4, state CONFIGURATION): ack, then ALIVE; --once: the rig exits
    assert send(struct.pack("<BHBB", 0x02, 4, 1, 1)) == [ack(4), state(0)]
    assert rig.proc.wait(10) == 0


# -- faults -------------------------------------------------------------------------------------
def test_rig_killed_mid_run(system, rig_factory, tmp_path):
    rig = rig_factory("--fault", "die@1")  # the rig process ends at 1 s, no goodbye
    out = tmp_path / "die.csv"
    t0 = time.monotonic()
    r = hil(system, rig.url, out, "--stop-time", 5)
    assert r.returncode == 1 and time.monotonic() - t0 < 30
    one_line(r.stderr, "stopped answering")
    result = read(out)  # the log up to the fault, readable
    assert 0.9 <= result["time"][-1] <= 1.2
    assert json.loads(meta_path(out).read_text())["status"] == "failed"
    assert rig.proc.wait(10) == 17
    # the rig itself recorded up to its death (it could not do more: a crash)
    assert 0.9 <= rig.records()["time"][-1] <= 1.1


def test_replies_later_than_the_deadline(system, rig_factory, tmp_path):
    # from 1 s every sample comes 2 ms late: every command misses its deadline; the run
    # stops after 100 in a row, 0.1 s later (the machine's own jitter does not: with the
    # suite's other worker busy, 10 in a row happened once before the fault, at 0.29 s;
    # the abort policy, which stops at the first, is tested with a fake device in test_adapter.py)
    rig = rig_factory("--fault", "delay=2ms@1")
    out = tmp_path / "late.csv"
    r = hil(system, rig.url, out, "--stop-time", 5, "--set", "plant.max_misses=100")
    assert r.returncode == 1
    one_line(r.stderr, "deadline missed")
    result = read(out)
    assert 1.0 <= result["time"][-1] <= 1.5
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_lost_packets_are_counted_and_a_burst_stops_the_run(system, rig_factory, tmp_path):
    rig = rig_factory("--fault", "drop=0.2", "--seed", "3")  # a fifth of the samples lost
    out = tmp_path / "lost.csv"
    r = hil(system, rig.url, out, "--stop-time", 5, "--set", "plant.max_lost=2")
    assert r.returncode == 1
    one_line(r.stderr, "samples in a row")
    result = read(out)
    assert result["plant.lost"][-1] >= 3  # isolated losses counted before the burst
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_a_frozen_encoder_stops_the_run_before_the_axis_runs_away(system, rig_factory, tmp_path):
    # from 1 s the rig's encoder register freezes while the axis still moves: the controller
    # sees a growing error and its command grows. Without the guard the axis ran 0.45 rad in
    # the next 0.5 s and on to the rig's limit switch (20 rad) at 2.96 s; the guard (0.5 N m
    # held 0.1 s with no count) stopped it at 1.15 s; the axis, coasting after, moved 0.048 rad in all
    rig = rig_factory("--fault", "stuck@1")
    out = tmp_path / "stuck.csv"
    r = hil(system, rig.url, out, "--stop-time", 5)
    assert r.returncode == 1
    one_line(r.stderr, "encoder stalled")
    result = read(out)
    assert 1.05 <= result["time"][-1] <= 1.5
    assert rig.proc.wait(10) == 0 and ends_safe(rig)
    rows = rig.records()
    after = rows["time"] >= 1.0
    assert np.max(np.abs(rows["q_true"][after] - rows["q_true"][after][0])) < 0.1


def test_counter_wrap_is_undone(system, rig_factory, tmp_path):
    # the rig's 32-bit counter starts 100 counts below the wrap: R1 crosses it in 0.2 s.
    # A wrap is not a fault for the adapter: the run completes and tracks as without it.
    rig = rig_factory("--fault", "wrap")
    out = tmp_path / "wrap.csv"
    r = hil(system, rig.url, out, "--stop-time", 3)
    assert r.returncode == 0, r.stderr
    registers = rig.records()["register"]
    assert registers.max() > 2**32 - 200 and registers.min() < 1000  # it wrapped
    result = read(out)
    assert np.max(np.abs(np.diff(result["plant.q"]))) < 0.01  # no jump of 2**32 counts
    assert measured_rms(result, 1.5) < 5e-4
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_position_limit_stops_in_the_safe_state(system, rig_factory, tmp_path):
    rig = rig_factory()
    out = tmp_path / "limit.csv"
    r = hil(system, rig.url, out, "--stop-time", 5, "--set", "plant.q_limit=0.02")  # R1 goes to 0.05 rad
    assert r.returncode == 1
    one_line(r.stderr, "position limit")
    result = read(out)
    assert np.max(np.abs(result["plant.q"])) <= 0.021
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_during_a_run(system, rig_factory, tmp_path, sig, status):
    rig = rig_factory()
    out = tmp_path / "sig.csv"
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", "hil", str(system), "--rig", rig.url, "--output",
                          str(out), "--stop-time", "20", "--parameter-set", "ABFO"], env=ENV, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = out.with_name(out.name + ".partial")  # where the rows stream until the run ends
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not partial.exists() or partial.stat().st_size < 150_000):  # ~0.5 s
        time.sleep(0.05)
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == status, err
    assert "safe state" in err and "Traceback" not in err
    assert 0.2 < read(out)["time"][-1] < 19.0
    assert json.loads(meta_path(out).read_text())["status"] == "interrupted"
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_no_rig_at_the_address_is_bad_input(system, tmp_path):
    r = hil(system, f"udp://127.0.0.1:{free_port()}", tmp_path / "none.csv", "--stop-time", 1, timeout=60)
    assert r.returncode == 2
    one_line(r.stderr, "no DCP rig answers")
