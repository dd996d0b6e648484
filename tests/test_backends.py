"""The DCP backend (hardware/backends.py) in a whole HIL run in this process against the virtual
rig in its own, over UDP on loopback: the safe command on every way out of a run, read on the
wire (every datagram the master sent, decoded here by hand from hardware/PROTOCOL.md 3.5) and
in the rig's own record. The safe state (0 V, amplifier off) is the one behaviour that must
never regress; the rig process tests (tests/test_hil.py) check the same record after
signals, a killed rig and the other faults."""
from __future__ import annotations

import os
import select
import struct
import subprocess
import sys
from pathlib import Path

import pytest

import hardware.backends
from hardware.backends import DcpBackend
from hardware.rig import rig_description
from hardware.dcp.transport import UdpTransport
from hardware.hil import run_hil
from orchestrator.cosim.errors import CosimError

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))

DAT_INPUT_OUTPUT, STC_STOP = 0xF0, 0x09


class Wire:
    """The master's transmit hook: keeps every datagram, drops none."""

    def __init__(self):
        self.sent: list[bytes] = []

    def __call__(self, pdu: bytes) -> bool:
        self.sent.append(bytes(pdu))
        return True

    def commands(self) -> list[tuple[int, int, int]]:
        """(dac_code int32, enable uint8, command_for uint32) of every DAT_input_output, in order."""
        return [struct.unpack_from("<iBI", p, 5) for p in self.sent if p[0] == DAT_INPUT_OUTPUT]

    def types_after_last_command(self) -> list[int]:
        last = max(i for i, p in enumerate(self.sent) if p[0] == DAT_INPUT_OUTPUT)
        return [p[0] for p in self.sent[last + 1:]]


@pytest.fixture
def rig_run(system, tmp_path, monkeypatch):
    """run(*faults, overrun=, overrides=) -> (wire, rig log rows, error or None): a 1 s HIL run of the
    shipped system in this process (the master, the adapter, the DCP backend) on the virtual
    rig in its own process (`cosim rig`, watchdog 1 s: this process is not real-time)."""
    from fmpy.util import read_csv

    def run(*faults, overrun="warn", overrides=None):
        log = tmp_path / f"rig{len(list(tmp_path.glob('rig*.csv')))}.csv"
        rig = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", "udp://127.0.0.1:0", "--once",
                                "--watchdog", "1", "--log", str(log), *[f"--fault={f}" for f in faults]],
                               env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            ready, _, _ = select.select([rig.stdout], [], [], 30)
            line = rig.stdout.readline() if ready else ""
            assert "listening on udp://127.0.0.1:" in line, line
            url = line.split("listening on ", 1)[1].split(" (")[0]
            port = int(url.rsplit(":", 1)[1])
            wire = Wire()
            backend = DcpBackend(url, rig_description("127.0.0.1", port), slave_address=("127.0.0.1", port),
                                 transport=UdpTransport(("127.0.0.1", 0), tx_filter=wire))
            monkeypatch.setattr(hardware.backends, "open_backend", lambda _: backend)
            error = None
            try:
                run_hil(system, url, stop_time=1.0, parameter_sets=["ABFO"], overrun=overrun, priority=None,
                        overrides=overrides, warn=lambda text: None)
            except CosimError as exc:
                error = exc
            assert rig.wait(20) == 0  # --once: it left after the master deregistered
        finally:
            if rig.poll() is None:
                rig.kill()
                rig.wait()
        return wire, read_csv(str(log)), error

    return run


# This process is not real time: on a loaded machine its replies come late, and R1's motion
# with replies late by a few periods ran away (the velocity limit at 0.4-0.6 s, three times of
# three). The runs that must not stop hold the axis still (amplitude 0: still enabled, still
# commanded every sample); the soft limit stops R1 at 0.16 s, before that could happen.
STILL = {"trajectory.amplitude": 0.0}
ANY_LOSS = {"plant.max_lost": 0, "plant.max_misses": 0}  # a stall here overflows the socket: not a way out tested


@pytest.mark.parametrize("faults, overrun, overrides, failure", [
    ((), "hold", {**STILL, **ANY_LOSS}, None),                    # the run completes
    ((), "hold", {"plant.q_limit": 0.01}, "position limit"),      # the adapter's soft limit (R1 reaches 0.05 rad)
    (("silent@0.3",), "hold", {**STILL, **ANY_LOSS}, "stopped answering"),  # the link is lost, the rig stays up
    (("delay=2ms@0.3",), "abort", STILL, "deadline missed"),      # a late reply under the abort policy
], ids=["completed", "soft limit", "link lost", "deadline abort"])
def test_every_way_out_ends_with_the_safe_command_on_the_wire_and_in_the_rigs_record(
        rig_run, faults, overrun, overrides, failure):
    wire, rows, error = rig_run(*faults, overrun=overrun, overrides=overrides)
    assert (error is None) if failure is None else (failure in str(error)), error
    commands = wire.commands()
    driving = [i for i, (code, enable, _) in enumerate(commands) if enable]
    assert driving, "the run never enabled the amplifier"
    # on the wire: after the last command that enabled the amplifier, only safe commands,
    # at least one, and the last datagram of data the master sent is one (then STC_stop)
    tail = commands[driving[-1] + 1:]
    assert tail and all(code == 0 and enable == 0 for code, enable, _ in tail), tail
    assert STC_STOP in wire.types_after_last_command()
    # in the rig's record: the last tick (sent = 1) had the master's safe command in force,
    # and the rig's own safe state closes the record
    ticks = rows[rows["sent"] == 1]
    assert ticks["enable"][-1] == 0 and ticks["dac_code"][-1] == 0, (rows[-8:], commands[-6:])
    assert rows["enable"][-1] == 0 and rows["dac_code"][-1] == 0 and rows["torque"][-1] == 0.0
