"""Hardware in the loop against the real virtual-rig process: `cosim rig` in one process,
`cosim hil` in another, DCP over UDP on loopback (and over a pty), with faults.

Every process runs with a timeout (no test can hang); every fault test checks the exit
status, the one-line message, that the log up to the fault is readable, and, where the
rig survives, the safe state on every way out, where it matters: the last commands on the
wire (the rig's capture of what it received: dac_code 0, enable 0) and the rig's own
record of the state it was left in (0 V, no torque, the amplifier-enabled bit off).

Bounds are physical (an error in rad, a time on the rig's clock), not scheduling luck:
the machine is shared and CI runs the suite on both cores; each bound says why.
"""
from __future__ import annotations

import itertools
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
_RIGS = itertools.count()  # names the rigs' logs


class Rig:
    """`cosim rig` as a separate process, ready once it printed where it listens (by default
    on a port the system chose: no port is picked here and then taken by someone else)."""

    def __init__(self, tmp: Path, *args: str, listen: str | None = None):
        # the rig's own watchdog at 0.5 s unless a test sets it: these tests check how the host
        # reacts (a silent rig, late or lost samples, a limit, a signal), and the product's
        # 50 ms default tripped first when the host stalled longer on a loaded machine (CI,
        # random order seed 809378: "watchdog tripped ... at sample 650", 0.35 s before the
        # silent fault). The watchdog itself: tests/test_virtual_rig.py, tests/test_backends.py
        if "--watchdog" not in args:
            args = ("--watchdog", "0.5", *args)
        self.log = tmp / f"rig_{next(_RIGS)}.csv"
        self.capture = self.log.with_suffix(".wire.txt")
        self.listen = listen or "udp://127.0.0.1:0"
        self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", self.listen,
                                      "--log", str(self.log), "--capture", str(self.capture), "--once", *args],
                                     env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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

    def commands(self) -> list[tuple[float, int, int, int]]:
        """Every DAT_input_output the rig received, from its capture: (s, dac_code, enable,
        command_for), decoded here by hand (type u8, seq u16, data_id u16, i32, u8, u32)."""
        out = []
        for line in self.capture.read_text().splitlines():
            t, direction, data = line.split("  ", 2)
            pdu = bytes.fromhex(data)
            if direction == "M->S" and pdu[0] == 0xF0 and len(pdu) == 14:
                _, _, data_id, code, enable, command_for = struct.unpack("<BHHiBI", pdu)
                out.append((float(t), code, enable, command_for))
        return out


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
    """The safe state where it matters: the last commands that reached the rig (its capture
    of the wire) were 0 V with the amplifier off, and its own record says it was left so:
    the last command in force 0 V and disabled, no torque, and the status of the state it
    is in (the amplifier-enabled bit, 4, off). The wire is what shows the master's safe
    command: the rig goes safe on STC_stop by itself, so its record alone would pass
    whatever the master sent, and a rig that runs behind its clock (the delay fault) puts a
    command in force only after the stop."""
    rows = rig.records()
    last = rig.commands()[-3:]  # the safe command goes out three times on every way out
    on_the_wire = len(last) == 3 and all(code == 0 and enable == 0 for _, code, enable, _ in last)
    recorded = rows["dac_code"][-1] == 0 and rows["enable"][-1] == 0 and rows["torque"][-1] == 0.0 \
        and int(rows["status"][-1]) & 4 == 0 and rows["sent"][-1] == 0
    return on_the_wire and recorded


def one_line(stderr: str, must: str) -> None:
    errors = [ln for ln in stderr.splitlines() if ln.startswith("cosim: failed") or ln.startswith("cosim: error")]
    assert len(errors) == 1 and must in errors[0] and "Traceback" not in stderr, stderr


