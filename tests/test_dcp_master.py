"""DCP master against the DCP slave: UDP on 127.0.0.1 and a serial link over a pty."""
from __future__ import annotations

import dataclasses
import os
import random
import time
import uuid

import pytest

from hardware.dcp.constants import ErrorCode, State
from hardware.rig import RigStatus, rig_description
from hardware.dcp.errors import DcpError, DcpSlaveFault, DcpTimeout
from hardware.dcp.master import DcpMaster
from hardware.dcp.pdu import CfgTimeRes, StcRegister
from hardware.dcp.serial_link import SerialTransport, encode_frame
from hardware.dcp.slave import DcpSlave
from hardware.dcp.transport import UdpTransport

MASK32 = 0xFFFFFFFF


class EchoRig(DcpSlave):
    """encoder_count follows dac_code, sample and rig_time_ns follow the slave's clock."""

    def __init__(self, *args, fail_in: str | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.calls: list = []
        self.fail_in = fail_in
        self._running_ticks = 0

    def step(self):
        self.set("sample", self.tick & MASK32)
        self.set("rig_time_ns", self.tick * 1_000_000)
        self.set("encoder_count", self.get("dac_code") & MASK32)
        self.set("status", RigStatus.AMPLIFIER_ENABLED if self.get("enable") else 0)
        if self.fail_in == "step" and self.state == State.RUNNING:
            self._running_ticks += 1
            if self._running_ticks == 20:
                raise RuntimeError("injected amplifier fault")

    def on_stop(self):
        self.calls.append("stop")

    def safe_state(self):
        self.calls.append("safe_state")


def drop_dat(seqs: set[int]):
    """tx_filter dropping the DAT_input_output PDUs with these pdu_seq_ids."""

    def keep(pdu: bytes) -> bool:
        return not (pdu[0] == 0xF0 and (pdu[1] | pdu[2] << 8) in seqs)

    return keep


@pytest.fixture
def make_pair():
    """make_pair(slave_kwargs, master_kwargs) -> (slave, master) over UDP on loopback."""
    made = []

    def make(*, slave_filter=None, master_filter=None, description=None, timeout=1.0,
             **slave_kwargs):
        transport = UdpTransport(("127.0.0.1", 0), tx_filter=slave_filter)
        port = transport.local_address[1]
        rig = rig_description("127.0.0.1", port)
        slave = EchoRig(rig, transport, **slave_kwargs).start()
        master = DcpMaster(("127.0.0.1", port), ("127.0.0.1", 0), description or rig,
                           timeout=timeout,
                           transport=UdpTransport(("127.0.0.1", 0), tx_filter=master_filter))
        made.append((slave, master))
        return slave, master

    yield make
    for slave, master in made:
        master.close()
        slave.close()


def exchange(master: DcpMaster, n: int, start: int = 0) -> list[tuple[int, dict]]:
    """n steps of the HIL loop: wait for a sample, answer with inputs."""
    samples = []
    for k in range(start, start + n):
        seq, y = master.receive_outputs(timeout=0.5)
        master.send_inputs({"dac_code": k, "enable": 1, "command_for": k})
        samples.append((seq, y))
    return samples


def drain(master: DcpMaster) -> None:
    """Forget the samples received so far, those still in the socket included (on a busy
    machine a slave's last samples before it closed may wait there)."""
    master.poll()
    while master.pending_outputs:
        master.receive_outputs()
        master.poll()


def test_full_sequence_and_1000_exchanges_at_1khz(make_pair):
    slave, master = make_pair()
    master.start_up()
    assert master.state == State.RUNNING and slave.state == State.RUNNING
    assert master.pending_outputs >= 2      # STC_send_outputs and the SYNCHRONIZED tick
    drain(master)
    t0 = time.perf_counter()
    samples = exchange(master, 1000)
    elapsed = time.perf_counter() - t0
    assert 0.9 < elapsed < 3.0, elapsed     # the slave's 1 kHz clock sets the pace
    seqs = [s for s, _ in samples]
    assert seqs == list(range(seqs[0], seqs[0] + 1000))
    assert master.stats.lost == 0 and master.stats.stale == 0
    ticks = [y["sample"] for _, y in samples]
    assert all(b > a for a, b in zip(ticks, ticks[1:]))
    assert all(y["rig_time_ns"] == y["sample"] * 1_000_000 for _, y in samples)
    echoes = [y["encoder_count"] for _, y in samples]
    assert echoes == sorted(echoes) and echoes[-1] >= 990          # inputs made it back
    assert samples[-1][1]["status"] == RigStatus.AMPLIFIER_ENABLED
    master.shut_down()
    assert master.state == State.ALIVE and slave.state == State.ALIVE
    assert slave.calls == ["stop", "safe_state", "safe_state"]
    assert slave.stats.dat_received >= 1000 and slave.stats.dat_missed == 0
    assert master.stats.nacks == 0 and master.stats.timeouts == 0


def test_lost_samples_are_detected_by_sequence_id(make_pair):
    slave, master = make_pair(slave_filter=drop_dat({100, 101, 102, 400}),
                              master_filter=drop_dat({50, 51}))
    master.start_up()
    drain(master)
    seq = -1
    k = 0
    while seq < 500:
        seq, _ = master.receive_outputs(timeout=0.5)
        master.send_inputs({"dac_code": k, "enable": 1, "command_for": k})
        k += 1
    assert master.stats.lost == 4           # samples 100, 101, 102, 400
    assert slave.stats.dat_missed == 2      # inputs 50, 51
    assert slave.transport.stats.tx_dropped == 4
    master.shut_down()


def test_a_slave_that_stops_answering_gives_dcp_timeout(make_pair):
    dead = False
    slave, master = make_pair(slave_filter=lambda pdu: not dead, timeout=0.3)
    master.start_up()
    dead = True
    time.sleep(0.01)
    drain(master)
    t0 = time.monotonic()
    with pytest.raises(DcpTimeout) as info:
        master.stop()
    elapsed = time.monotonic() - t0
    assert 0.3 <= elapsed < 0.8, elapsed
    message = str(info.value)
    assert f"127.0.0.1:{slave.transport.local_address[1]}" in message
    assert "STC_stop" in message and "0.3 s" in message
    with pytest.raises(DcpTimeout, match="DAT_input_output data_id=2 within 0.2 s"):
        master.receive_outputs(timeout=0.2)
    assert master.stats.timeouts == 2
    slave.close()                           # the slave's own way out: safe state
    assert slave.calls[-1] == "safe_state"


def test_a_dead_slave_process_gives_dcp_timeout(make_pair):
    slave, master = make_pair(timeout=0.25)
    master.start_up()
    slave.close()
    time.sleep(0.05)  # its last datagrams reach the socket (the machine may be loaded)
    drain(master)
    t0 = time.monotonic()
    with pytest.raises(DcpTimeout):
        master.receive_outputs()
    with pytest.raises(DcpTimeout, match="STC_stop"):
        master.stop()
    assert time.monotonic() - t0 < 1.0


def test_nack_raises_dcp_error_with_the_code(make_pair):
    slave, master = make_pair()
    impostor = DcpMaster(master.slave_address, ("127.0.0.1", 0), dataclasses.replace(
        master.description, uuid=uuid.UUID("00000000-0000-4000-8000-000000000000")))
    try:
        with pytest.raises(DcpError) as info:
            impostor.register()
        assert info.value.error_code == ErrorCode.INVALID_UUID
        assert isinstance(info.value.pdu, StcRegister)
        assert "refused STC_register: RSP_nack INVALID_UUID (0x2011)" in str(info.value)
    finally:
        impostor.close()
    master.register()
    with pytest.raises(DcpError) as info:
        master.send_configuration(time_res=(1, 100))
    assert info.value.error_code == ErrorCode.INVALID_TIME_RESOLUTION
    assert isinstance(info.value.pdu, CfgTimeRes)
    # the refused request used up its sequence id on both sides: carry on
    master.send_configuration()
    master.prepare()
    master.configure()
    assert master.state == State.CONFIGURED
    with pytest.raises(DcpError) as info:      # no STC_deregister in CONFIGURED
        master.deregister()
    assert info.value.error_code == ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
    master.shut_down()
    assert master.state == State.ALIVE


def test_a_slave_fault_is_reported(make_pair):
    slave, master = make_pair(fail_in="step")
    master.start_up()
    with pytest.raises(DcpSlaveFault) as info:
        exchange(master, 200)
    assert info.value.state in (State.ERROR_HANDLING, State.ERROR_RESOLVED)
    assert "ERROR_" in str(info.value)
    with pytest.raises(DcpSlaveFault):
        master.send_inputs({"dac_code": 0, "enable": 0, "command_for": 0})
    assert master.query_state() == State.ERROR_RESOLVED
    assert master.query_error() == ErrorCode.PROTOCOL_ERROR_GENERIC
    assert slave.calls == ["safe_state"]
    master.shut_down()                        # deregister from ERROR_RESOLVED
    assert master.state == State.ALIVE and master.fault is None
    assert slave.calls == ["safe_state", "safe_state"]


def test_master_misuse_is_reported(make_pair):
    slave, master = make_pair()
    with pytest.raises(DcpError, match="call send_configuration"):
        master.send_inputs([0, 0, 0])
    with pytest.raises(ValueError, match="dcp_id must be 1..255"):
        DcpMaster(None, ("127.0.0.1", 0), master.description, dcp_id=0)
    master.register()
    master.send_configuration(inputs=["dac_code"], outputs=["sample"])
    with pytest.raises(ValueError, match="is outside"):
        master.send_inputs({"dac_code": 2**31})
    with pytest.raises(KeyError, match="no variable 'speed'"):
        master.send_inputs({"speed": 1})
    master.shut_down()


def test_serial_link_over_a_pty_with_corruption():
    master_fd, slave_fd = os.openpty()
    path = os.ttyname(slave_fd)
    slave_link = SerialTransport(path)        # by path, as a real /dev/ttyACM0
    os.close(slave_fd)
    master_link = SerialTransport(master_fd)
    rig = rig_description("127.0.0.1", 9)    # the address is unused on a serial link
    # the watchdog at 1 s: what it checks below is that the corruption did not cut the commands
    # off, not this process's scheduling (at 50 ms it tripped once on a loaded machine)
    slave = EchoRig(rig, slave_link, watchdog_steps=1000).start()
    master = DcpMaster(None, None, rig, transport=master_link)
    try:
        master.start_up()
        assert master.state == State.RUNNING
        drain(master)
        exchange(master, 300)
        rng = random.Random(5)
        # master -> slave: garbage between delimiters, then a good frame with one bad bit
        frame = bytearray(encode_frame(bytes.fromhex("f0 2c 01 01 00 00 00 00 00 01")))
        frame[rng.randrange(1, len(frame) - 1)] ^= 0x01
        master_link.write_bytes(b"\x00\x07\x55\x00" + bytes(frame))
        # slave -> master: garbage from the other end (between the slave's frames)
        slave_link.write_bytes(b"\x00\x09\x11\x22\x33\x00")
        samples = exchange(master, 300, start=300)
        assert samples[-1][1]["encoder_count"] >= 590          # the link kept working
        assert slave_link.decoder.dropped >= 2
        assert slave_link.decoder.cobs_errors + slave_link.decoder.crc_errors >= 2
        assert master_link.decoder.dropped >= 1
        assert master_link.stats.rx_discarded == master_link.decoder.dropped
        assert master.stats.lost <= 1 and slave.stats.watchdog_trips == 0
        master.shut_down()
        assert master.state == State.ALIVE and slave.state == State.ALIVE
        assert slave.calls == ["stop", "safe_state", "safe_state"]
    finally:
        slave.close()
        master.close()
