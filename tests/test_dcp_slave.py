"""DCP slave conformance, with raw UDP datagrams on 127.0.0.1.

The requests are packed here with struct from the DCP layouts (not with the package's
encoder) and every reply is compared byte by byte with a hand-written expectation.
The expected behaviour is DCPLib's (AbstractDcpManagerSlave): RSP_ack first, then one
NTF_state_changed per state entered; RSP_nack(resp_seq_id, sender, exp_seq_id,
error_code); PDUs for another receiver and unknown type ids are dropped unanswered.
"""
from __future__ import annotations

import dataclasses
import ipaddress
import multiprocessing
import socket
import struct
import time

import pytest

from hardware.dcp.constants import ErrorCode, State
from hardware.rig import RIG_UUID, rig_description
from hardware.dcp.slave import DcpSlave
from hardware.dcp.transport import UdpTransport

MASK32 = 0xFFFFFFFF


class RecordingRig(DcpSlave):
    """Echo rig: encoder_count follows dac_code, sample counts ticks; records the hooks."""

    def __init__(self, *args, fail_in: str | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.calls: list = []
        self.inputs: list = []
        self.fail_in = fail_in
        self.watchdog_at: float | None = None
        self._running_ticks = 0

    def _maybe_fail(self, where: str) -> None:
        if self.fail_in == where:
            raise RuntimeError(f"injected failure in {where}")

    def on_configure(self, config):
        self.calls.append("configure")
        self.config = config
        self._maybe_fail("configure")

    def on_initialize(self):
        self.calls.append("initialize")
        self.set("encoder_count", 0x01020304)
        self.set("status", 0xABCD)

    def on_run(self, start_time):
        self.calls.append(("run", start_time))

    def on_inputs(self, data_id, values):
        self.inputs.append((data_id, dict(values)))

    def step(self):
        self.set("sample", self.tick & MASK32)
        self.set("encoder_count", self.get("dac_code") & MASK32)
        if self.fail_in == "step" and self.state == State.RUNNING:
            self._running_ticks += 1
            if self._running_ticks == 3:
                raise RuntimeError("injected failure in step")

    def on_stop(self):
        self.calls.append("stop")

    def on_watchdog(self):
        self.watchdog_at = time.monotonic()
        self.calls.append("watchdog")

    def safe_state(self):
        self.calls.append("safe_state")


# --- raw requests, packed by hand ------------------------------------------------------

def h(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


def register(seq=0, receiver=1, state=0, uuid=RIG_UUID.bytes, op_mode=1, major=1, minor=0):
    return struct.pack("<BHBB16sBBB", 0x01, seq, receiver, state, uuid, op_mode, major, minor)


def stc(type_id, seq, state, receiver=1):
    return struct.pack("<BHBB", type_id, seq, receiver, state)


def run(seq, state, start_time=0):
    return struct.pack("<BHBBq", 0x06, seq, 1, state, start_time)


def time_res(seq, numerator, denominator):
    return struct.pack("<BHBII", 0x20, seq, 1, numerator, denominator)


def steps(seq, n, data_id):
    return struct.pack("<BHBIH", 0x21, seq, 1, n, data_id)


def scope(seq, data_id, value=0):
    return struct.pack("<BHBHB", 0x2B, seq, 1, data_id, value)


def cfg_input(seq, data_id, pos, vr, data_type):
    return struct.pack("<BHBHHQB", 0x22, seq, 1, data_id, pos, vr, data_type)


def cfg_output(seq, data_id, pos, vr):
    return struct.pack("<BHBHHQ", 0x23, seq, 1, data_id, pos, vr)


def network(type_id, seq, data_id, port, ip="127.0.0.1", transport=0):
    return struct.pack("<BHBHBHI", type_id, seq, 1, data_id, transport, port,
                       int(ipaddress.IPv4Address(ip)))


def dat(seq, data_id, payload):
    return struct.pack("<BHH", 0xF0, seq, data_id) + payload


def ack(seq):
    return f"b0 {seq & 0xFF:02x} {seq >> 8:02x} 01"


def nack(seq, exp, code, sender=1):
    return (f"b1 {seq & 0xFF:02x} {seq >> 8:02x} {sender:02x} {exp & 0xFF:02x} {exp >> 8:02x} "
            f"{code & 0xFF:02x} {code >> 8:02x}")


def ntf(state):
    return f"e0 01 {state:02x}"


def rig_outputs(encoder, status, rig_time, sample):
    return struct.pack("<IHQI", encoder, status, rig_time, sample)


class Client:
    """A raw UDP peer standing in for the master."""

    def __init__(self, slave_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.slave = ("127.0.0.1", slave_port)
        self.dat: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.slave)

    def recv(self, timeout: float = 1.0) -> bytes:
        self.sock.settimeout(timeout)
        data, peer = self.sock.recvfrom(2048)
        assert peer == self.slave
        return data

    def recv_control(self, timeout: float = 1.0) -> bytes:
        """The next datagram that is not a DAT_input_output (those are kept in .dat)."""
        deadline = time.monotonic() + timeout
        while True:
            data = self.recv(max(1e-3, deadline - time.monotonic()))
            if data[0] != 0xF0:
                return data
            self.dat.append(data)

    def expect(self, *expected: str) -> None:
        for text in expected:
            assert self.recv_control().hex(" ") == h(text).hex(" ")

    def expect_nothing(self, wait: float = 0.1) -> None:
        try:
            data = self.recv_control(wait)
        except socket.timeout:
            return
        raise AssertionError(f"unexpected reply {data.hex(' ')}")

    def request(self, data: bytes, *expected: str) -> None:
        self.send(data)
        self.expect(*expected)

    def drain(self) -> None:
        """Forget what has arrived so far (e.g. DAT sent before the moment a test looks at)."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(2048)
        except BlockingIOError:
            pass
        finally:
            self.sock.setblocking(True)
        self.dat.clear()

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def make_rig():
    """make_rig(**kwargs) -> (slave, client): a RecordingRig serving in a thread."""
    made = []

    def make(description=None, **kwargs):
        transport = UdpTransport(("127.0.0.1", 0))
        port = transport.local_address[1]
        slave = RecordingRig(description or rig_description("127.0.0.1", port), transport,
                             **kwargs).start()
        client = Client(port)
        made.append((slave, client))
        return slave, client

    yield make
    for slave, client in made:
        slave.close()
        client.close()


def configure(client: Client, slave_port: int) -> int:
    """STC_register and the CFG_* of the rig; returns the next pdu_seq_id."""
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    requests = [time_res(1, 1, 1000), steps(2, 1, 2), scope(3, 1), scope(4, 2),
                cfg_input(5, 1, 0, 1, 6), cfg_input(6, 1, 1, 2, 0),     # dac_code, enable
                cfg_output(7, 2, 0, 3), cfg_output(8, 2, 1, 4),         # encoder, status
                cfg_output(9, 2, 2, 5), cfg_output(10, 2, 3, 6),        # rig_time, sample
                network(0x26, 11, 1, slave_port), network(0x25, 12, 2, client.port)]
    for seq, data in enumerate(requests, start=1):
        client.request(data, ack(seq))
    return 13


def full_sequence(client: Client, slave_port: int) -> None:
    """register .. deregister, every reply checked byte by byte."""
    seq = configure(client, slave_port)
    client.request(stc(0x03, seq, State.CONFIGURATION), ack(seq), ntf(State.PREPARING),
                   ntf(State.PREPARED))
    client.request(stc(0x04, seq + 1, State.PREPARED), ack(seq + 1), ntf(State.CONFIGURING),
                   ntf(State.CONFIGURED))
    client.request(stc(0x05, seq + 2, State.CONFIGURED), ack(seq + 2),
                   ntf(State.INITIALIZING), ntf(State.INITIALIZED))
    # STC_send_outputs: the initialization-scope outputs as DAT seq 0, back to CONFIGURED
    client.send(stc(0x08, seq + 3, State.INITIALIZED))
    got = [client.recv() for _ in range(4)]
    assert got == [h(ack(seq + 3)), h(ntf(State.SENDING_I)),
                   dat(0, 2, rig_outputs(0x01020304, 0xABCD, 0, 0)), h(ntf(State.CONFIGURED))]
    # STC_run from CONFIGURED: SYNCHRONIZING, first tick (DAT seq 1), SYNCHRONIZED
    client.send(run(seq + 4, State.CONFIGURED))
    got = [client.recv() for _ in range(4)]
    assert got == [h(ack(seq + 4)), h(ntf(State.SYNCHRONIZING)),
                   dat(1, 2, rig_outputs(0, 0xABCD, 0, 0)), h(ntf(State.SYNCHRONIZED))]
    client.request(run(seq + 5, State.SYNCHRONIZED), ack(seq + 5), ntf(State.RUNNING))
    # inputs: dac_code -2, enable 1 -> the echo appears in encoder_count
    client.send(dat(0, 1, struct.pack("<iB", -2, 1)))
    deadline = time.monotonic() + 1.0
    while True:
        data = client.recv()
        assert data[0] == 0xF0 and data[3:5] == b"\x02\x00"
        if struct.unpack_from("<I", data, 5)[0] == 0xFFFFFFFE:
            break
        assert time.monotonic() < deadline, "the input never reached the outputs"
    # the sample counter advances by one per tick, the DAT seq by one per PDU
    a, b = client.recv(), client.recv()
    assert struct.unpack_from("<H", b, 1)[0] == (struct.unpack_from("<H", a, 1)[0] + 1)
    assert struct.unpack_from("<I", b, 19)[0] - struct.unpack_from("<I", a, 19)[0] >= 1
    client.request(stc(0x09, seq + 6, State.RUNNING), ack(seq + 6), ntf(State.STOPPING),
                   ntf(State.STOPPED))
    client.expect_nothing(0.05)
    client.dat.clear()
    client.request(stc(0x02, seq + 7, State.STOPPED), ack(seq + 7), ntf(State.ALIVE))
    client.expect_nothing(0.05)
    assert client.dat == []  # nothing after STOPPED


def test_full_sequence_in_a_thread(make_rig):
    slave, client = make_rig()
    full_sequence(client, client.slave[1])
    assert slave.calls == ["configure", "initialize", ("run", 0), "stop", "safe_state",
                           "safe_state"]
    assert slave.inputs == [(1, {1: -2, 2: 1})]
    assert slave.state == State.ALIVE and slave.dcp_id == 0
    cfg = slave.config
    assert (cfg.dcp_id, cfg.time_res, dict(cfg.steps)) == (1, (1, 1000), {2: 1})
    assert cfg.targets == {2: ("127.0.0.1", client.port)}
    assert slave.stats.nacks == 0 and slave.stats.dropped == 0


def _serve_in_child(conn) -> None:
    transport = UdpTransport(("127.0.0.1", 0))
    port = transport.local_address[1]
    slave = RecordingRig(rig_description("127.0.0.1", port), transport).start()
    conn.send(port)
    conn.recv()  # "close"
    slave.close()
    conn.send(slave.calls)


def test_full_sequence_in_a_separate_process():
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    process = ctx.Process(target=_serve_in_child, args=(child,), daemon=True)
    process.start()
    try:
        assert parent.poll(8.0), "the slave process did not start"
        port = parent.recv()
        client = Client(port)
        try:
            full_sequence(client, port)
        finally:
            client.close()
        parent.send("close")
        assert parent.poll(5.0)
        calls = parent.recv()
    finally:
        process.join(5.0)
        if process.is_alive():
            process.kill()
    assert calls == ["configure", "initialize", ("run", 0), "stop", "safe_state",
                     "safe_state", "safe_state"]  # stop, deregister, close
    assert process.exitcode == 0


# --- refusals --------------------------------------------------------------------------

def test_pdus_out_of_state_are_nacked(make_rig):
    slave, client = make_rig()
    P = ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
    # ALIVE: only STC_register and INF_state; no id yet (sender 0), expects seq 1
    client.request(stc(0x03, 0, State.ALIVE), nack(0, 1, P, sender=0))
    client.request(time_res(0, 1, 1000), nack(0, 1, P, sender=0))
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    # CONFIGURATION: no STC_configure, STC_stop, STC_run, STC_register
    client.request(stc(0x04, 1, State.CONFIGURATION), nack(1, 2, P))
    client.request(stc(0x09, 2, State.CONFIGURATION), nack(2, 3, P))
    client.request(run(3, State.CONFIGURATION), nack(3, 4, P))
    client.request(register(4, state=State.CONFIGURATION), nack(4, 5, P))
    assert slave.state == State.CONFIGURATION and slave.calls == []
    assert slave.stats.nacks == 6


def test_wrong_state_id_is_nacked(make_rig):
    slave, client = make_rig()
    seq = configure(client, client.slave[1])
    client.request(stc(0x03, seq, State.CONFIGURED), nack(seq, seq + 1,
                                                          ErrorCode.INVALID_STATE_ID))
    # the refused request used up its id: the same PDU with the next id goes through
    client.request(stc(0x03, seq + 1, State.CONFIGURATION), ack(seq + 1), ntf(State.PREPARING),
                   ntf(State.PREPARED))
    # STC_register with a wrong state_id: DCPLib answers with the requested id, seq + 1
    _, other = make_rig()
    other.request(register(7, receiver=3, state=State.RUNNING),
                  nack(7, 8, ErrorCode.INVALID_STATE_ID, sender=3))


def test_wrong_sequence_id_is_nacked_and_not_consumed(make_rig):
    slave, client = make_rig()
    client.request(register(100), ack(100), ntf(State.CONFIGURATION))
    client.request(time_res(105, 1, 1000), nack(105, 101, ErrorCode.INVALID_SEQUENCE_ID))
    client.request(time_res(100, 1, 1000), nack(100, 101, ErrorCode.INVALID_SEQUENCE_ID))
    client.request(time_res(101, 1, 1000), ack(101))
    # wrap-around of the 16-bit id
    _, c2 = make_rig()
    c2.request(register(0xFFFF), ack(0xFFFF), ntf(State.CONFIGURATION))
    c2.request(time_res(0, 1, 1000), ack(0))


def test_wrong_receiver_is_dropped_without_an_answer(make_rig):
    # DCPLib checkForError: "if (state != ALIVE && dcpId != receiver) return false",
    # no RSP_nack: on a shared medium the PDU belongs to another slave
    slave, client = make_rig()
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    client.send(struct.pack("<BHBII", 0x20, 1, 2, 1, 1000))  # receiver 2
    client.expect_nothing()
    assert slave.stats.dropped == 1
    client.request(time_res(1, 1, 1000), ack(1))  # the id was not consumed


def test_invalid_length_unsupported_and_unknown_pdus(make_rig):
    slave, client = make_rig()
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    client.request(time_res(1, 1, 1000)[:-1], nack(1, 2, ErrorCode.INVALID_LENGTH))
    client.request(time_res(2, 1, 1000) + b"\x00", nack(2, 3, ErrorCode.INVALID_LENGTH))
    client.request(stc(0x03, 3, State.CONFIGURATION) + b"\x00",
                   nack(3, 4, ErrorCode.INVALID_LENGTH))
    # STC_do_step is NRT only and no logging is declared: NOT_SUPPORTED_PDU (DCPLib
    # checkForError, before the length and the state); a tunable parameter that is not a
    # parameter of the .dcpx (vr 1 is dac_code, an input): INVALID_VALUE_REFERENCE
    client.request(struct.pack("<BHBBI", 0x07, 4, 1, State.CONFIGURATION, 1),
                   nack(4, 5, ErrorCode.NOT_SUPPORTED_PDU))
    client.request(struct.pack("<BHBBBB", 0x2A, 5, 1, 1, 2, 1),
                   nack(5, 6, ErrorCode.NOT_SUPPORTED_PDU))
    client.request(struct.pack("<BHBHHQB", 0x28, 6, 1, 1, 0, 1, 6),
                   nack(6, 7, ErrorCode.INVALID_VALUE_REFERENCE))
    # unknown type ids, responses and notifications sent to a slave, runts: dropped
    for junk in (b"\x30\x07\x00\x01", b"\xb0\x07\x00\x01", b"\xe0\x01\x01", b"\x20\x07",
                 b""):
        client.send(junk)
    client.expect_nothing()
    assert slave.stats.dropped == 5
    client.request(time_res(7, 1, 1000), ack(7))


@pytest.mark.parametrize("pdu, code", [
    (register(0, uuid=bytes(16)), ErrorCode.INVALID_UUID),
    (register(0, op_mode=2), ErrorCode.INVALID_OP_MODE),       # NRT
    (register(0, op_mode=0), ErrorCode.INVALID_OP_MODE),       # HRT
    (register(0, op_mode=9), ErrorCode.INVALID_OP_MODE),       # not an op mode at all
    (register(0, major=2), ErrorCode.INVALID_MAJOR_VERSION),
    (register(0, minor=1), ErrorCode.INVALID_MINOR_VERSION),
])
def test_register_is_checked(make_rig, pdu, code):
    slave, client = make_rig()
    client.request(pdu, nack(0, 1, code))
    assert slave.state == State.ALIVE
    client.request(register(1), ack(1), ntf(State.CONFIGURATION))


@pytest.mark.parametrize("pdu, code", [
    (time_res(1, 1, 100), ErrorCode.INVALID_TIME_RESOLUTION),
    (time_res(1, 0, 1000), ErrorCode.INVALID_TIME_RESOLUTION),
    (cfg_input(1, 1, 0, 99, 6), ErrorCode.INVALID_VALUE_REFERENCE),
    (cfg_input(1, 1, 0, 3, 2), ErrorCode.INVALID_VALUE_REFERENCE),      # an output
    (cfg_input(1, 1, 0, 1, 9), ErrorCode.INVALID_SOURCE_DATA_TYPE),     # float64 -> int32
    (cfg_input(1, 1, 0, 1, 2), ErrorCode.INVALID_SOURCE_DATA_TYPE),     # uint32 -> int32
    (cfg_input(1, 1, 0, 1, 12), ErrorCode.INVALID_SOURCE_DATA_TYPE),    # no such type
    (cfg_output(1, 2, 0, 1), ErrorCode.INVALID_VALUE_REFERENCE),        # an input
    (steps(1, 0, 2), ErrorCode.INVALID_STEPS),
    (network(0x26, 1, 1, 9), ErrorCode.INVALID_NETWORK_INFORMATION),    # port not in .dcpx
    (network(0x26, 1, 1, 9, transport=4), ErrorCode.INVALID_TRANSPORT_PROTOCOL),  # TCP
    (network(0x25, 1, 2, 9000, transport=3), ErrorCode.INVALID_TRANSPORT_PROTOCOL),  # USB
    (network(0x25, 1, 2, 0), ErrorCode.INVALID_NETWORK_INFORMATION),    # target port 0: our extension
    (struct.pack("<BHBHHQB", 0x28, 1, 1, 1, 0, 1, 6), ErrorCode.INVALID_VALUE_REFERENCE),  # an input, not a parameter
    (struct.pack("<BHBQB", 0x27, 1, 1, 0, 0) + b"\x00", ErrorCode.INVALID_VALUE_REFERENCE),   # CFG_parameter vr 0
])
def test_configuration_requests_are_checked(make_rig, pdu, code):
    slave, client = make_rig()
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    client.request(pdu, nack(1, 2, code))


def test_cast_allowed_source_type_is_accepted(make_rig):
    slave, client = make_rig()
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    client.request(cfg_input(1, 1, 0, 1, 5), ack(1))   # int16 -> int32: widening


@pytest.mark.parametrize("omit, code", [
    (4, ErrorCode.INCOMPLETE_CONFIG_SCOPE),           # CFG_scope of data_id 2
    (2, ErrorCode.INCOMPLETE_CONFIG_STEPS),           # CFG_steps
    (12, ErrorCode.INCOMPLETE_CONFIG_NW_INFO_OUTPUT),  # target network information
    (11, ErrorCode.INCOMPLETE_CONFIG_NW_INFO_INPUT),   # source network information
    (5, ErrorCode.INCOMPLETE_CONFIG_GAP_INPUT_POS),    # input pos 0 (pos 1 present)
    (8, ErrorCode.INCOMPLETE_CONFIG_GAP_OUTPUT_POS),   # output pos 1
])
def test_incomplete_configuration_refuses_prepare(make_rig, omit, code):
    slave, client = make_rig()
    port = client.slave[1]
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    requests = [time_res(0, 1, 1000), steps(0, 1, 2), scope(0, 1), scope(0, 2),
                cfg_input(0, 1, 0, 1, 6), cfg_input(0, 1, 1, 2, 0),
                cfg_output(0, 2, 0, 3), cfg_output(0, 2, 1, 4),
                cfg_output(0, 2, 2, 5), cfg_output(0, 2, 3, 6),
                network(0x26, 0, 1, port), network(0x25, 0, 2, client.port)]
    del requests[omit - 1]
    seq = 1
    for data in requests:
        client.request(data[:1] + struct.pack("<H", seq) + data[3:], ack(seq))
        seq += 1
    client.request(stc(0x03, seq, State.CONFIGURATION), nack(seq, seq + 1, code))
    assert slave.state == State.CONFIGURATION


def test_inf_state_and_inf_error(make_rig):
    slave, client = make_rig()
    # in ALIVE the sender of RSP_state_ack is the receiver of the INF_state
    client.request(struct.pack("<BHB", 0x80, 9, 7), "b2 09 00 07 00")
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    client.request(struct.pack("<BHB", 0x80, 1, 1), "b2 01 00 01 01")
    client.request(struct.pack("<BHB", 0x81, 2, 1),
                   nack(2, 3, ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE))


def test_start_time_in_the_past_is_refused(make_rig):
    slave, client = make_rig()
    seq = configure(client, client.slave[1])
    client.request(stc(0x03, seq, 1), ack(seq), ntf(2), ntf(3))
    client.request(stc(0x04, seq + 1, 3), ack(seq + 1), ntf(4), ntf(5))
    client.request(run(seq + 2, State.CONFIGURED, start_time=1_000_000),
                   nack(seq + 2, seq + 3, ErrorCode.INVALID_START_TIME))
    assert slave.state == State.CONFIGURED


def _to_running(client: Client, seq: int) -> int:
    client.request(stc(0x03, seq, 1), ack(seq), ntf(2), ntf(3))
    client.request(stc(0x04, seq + 1, 3), ack(seq + 1), ntf(4), ntf(5))
    client.request(run(seq + 2, State.CONFIGURED), ack(seq + 2), ntf(9), ntf(10))
    client.request(run(seq + 3, State.SYNCHRONIZED), ack(seq + 3), ntf(11))
    return seq + 4


# --- data, watchdog, safe state --------------------------------------------------------

def test_dat_gaps_and_stale_samples_are_counted(make_rig):
    slave, client = make_rig()
    seq = _to_running(client, configure(client, client.slave[1]))
    for s, value in ((0, 10), (1, 11), (5, 15), (3, 13), (5, 99), (6, 16)):
        client.send(dat(s, 1, struct.pack("<iB", value, 1)))
    client.send(dat(7, 1, b"\x00\x00"))       # wrong payload length: dropped
    client.send(dat(8, 9, b"\x00" * 5))       # data_id never configured: dropped
    deadline = time.monotonic() + 1.0
    while slave.stats.dat_dropped < 2 and time.monotonic() < deadline:
        time.sleep(0.005)
    st = slave.stats
    assert (st.dat_received, st.dat_missed, st.dat_stale, st.dat_dropped) == (4, 3, 2, 2)
    assert [v[1][1] for v in slave.inputs] == [10, 11, 15, 16]
    assert slave.get("dac_code") == 16
    client.request(stc(0x09, seq, State.RUNNING), ack(seq), ntf(15), ntf(16))


def test_watchdog_fires_when_inputs_stop(make_rig):
    slave, client = make_rig(watchdog_steps=30)           # 30 ticks of 1 ms
    seq = _to_running(client, configure(client, client.slave[1]))
    last = None
    for k in range(60):                                   # inputs for ~60 ms
        client.send(dat(k, 1, struct.pack("<iB", 1000 + k, 1)))
        last = time.monotonic()
        time.sleep(0.001)
    assert "watchdog" not in slave.calls
    deadline = time.monotonic() + 2.0
    while slave.watchdog_at is None and time.monotonic() < deadline:
        time.sleep(0.002)
    assert slave.calls.count("watchdog") == 1
    assert slave.watchdog_tripped and slave.stats.watchdog_trips == 1
    silence = slave.watchdog_at - last
    assert 0.025 < silence < 0.5, silence                 # 30 ticks = 30 ms (+ jitter)
    time.sleep(0.05)
    assert slave.calls.count("watchdog") == 1             # latched: fires once
    client.request(stc(0x09, seq, State.RUNNING), ack(seq), ntf(15), ntf(16))
    assert slave.calls[-1] == "safe_state"


def test_safe_state_and_error_states_when_a_hook_fails(make_rig):
    slave, client = make_rig(fail_in="configure")
    seq = configure(client, client.slave[1])
    client.request(stc(0x03, seq, 1), ack(seq), ntf(2), ntf(3))
    client.request(stc(0x04, seq + 1, 3), ack(seq + 1), ntf(State.CONFIGURING),
                   ntf(State.ERROR_HANDLING), ntf(State.ERROR_RESOLVED))
    assert slave.calls == ["configure", "safe_state"]
    client.request(struct.pack("<BHB", 0x81, seq + 2, 1), "b3 %02x 00 01 01 10" % (seq + 2))
    client.request(stc(0x02, seq + 3, State.ERROR_RESOLVED), ack(seq + 3), ntf(State.ALIVE))
    assert slave.calls == ["configure", "safe_state", "safe_state"]


def test_safe_state_when_step_fails(make_rig):
    slave, client = make_rig(fail_in="step")
    _to_running(client, configure(client, client.slave[1]))
    client.expect(ntf(State.ERROR_HANDLING), ntf(State.ERROR_RESOLVED))
    assert slave.calls[-1] == "safe_state" and slave.error_code == ErrorCode.PROTOCOL_ERROR_GENERIC
    client.dat.clear()
    client.expect_nothing(0.05)
    assert client.dat == []    # the clock stopped


class _BrokenTransport(UdpTransport):
    broken = False

    def send(self, pdu, peer):
        if self.broken:
            raise OSError(101, "Network is unreachable")
        return super().send(pdu, peer)


def test_safe_state_on_a_socket_error():
    transport = _BrokenTransport(("127.0.0.1", 0))
    port = transport.local_address[1]
    slave = RecordingRig(rig_description("127.0.0.1", port), transport).start()
    client = Client(port)
    try:
        seq = _to_running(client, configure(client, port))
        transport.broken = True
        deadline = time.monotonic() + 1.0
        while slave.state != State.ERROR_RESOLVED and time.monotonic() < deadline:
            time.sleep(0.002)
        assert slave.state == State.ERROR_RESOLVED
        assert slave.calls[-1] == "safe_state"
        assert slave.stats.errors == 1
        # the link comes back: the slave still serves, the master can deregister it
        transport.broken = False
        time.sleep(0.01)
        client.drain()  # outputs sent before the link broke
        client.request(stc(0x02, seq, State.ERROR_RESOLVED), ack(seq), ntf(State.ALIVE))
        assert client.dat == [] and slave.calls[-2:] == ["safe_state", "safe_state"]
    finally:
        slave.close()
        client.close()


def test_safe_state_on_close(make_rig):
    slave, client = make_rig()
    _to_running(client, configure(client, client.slave[1]))
    slave.close()
    assert slave.calls == ["configure", ("run", 0), "safe_state"]
    assert not slave._thread.is_alive()


def test_dat_on_a_separate_port(make_rig):
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    dat_port = probe.getsockname()[1]
    probe.close()
    transport = UdpTransport(("127.0.0.1", 0))
    port = transport.local_address[1]
    base = rig_description("127.0.0.1", port)
    description = dataclasses.replace(base, dat_ports=((dat_port, dat_port),))
    slave = RecordingRig(description, transport).start()
    client = Client(port)
    try:
        client.request(register(0), ack(0), ntf(1))
        client.request(scope(1, 1), ack(1))
        client.request(cfg_input(2, 1, 0, 1, 6), ack(2))
        client.request(cfg_input(3, 1, 1, 2, 0), ack(3))
        client.request(network(0x26, 4, 1, port), nack(4, 5,
                                                       ErrorCode.INVALID_NETWORK_INFORMATION))
        client.request(network(0x26, 5, 1, dat_port), ack(5))
        _to_running(client, 6)
        client.sock.sendto(dat(0, 1, struct.pack("<iB", 77, 1)), ("127.0.0.1", dat_port))
        deadline = time.monotonic() + 1.0
        while not slave.inputs and time.monotonic() < deadline:
            time.sleep(0.002)
        assert slave.inputs == [(1, {1: 77, 2: 1})]
    finally:
        slave.close()
        client.close()


# --- the transition table against hardware/PROTOCOL.md -------------------------------------

def _doc_table(after: str, header: str) -> dict[str, dict[str, tuple[str, ...]]]:
    """{state: {request or event: (states entered)}} from a table of PROTOCOL.md section 4."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "hardware" / "PROTOCOL.md").read_text()
    text = doc[doc.index(after):]
    text = text[text.index(header):]
    rows = {}
    for line in text.splitlines()[2:]:
        if not line.startswith("|"):
            break
        state, entries = (cell.strip() for cell in line.strip("|").split("|"))
        rows[state] = {}
        for entry in entries.split(";"):
            what, entered = (part.strip() for part in entry.split(":"))
            rows[state][what] = () if entered == "—" else tuple(x.strip() for x in entered.split(","))
    return rows


def test_the_transition_table_is_the_one_in_protocol_md():
    from hardware.dcp.constants import PduType
    from hardware.dcp.protocol import CLOCK_TRANSITIONS, ERROR_TRANSITION, TRANSITIONS

    groups = {"CFG_*": [t.name for t in PduType if 0x20 <= t <= 0x2B and t != PduType.CFG_logging],
              "DAT_*": ["DAT_input_output", "DAT_parameter"]}
    doc = _doc_table("**The transition table**", "| state | request: states entered |")
    expanded = {}
    for state, requests in doc.items():
        expanded[state] = {}
        for what, entered in requests.items():
            for name in groups.get(what, [what]):
                expanded[state][name] = entered
    code = {s.name: {t.name: tuple(x.name for x in entered) for t, entered in row.items()}
            for s, row in TRANSITIONS.items()}
    assert expanded == code
    own = _doc_table("The transitions the slave makes on its own", "| state | event: states entered |")
    assert own.pop("every state but ALIVE") == {"error": tuple(s.name for s in ERROR_TRANSITION)}
    assert own == {s.name: {event: tuple(x.name for x in entered)}
                   for (s, event), entered in CLOCK_TRANSITIONS.items()}


def test_every_row_of_the_table_is_reachable_and_the_others_refused(make_rig):
    # the table has no dead rows: each state in it is one a request can find the slave in
    # (entered and left by requests alone, from ALIVE), and a request without a row is refused
    from hardware.dcp.protocol import CLOCK_TRANSITIONS, ERROR_TRANSITION, TRANSITIONS

    reachable, frontier = {State.ALIVE}, [State.ALIVE]
    while frontier:
        state = frontier.pop()
        ways = [*TRANSITIONS.get(state, {}).values(), *(e for (s, _), e in CLOCK_TRANSITIONS.items() if s == state)]
        if state != State.ALIVE:
            ways.append(ERROR_TRANSITION)
        for entered in ways:
            if entered and entered[-1] not in reachable:
                reachable.add(entered[-1])
                frontier.append(entered[-1])
    assert set(TRANSITIONS) == reachable  # where the slave comes to rest: each has its row, no row is dead
    slave, client = make_rig()
    seq = configure(client, client.slave[1])
    client.request(stc(0x03, seq, State.CONFIGURATION), ack(seq), ntf(2), ntf(3))
    # PREPARED: no STC_run, no STC_initialize, no CFG_*, no STC_deregister
    P = ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
    client.request(run(seq + 1, State.PREPARED), nack(seq + 1, seq + 2, P))
    client.request(stc(0x05, seq + 2, State.PREPARED), nack(seq + 2, seq + 3, P))
    client.request(time_res(seq + 3, 1, 1000), nack(seq + 3, seq + 4, P))
    client.request(stc(0x02, seq + 4, State.PREPARED), nack(seq + 4, seq + 5, P))
    client.request(stc(0x09, seq + 5, State.PREPARED), ack(seq + 5), ntf(15), ntf(16))  # STC_stop: it is there


# --- sequence ids after STC_reset and CFG_clear, tunable parameters, start_time ---------------

def test_after_reset_and_clear_the_sequence_restarts_from_the_register_id(make_rig):
    # DCPLib: STC_reset and CFG_clear set the expected id back to the STC_register one
    # (segNumsIn[masterId] = seqAtRegister): the next request carries that id + 1
    slave, client = make_rig()
    client.request(register(40), ack(40), ntf(State.CONFIGURATION))
    client.request(time_res(41, 1, 1000), ack(41))
    client.request(struct.pack("<BHB", 0x24, 42, 1), ack(42))                       # CFG_clear
    client.request(time_res(43, 1, 1000), nack(43, 41, ErrorCode.INVALID_SEQUENCE_ID))
    client.request(time_res(41, 1, 1000), ack(41))
    client.request(stc(0x03, 42, State.CONFIGURATION), ack(42), ntf(2), ntf(3))     # with a fixed time_res
    client.request(stc(0x09, 43, State.PREPARED), ack(43), ntf(15), ntf(16))
    client.request(stc(0x0A, 44, State.STOPPED), ack(44), ntf(State.CONFIGURATION))  # STC_reset
    client.request(time_res(45, 1, 1000), nack(45, 41, ErrorCode.INVALID_SEQUENCE_ID))
    client.request(time_res(41, 1, 1000), ack(41))
    assert slave.state == State.CONFIGURATION and slave.configuration is None


def test_tunable_parameters_are_checked_and_applied_as_dcplib_does(make_rig):
    # the rig has no parameters: INVALID_VALUE_REFERENCE, byte for byte DCPLib's example
    # slave's answer to CFG_tunable_parameter seq 1 (PROTOCOL.md section 3.6); and no
    # DAT_parameter port: INVALID_NETWORK_INFORMATION. A slave with a tunable parameter
    # takes its configuration, checks it at STC_prepare and applies DAT_parameter.
    from hardware.dcp.constants import DataType
    from hardware.dcp.description import Causality, Variable

    slave, client = make_rig()
    client.request(register(0), ack(0), ntf(State.CONFIGURATION))
    client.request(h("28 01 00 01 01 00 00 00 00 00 00 00 00 00 00 00 00"), "b1 01 00 01 02 00 12 20")
    client.request(network(0x29, 2, 1, client.slave[1]), nack(2, 3, ErrorCode.INVALID_NETWORK_INFORMATION))
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    param_port = probe.getsockname()[1]
    probe.close()
    transport = UdpTransport(("127.0.0.1", 0))
    port = transport.local_address[1]
    gain = Variable("gain", 9, Causality.PARAMETER, DataType.float64, start=1.0)
    offset = Variable("offset", 10, Causality.PARAMETER, DataType.float64, start=0.0)
    base = rig_description("127.0.0.1", port)
    description = dataclasses.replace(base, variables=base.variables + (gain, offset),
                                      param_ports=((param_port, param_port),))
    tuned = RecordingRig(description, transport).start()
    c2 = Client(port)
    try:
        c2.request(register(0), ack(0), ntf(State.CONFIGURATION))
        c2.request(struct.pack("<BHBHHQB", 0x28, 1, 1, 5, 1, 9, 9), ack(1))   # pos 1 gain first: a gap for now
        c2.request(network(0x29, 2, 5, param_port), ack(2))
        c2.request(stc(0x03, 3, State.CONFIGURATION), nack(3, 4, ErrorCode.INCOMPLETE_CONFIG_GAP_TUNABLE_POS))
        c2.request(struct.pack("<BHBHHQB", 0x28, 4, 1, 5, 0, 10, 8), ack(4))  # pos 0 offset, sent as float32
        c2.request(struct.pack("<BHBHHQB", 0x28, 5, 1, 5, 2, 3, 2), nack(5, 6, ErrorCode.INVALID_VALUE_REFERENCE))
        c2.request(stc(0x03, 6, State.CONFIGURATION), ack(6), ntf(2), ntf(3))
        c2.request(stc(0x04, 7, State.PREPARED), ack(7), ntf(4), ntf(5))
        c2.sock.sendto(struct.pack("<BHHfd", 0xF1, 0, 5, 2.5, 0.75), ("127.0.0.1", param_port))
        deadline = time.monotonic() + 1.0
        while tuned.stats.parameters_received == 0 and time.monotonic() < deadline:
            time.sleep(0.002)
        assert (tuned.get("offset"), tuned.get("gain")) == (2.5, 0.75) and tuned.stats.parameters_received == 1
    finally:
        tuned.close()
        c2.close()


def test_a_second_run_with_a_start_time_enters_running_then(make_rig):
    # STC_run in SYNCHRONIZED with start_time: acknowledged at once, the slave ticks on in
    # SYNCHRONIZED (outputs sent, not driving) and enters RUNNING at the first tick at or
    # after start_time (Unix seconds: the next whole second + 1, so 1..2 s from now)
    slave, client = make_rig()
    seq = configure(client, client.slave[1])
    client.request(stc(0x03, seq, 1), ack(seq), ntf(2), ntf(3))
    client.request(stc(0x04, seq + 1, 3), ack(seq + 1), ntf(4), ntf(5))
    client.request(run(seq + 2, State.CONFIGURED), ack(seq + 2), ntf(9), ntf(10))
    start = int(time.time()) + 2
    client.request(run(seq + 3, State.SYNCHRONIZED, start_time=start), ack(seq + 3))
    assert slave.state == State.SYNCHRONIZED
    client.dat.clear()
    got = client.recv_control(timeout=4.0)
    entered = time.time()
    assert got == h(ntf(State.RUNNING)) and entered >= start - 0.01  # not before (the clocks agree to ms)
    assert len(client.dat) > 500  # it ticked in SYNCHRONIZED meanwhile (1 kHz for >= 1 s)
    assert ("run", start) in slave.calls
    client.request(stc(0x09, seq + 4, State.RUNNING), ack(seq + 4), ntf(15), ntf(16))