# -- the closed loop on the rig --------------------------------------------------------------
@pytest.mark.slow
def test_hil_over_udp_tracks_like_the_simulation(system, rig_factory, tmp_path):
    # 10 s at 1 kHz on loopback with the default policies (the stale-sample check on): not
    # stopped on the loaded machine; the measured tracking error over [5, 10] s against the
    # simulated run of the same scenario (S1, R1, ABFO, in process): within 2x (measured 1.0x)
    from orchestrator.study.runner import run_closed_loop

    # the rig's watchdog at 0.5 s: on a machine at load average 13 one of 20 runs stopped at
    # 0.8 s (host stalls reached 40 ms; bench/hil_bounds.py); tracking is what this test checks
    rig = rig_factory("--watchdog", "0.5")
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
    # residual integrates; the velocity residual is the first look). Measured with
    # bench/hil_bounds.py, 10 runs each, a machine shared at load average 11-20 on 2 cores:
    # velocity residual / rig velocity 0.03-0.35 in the 9 completed runs without (0.78 in one
    # that stopped at 0.8 s) and 0.07-0.40 (median 0.10) with a busy-loop process (5 % on a
    # quiet machine, earlier). It follows the host's
    # lateness (correlation 0.73 with the run's worst lateness, 0.25 with the miss count; no
    # sample was lost): the rig puts a command in force when it arrives, the shadow from the
    # sample it answers, so tens of ms of stall are torque at the wrong time. 0.5: 1.25x the
    # worst of 19 completed runs, and half of what a shadow that does not follow the rig gives
    # (1.0: the rig's velocity against a model at rest)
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
    (["hil", "SYSTEM", "--rig", "udp://256.1.1.1:9999"], "256.1.1.1 is not an IPv4 address"),
    (["hil", "SYSTEM", "--rig", "udp://nohost.invalid:9999"], "'nohost.invalid' does not resolve"),  # RFC 6761
    (["hil", "SYSTEM", "--rig", "udp://127.0.0.1:9999?baud=1"], "udp:// takes no options"),
    (["hil", "SYSTEM", "--rig", "serial:///dev/nonexistent-tty"], "cannot open"),
    (["hil", "SYSTEM", "--rig", "serial:///dev/null?baud=abc"], "baud='abc' is not a baud rate"),
    (["hil", "SYSTEM", "--rig", "labjack://ANY?watchdog=-1"], "watchdog='-1'"),
    (["hil", "SYSTEM", "--rig", "udp://127.0.0.1:9999", "--set", "controller.mode=3"], "oracle row"),
    (["rig", "--fault", "lag"], "lag takes a time"),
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


@pytest.mark.slow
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
    from hardware.rig import RIG_UUID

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
    # CFG_tunable_parameter (seq 1, param_id 1, pos 0, vr 0, uint8): the rig has no such
    # parameter: INVALID_VALUE_REFERENCE (0x2012), the very bytes DCPLib's example slave sends
    tunable = struct.pack("<BHBHHQB", 0x28, 1, 1, 1, 0, 0, 0)
    assert send(tunable) == [bytes.fromhex("b1 01 00 01 02 00 12 20")]
    # STC_run (seq 2) in CONFIGURATION is refused: RSP_nack, PDU not allowed in this state (0x1003)
    run = struct.pack("<BHBBq", 0x06, 2, 1, 1, 0)
    assert send(run) == [struct.pack("<BHBHH", 0xB1, 2, 1, 3, 0x1003)]
    # STC_prepare (seq 3) with the wrong state id (ALIVE): INVALID_STATE_ID (0x200D)
    assert send(struct.pack("<BHBB", 0x03, 3, 1, 0)) == [struct.pack("<BHBHH", 0xB1, 3, 1, 4, 0x200D)]
    # a wrong sequence id (7 instead of 4): INVALID_SEQUENCE_ID (0x2013), expecting 4
    assert send(struct.pack("<BHBB", 0x02, 7, 1, 1)) == [struct.pack("<BHBHH", 0xB1, 7, 1, 4, 0x2013)]
    # STC_do_step (seq 4): NRT only, NOT_SUPPORTED_PDU (0x4005), before the state check
    assert send(struct.pack("<BHBBI", 0x07, 4, 1, 1, 1)) == [struct.pack("<BHBHH", 0xB1, 4, 1, 5, 0x4005)]
    # INF_state (seq 5): RSP_state_ack with CONFIGURATION
    assert send(struct.pack("<BHB", 0x80, 5, 1)) == [struct.pack("<BHBB", 0xB2, 5, 1, 1)]
    # STC_deregister (seq 6, state CONFIGURATION): ack, then ALIVE; --once: the rig exits
    assert send(struct.pack("<BHBB", 0x02, 6, 1, 1)) == [ack(6), state(0)]
    assert rig.proc.wait(10) == 0


def test_a_foreign_dcp_slave_is_bad_input_before_anything_is_sent(system, tmp_path):
    # DCPLib's example slave (example/master/Example-Slave-Description.xml: outputs y,
    # inputs a, 10 ms) served by a DCP slave in its own process: one line naming what is
    # missing, exit 2, no traceback and no "sending the safe command failed" (nothing was
    # configured, nothing sent: the slave saw no datagram)
    dcpx = tmp_path / "Example-Slave-Description.dcpx"
    dcpx.write_text(EXAMPLE_SLAVE)  # its port: 8080, but the slave below takes one the system chose
    server = subprocess.Popen([sys.executable, "-c", SERVE_DESCRIPTION, str(dcpx)], env=ENV, cwd=ROOT,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        assert "serving" in line, line + server.stderr.read()
        dcpx.write_text(EXAMPLE_SLAVE.replace("8080", line.split()[-1]))  # where it serves, for the master
        r = hil(system, dcpx, tmp_path / "foreign.csv", "--stop-time", 1, timeout=60)
        out, err = server.communicate("stop\n", timeout=20)
    finally:
        if server.poll() is None:
            server.kill()
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr and "safe command" not in r.stderr, r.stderr
    assert "the DCP slave 'dcpslave' is not a ball-screw rig: it has no variable dac_code, enable, encoder_count, " \
           "status, rig_time_ns, sample, command_for, applied_for (it has y, a)" in lines[0]
    assert out.split() == ["received", "0"], (out, err)
    assert not (tmp_path / "foreign.csv").exists()


EXAMPLE_SLAVE = """<?xml version="1.0" encoding="UTF-8"?>
<dcpSlaveDescription dcpMajorVersion="1" dcpMinorVersion="0" dcpSlaveName="dcpslave"
    uuid="b5279485-720d-4542-9f29-bee4d9a75ef9">
  <OpMode><SoftRealTime/></OpMode>
  <TimeRes><Resolution numerator="1" denominator="100" fixed="true" recommended="true"/></TimeRes>
  <TransportProtocols>
    <UDP_IPv4>
      <Control host="127.0.0.1" port="8080"/>
      <DAT_input_output host="127.0.0.1"><AvailablePortRange from="2048" to="65535"/></DAT_input_output>
      <DAT_parameter host="127.0.0.1"><AvailablePortRange from="2048" to="65535"/></DAT_parameter>
    </UDP_IPv4>
  </TransportProtocols>
  <CapabilityFlags canAcceptConfigPdus="true" canHandleReset="true" canHandleVariableSteps="true"
      canMonitorHeartbeat="false" canProvideLogOnRequest="true" canProvideLogOnNotification="true"/>
  <Variables>
    <Variable name="y" valueReference="1"><Output><Float64 start="10.0"/></Output></Variable>
    <Variable name="a" valueReference="2"><Input><Float64 start="0"/></Input></Variable>
  </Variables>
</dcpSlaveDescription>
"""

SERVE_DESCRIPTION = """
import sys
from hardware.dcp import DcpSlave, SlaveDescription
from hardware.dcp.transport import UdpTransport
description = SlaveDescription.read(sys.argv[1])
slave = DcpSlave(description, UdpTransport((description.host, 0))).start()
print("serving on port", slave.transport.local_address[1], flush=True)
sys.stdin.readline()
slave.close()
print("received", slave.transport.stats.received, flush=True)
"""


# -- faults -------------------------------------------------------------------------------------
def test_stale_samples_stop_the_run_in_the_safe_state(system, rig_factory, tmp_path):
    # from 1 s each sample leaves the rig 3 ms later than the one before (--fault lag): the
    # controller would act on ever older measurements (without the check the loop went
    # unstable and only the velocity limit stopped it, 2 s later, with |q - q_d| 2.8 rad).
    # The newest sample is older than 5 ms from the second sample after the fault and the
    # run stops 50 ms later by the host's clock (sample_timeout), before the tracking error
    # grows (bound: 0.01 rad, the issue's; R1's own error is about 1e-4 rad)
    rig = rig_factory("--fault", "lag=3ms@1")
    out = tmp_path / "stale.csv"
    r = hil(system, rig.url, out, "--stop-time", 3)
    assert r.returncode == 1, r.stderr
    one_line(r.stderr, "stale samples")
    result = read(out)
    assert 1.0 <= result["time"][-1] < 1.5  # the rig's time: the fault is at 1 s, the stop a few samples after
    assert np.max(np.abs(result["plant.q"] - result["trajectory.q_d"])) < 0.01
    assert rig.proc.wait(10) == 0 and ends_safe(rig)
    rows = rig.records()
    assert np.max(np.abs(rows["q_true"] - np.interp(rows["time"], result["time"], result["trajectory.q_d"]))) < 0.01
    # the timing report of a failed run: printed, in meta.json and beside the output
    assert "rig timing:" in r.stdout and json.loads(sibling(out, "timing.json").read_text())["samples"] > 900
    assert json.loads(meta_path(out).read_text())["hardware"]["max_newest_age_ms"] > 5.0


def test_lost_samples_the_run_follows_the_rigs_clock(system, rig_factory, tmp_path):
    # from 1 s a twentieth of the samples are lost: the run's time is the rig's sample
    # number times the step, so every row's time is the rig's clock at that sample less
    # the first one's, the last row is at the stop time or the first sample after it, and
    # fewer rows than samples were recorded
    rig = rig_factory("--fault", "drop=0.05@1", "--seed", "5")
    out = tmp_path / "drop.csv"
    r = hil(system, rig.url, out, "--stop-time", 3)
    assert r.returncode == 0, r.stderr
    result = read(out)
    rig_time = result["plant.rig_time"] - result["plant.rig_time"][0]
    np.testing.assert_allclose(result["time"], rig_time, rtol=0, atol=1e-9)
    lost = int(result["plant.lost"][-1])
    assert 3.0 <= result["time"][-1] < 3.0 + 0.011  # at most 10 in a row are lost (max_lost)
    assert 50 <= lost <= 200 and len(result) == 3001 + round((result["time"][-1] - 3.0) * 1e3) - lost
    meta = json.loads(meta_path(out).read_text())
    assert meta["stop_reached"] == pytest.approx(result["time"][-1], abs=1e-9) and meta["hardware"]["lost"] == lost
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_a_constant_delay_is_late_not_stale(system, rig_factory, tmp_path):
    # --fault delay=3ms: every sample 3 ms late, constant, the rig still samples on time:
    # below the 5 ms bound the samples are not stale, but no command can be in force at
    # the next sample (it leaves 3 ms after that sample's instant): missed deadlines
    rig = rig_factory("--fault", "delay=3ms@1")
    out = tmp_path / "delay.csv"
    r = hil(system, rig.url, out, "--stop-time", 2)
    assert r.returncode == 0, r.stderr
    result = read(out)
    assert len(result) == 2001 and result["plant.misses"][-1] >= 900  # (nearly) every one from 1 s
    # lateness is arrival at the host against the rig's clock, zero at the earliest: a busy
    # core holds the host or the rig up by milliseconds (the median after the fault was 5.8
    # ms with the suite's other worker busy) and moves the zero, so the delay shows in the
    # low quantile against the same quantile before the fault. Measured, 10th percentile
    # after less before: 2.1-2.2 ms quiet, 2.2-2.4 ms beside a busy loop on the other core
    # (below the 3 ms: the zero is the earliest arrival of the run, itself a little late)
    before = result["plant.lateness"][(result["time"] > 0.1) & (result["time"] < 1.0)]
    late = result["plant.lateness"][result["time"] > 1.01]
    assert np.percentile(late, 10) - np.percentile(before, 10) > 1.5e-3
    assert rig.proc.wait(10) == 0 and ends_safe(rig)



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
    assert json.loads(sibling(out, "timing.json").read_text())["samples"] >= 900  # the report of the way out
    assert rig.proc.wait(10) == 17
    # the rig itself recorded up to its death (it could not do more: a crash)
    assert 0.9 <= rig.records()["time"][-1] <= 1.1


def test_a_rig_that_falls_silent_gets_the_safe_command(system, rig_factory, tmp_path):
    # from 1 s the rig sends nothing (the link is lost one way, the rig still listens): the
    # host's watchdog (50 ms without a sample) stops the run; the safe command still
    # reaches the rig, which is left at 0 V with the amplifier off
    rig = rig_factory("--fault", "silent@1")
    out = tmp_path / "silent.csv"
    r = hil(system, rig.url, out, "--stop-time", 3)
    assert r.returncode == 1
    one_line(r.stderr, "stopped answering")
    assert 0.9 <= read(out)["time"][-1] <= 1.1  # the last sample the rig sent, on its clock
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_replies_later_than_the_deadline(system, rig_factory, tmp_path):
    # from 1 s every sample comes 2 ms late: every command misses its deadline; the run
    # stops after 300 in a row, 0.3 s later. The machine's own jitter must not get there
    # first: bench/hil_bounds.py, 10 clean 10 s runs each, machine shared at load average
    # 11-20 on 2 cores: the longest streak of misses was 3-62 (median 49) without and 2-103
    # (median 8) with a busy-loop process, and up to 71 in the second before the fault (a
    # host stall, then the queued samples answered late one after the other); 300 is 3x the
    # worst and still stops inside the 1.5 s below (the abort policy, which stops at the first
    # miss, is tested with a fake device in test_adapter.py)
    rig = rig_factory("--fault", "delay=2ms@1")
    out = tmp_path / "late.csv"
    r = hil(system, rig.url, out, "--stop-time", 5, "--set", "plant.max_misses=300")
    assert r.returncode == 1
    one_line(r.stderr, "deadline missed")
    result = read(out)
    assert 1.0 <= result["time"][-1] <= 1.5
    # 2 ms a tick for 0.3 s: the rig is ~150 ticks behind its clock when the safe command comes
    # (the master's safe command on the wire after a late reply: tests/test_backends.py)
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


@pytest.mark.slow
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
    # a failed run's timing report: printed and beside the output, as meta.json's hardware
    timing = json.loads(sibling(out, "timing.json").read_text())
    assert "rig timing:" in r.stdout and timing == json.loads(meta_path(out).read_text())["hardware"]
    assert timing["samples"] == len(result)  # each recorded sample answered; the one past the limit stopped the run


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
    out_text, err = p.communicate(timeout=30)
    assert p.returncode == status, err
    assert "safe state" in err and "Traceback" not in err
    assert "rig timing:" in out_text and sibling(out, "timing.json").is_file()
    assert 0.2 < read(out)["time"][-1] < 19.0
    assert json.loads(meta_path(out).read_text())["status"] == "interrupted"
    assert rig.proc.wait(10) == 0 and ends_safe(rig)


def test_no_rig_at_the_address_is_bad_input(system, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # held: no rig can take the port meanwhile
        silent.bind(("127.0.0.1", 0))
        r = hil(system, f"udp://127.0.0.1:{silent.getsockname()[1]}", tmp_path / "none.csv", "--stop-time", 1,
                timeout=60)
    assert r.returncode == 2
    one_line(r.stderr, "no DCP rig answers")
