"""DCP codec: PDUs, DAT payloads, the .dcpx, and the serial framing.

The expected encodings are written out by hand from the layouts of the DCP 1.0 PDUs as
DCPLib defines them (include/core/dcp/model/pdu/*.hpp; hardware/PROTOCOL.md tables),
field by field, little-endian; they are not produced by the encoder under test. A few
vectors were captured on loopback from DCPLib's own example slave (marked) and check the
decoder against another implementation's output.
"""
from __future__ import annotations

import binascii
import dataclasses
import random
import struct
import uuid

import pytest

from hardware.dcp import pdu as P
from hardware.dcp.constants import (CAST_ALLOWED, DataType, ErrorCode, LogLevel, LogMode,
                                    OpMode, PduType, Scope, State, TransportProtocol)
from hardware.dcp.description import Causality, SlaveDescription, TimeResolution, Variable
from hardware.rig import RIG_UUID, rig_description
from hardware.dcp.errors import DcpDecodeError, DcpDescriptionError
from hardware.dcp.serial_link import (CobsError, FrameDecoder, cobs_decode, cobs_encode,
                                      crc16, crc16_ccitt_false, encode_frame)

EXAMPLE_UUID = uuid.UUID("b5279485-720d-4542-9f29-bee4d9a75ef9")

# (PDU object, its encoding written by hand: type | fields in wire order, little-endian)
VECTORS = [
    (P.StcRegister(0x1234, 5, State.ALIVE, EXAMPLE_UUID, OpMode.SRT, 1, 0),
     "01 3412 05 00 b5279485720d45429f29bee4d9a75ef9 01 01 00"),
    (P.StcDeregister(7, 1, State.STOPPED), "02 0700 01 10"),
    (P.StcPrepare(13, 1, State.CONFIGURATION), "03 0d00 01 01"),
    (P.StcConfigure(14, 1, State.PREPARED), "04 0e00 01 03"),
    (P.StcInitialize(15, 1, State.CONFIGURED), "05 0f00 01 05"),
    (P.StcRun(16, 1, State.CONFIGURED, 0x65A0BC00),          # 2024-01-12, Unix s
     "06 1000 01 05 00bca06500000000"),
    (P.StcDoStep(2, 3, State.RUNNING, 0x01020304), "07 0200 03 0b 04030201"),
    (P.StcSendOutputs(17, 1, State.INITIALIZED), "08 1100 01 07"),
    (P.StcStop(18, 1, State.RUNNING), "09 1200 01 0b"),
    (P.StcReset(19, 1, State.STOPPED), "0a 1300 01 10"),
    (P.CfgTimeRes(1, 1, 1, 1000), "20 0100 01 01000000 e8030000"),
    (P.CfgSteps(2, 1, 1, 2), "21 0200 01 01000000 0200"),
    (P.CfgInput(3, 1, 1, 0, 1, DataType.int32), "22 0300 01 0100 0000 0100000000000000 06"),
    (P.CfgOutput(4, 1, 2, 3, 6), "23 0400 01 0200 0300 0600000000000000"),
    (P.CfgClear(5, 1), "24 0500 01"),
    (P.CfgTargetNetworkInformation(6, 1, 2, TransportProtocol.UDP_IPv4, 8092, "127.0.0.1"),
     "25 0600 01 0200 00 9c1f 0100007f"),
    (P.CfgSourceNetworkInformation(7, 1, 1, TransportProtocol.UDP_IPv4, 8091,
                                   "192.168.0.20"),
     "26 0700 01 0100 00 9b1f 1400a8c0"),
    (P.CfgParameter(8, 1, 7, DataType.float64, struct.pack("<d", 1.5)),
     "27 0800 01 0700000000000000 09 000000000000f83f"),
    (P.CfgTunableParameter(9, 1, 3, 0, 7, DataType.float32),
     "28 0900 01 0300 0000 0700000000000000 08"),
    (P.CfgParamNetworkInformation(10, 1, 3, TransportProtocol.UDP_IPv4, 9000, "10.0.0.2"),
     "29 0a00 01 0300 00 2823 0200000a"),
    (P.CfgLogging(11, 1, 1, LogLevel.WARNING, LogMode.LOG_ON_REQUEST), "2a 0b00 01 01 02 01"),
    (P.CfgScope(12, 1, 2, Scope.Run_NonRealTime), "2b 0c00 01 0200 02"),
    (P.InfState(0x0100, 1), "80 0001 01"),
    (P.InfError(0x0101, 1), "81 0101 01"),
    (P.InfLog(2, 1, 1, 10), "82 0200 01 01 0a"),
    (P.RspAck(0x1234, 1), "b0 3412 01"),
    (P.RspNack(5, 1, 3, ErrorCode.INVALID_SEQUENCE_ID), "b1 0500 01 0300 1320"),
    (P.RspStateAck(9, 1, State.RUNNING), "b2 0900 01 0b"),
    (P.RspErrorAck(10, 1, ErrorCode.PROTOCOL_ERROR_GENERIC), "b3 0a00 01 0110"),
    (P.RspLogAck(2, 1, b"\xab\xcd"), "b4 0200 01 abcd"),
    (P.NtfStateChanged(1, State.SYNCHRONIZED), "e0 01 0a"),
    (P.NtfLog(1, 0x0102030405060708, 3, b"\x2a"), "e1 01 0807060504030201 03 2a"),
    # rig outputs: encoder_count u32, status u16, rig_time_ns u64, sample u32
    (P.DatInputOutput(0xFFFE, 2, bytes.fromhex("feffffff 0500 40420f0000000000 07000000")),
     "f0 feff 0200 feffffff 0500 40420f0000000000 07000000"),
    (P.DatParameter(1, 3, struct.pack("<f", 1.5)), "f1 0100 0300 0000c03f"),
]


def h(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


@pytest.mark.parametrize("pdu, expected", VECTORS, ids=[v[0].name for v in VECTORS])
def test_encoding_is_byte_exact(pdu, expected):
    assert pdu.encode() == h(expected)
    assert P.decode(h(expected)) == pdu


def test_every_pdu_type_has_a_class_and_a_vector():
    assert set(P.PDU_CLASSES) == {int(t) for t in PduType}
    assert {v[0].type_id for v in VECTORS} == set(PduType)


def test_fixed_sizes_are_dcplibs():
    # SIZE_HANDLING(n) in DCPLib's headers, plus the type byte counted in n
    sizes = {PduType.STC_register: 24, PduType.STC_run: 13, PduType.STC_do_step: 9,
             PduType.STC_prepare: 5, PduType.CFG_time_res: 12, PduType.CFG_steps: 10,
             PduType.CFG_input: 17, PduType.CFG_output: 16, PduType.CFG_clear: 4,
             PduType.CFG_target_network_information: 13, PduType.CFG_parameter: 13,
             PduType.CFG_tunable_parameter: 17, PduType.CFG_logging: 7,
             PduType.CFG_scope: 7, PduType.INF_state: 4, PduType.INF_log: 6,
             PduType.RSP_ack: 4, PduType.RSP_nack: 8, PduType.RSP_state_ack: 5,
             PduType.RSP_error_ack: 6, PduType.NTF_state_changed: 3, PduType.NTF_log: 11,
             PduType.DAT_input_output: 5, PduType.DAT_parameter: 5}
    for t, n in sizes.items():
        assert P.PDU_CLASSES[t].fixed_size() == n, t.name


def test_constants_spot_check_against_dcplib():
    assert (State.ALIVE, State.PREPARED, State.SYNCHRONIZED, State.RUNNING, State.STOPPED,
            State.ERROR_RESOLVED) == (0x00, 0x03, 0x0A, 0x0B, 0x10, 0x12)
    assert ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE == 0x1003
    assert ErrorCode.INVALID_LENGTH == 0x2001
    assert ErrorCode.INVALID_STATE_ID == 0x200D
    assert ErrorCode.INVALID_SEQUENCE_ID == 0x2013
    assert ErrorCode.INCOMPLETE_CONFIG_SCOPE == 0x3007
    assert ErrorCode.NOT_SUPPORTED_TRANSPORT_PROTOCOL == 0x4004  # DCPLib: octal 04004
    assert (DataType.uint8, DataType.int32, DataType.float64, DataType.binary) == (0, 6, 9, 11)
    assert (OpMode.HRT, OpMode.SRT, OpMode.NRT) == (0, 1, 2)
    assert TransportProtocol.UDP_IPv4 == 0 and TransportProtocol.USB == 3


def test_cast_table_is_dcplibs():
    # DCPLib AbstractDcpManagerSlave::castAllowed, one row per variable type, columns the
    # source types uint8 uint16 uint32 uint64 int8 int16 int32 int64 float32 float64
    # string binary (1 = allowed), copied from its ALLOWED_INPUT_OUTPUT table
    rows = {"uint8": "100000000000", "uint16": "110000000000", "uint32": "111000000000",
            "uint64": "111100000000", "int8": "000010000000", "int16": "100011000000",
            "int32": "110011100000", "int64": "111011110000", "float32": "110011001000",
            "float64": "111011101100", "string": "000000000010", "binary": "000000000001"}
    columns = [DataType(i) for i in range(12)]
    for name, bits in rows.items():
        allowed = {t for t, bit in zip(columns, bits) if bit == "1"}
        assert CAST_ALLOWED[DataType[name]] == allowed, name


def test_captured_from_dcplib_example_slave():
    """Datagrams sent by DCPLib's example slave on loopback (y = sin(0 + 10))."""
    assert P.decode(h("b0 0d 00 01")) == P.RspAck(13, 1)
    assert P.decode(h("e0 01 0a")) == P.NtfStateChanged(1, State.SYNCHRONIZED)
    dat = P.decode(h("f0 00 00 02 00 52 4f f3 f5 9e 68 e1 bf"))
    assert (dat.pdu_seq_id, dat.data_id) == (0, 2)
    (y,) = P.Payload([(1, DataType.float64)]).unpack(dat.payload).values()
    assert y == pytest.approx(-0.5440211108893698, abs=1e-15)  # sin(10)


def _random_value(rng: random.Random, name: str, wire, annotation):
    if wire is P.TAIL:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 12)))
    if isinstance(wire, P._Enum):
        return rng.choice(list(wire.enum_type))
    if wire is P.UUID16:
        return uuid.UUID(int=rng.getrandbits(128))
    if wire is P.IPV4:
        return ".".join(str(rng.randrange(256)) for _ in range(4))
    bits = struct.calcsize("<" + wire.code) * 8
    if wire.code.islower():
        return rng.randrange(-2**(bits - 1), 2**(bits - 1))
    return rng.randrange(2**bits)


@pytest.mark.parametrize("type_id", sorted(P.PDU_CLASSES), ids=lambda t: PduType(t).name)
def test_round_trip_random_fields(type_id):
    rng = random.Random(1000 + type_id)
    cls = P.PDU_CLASSES[type_id]
    wires = dict(cls._wires)
    for _ in range(50):
        kwargs = {}
        for f in dataclasses.fields(cls):
            wire = wires.get(f.name, P.TAIL)
            kwargs[f.name] = _random_value(rng, f.name, wire, f.type)
        if "transport_protocol" in kwargs:  # IPv4 layouts only
            kwargs["transport_protocol"] = rng.choice([TransportProtocol.UDP_IPv4,
                                                       TransportProtocol.TCP_IPv4])
        pdu = cls(**kwargs)
        data = pdu.encode()
        assert data[0] == type_id
        assert P.decode(data) == pdu
        assert P.decode(data).encode() == data


@pytest.mark.parametrize("datagram, code, fragment", [
    ("", None, "empty"),
    ("00 01 00 01", None, "unknown PDU type_id 0x00"),
    ("55 00", None, "unknown PDU type_id 0x55"),
    ("03 0d 00 01", ErrorCode.INVALID_LENGTH, "STC_prepare: 4 bytes, expected 5"),
    ("03 0d 00 01 01 00", ErrorCode.INVALID_LENGTH, "STC_prepare: 6 bytes, expected 5"),
    ("20 01 00 01 01 00 00 00 e8 03 00", ErrorCode.INVALID_LENGTH, "expected 12"),
    ("b0 00 00", ErrorCode.INVALID_LENGTH, "RSP_ack: 3 bytes"),
    ("f0 00 00 02", ErrorCode.INVALID_LENGTH, "at least 5"),
    ("e1 01 00 00", ErrorCode.INVALID_LENGTH, "at least 11"),
    ("03 0d 00 01 55", ErrorCode.INVALID_STATE_ID, "state_id=0x55"),
    ("22 03 00 01 01 00 00 00 01 00 00 00 00 00 00 00 0c", ErrorCode.INVALID_SOURCE_DATA_TYPE,
     "source_data_type=0x0C"),
    ("26 07 00 01 01 00 03 9b 1f 01 00 00 7f", ErrorCode.INVALID_TRANSPORT_PROTOCOL,
     "USB (0x03) is not supported"),
    ("01 00 00 01 00 " + "00" * 16 + " 07 01 00", ErrorCode.INVALID_OP_MODE, "op_mode=0x07"),
    ("2b 0c 00 01 02 00 03", ErrorCode.INVALID_SCOPE, "scope=0x03"),
])
def test_malformed_datagrams_raise_dcp_decode_error(datagram, code, fragment):
    with pytest.raises(DcpDecodeError) as info:
        P.decode(h(datagram))
    assert info.value.error_code == code
    assert fragment in str(info.value)


def test_unknown_error_code_in_a_response_is_kept():
    # another implementation may send codes this one does not know (DCPLib: 0x0804)
    nack = P.decode(h("b1 05 00 01 06 00 04 08"))
    assert nack.error_code == 0x0804 and not isinstance(nack.error_code, ErrorCode)


def test_invalid_field_values_are_refused_when_encoding():
    with pytest.raises(ValueError, match="state_id=99"):
        P.StcPrepare(1, 1, 99)
    with pytest.raises(ValueError, match="out of range"):
        P.CfgTimeRes(70000, 1, 1, 1000).encode()
    with pytest.raises(ValueError, match="ip_address"):
        P.CfgTargetNetworkInformation(1, 1, 2, 0, 80, "300.1.1.1").encode()


def test_request_header():
    assert P.request_header(h("03 0d 00 07 01")) == (0x03, 13, 7, None)
    assert P.request_header(h("f0 fe ff 02 00 aa")) == (0xF0, 0xFFFE, None, 2)
    for short in ("03 0d 00", "f0 01 00 02", ""):
        with pytest.raises(DcpDecodeError):
            P.request_header(h(short))


# --- DAT payload layout ------------------------------------------------------------------

RIG_OUT = P.Payload([(3, DataType.uint32), (4, DataType.uint16), (5, DataType.uint64),
                     (6, DataType.uint32)])
RIG_IN = P.Payload([(1, DataType.int32), (2, DataType.uint8)])


def test_payload_packs_by_the_configured_types():
    assert RIG_OUT.size == 18 and RIG_IN.size == 5
    out = RIG_OUT.pack({3: 0xFFFFFFFE, 4: 5, 5: 1_000_000, 6: 7})
    assert out == h("feffffff 0500 40420f0000000000 07000000")
    assert RIG_OUT.unpack(out) == {3: 0xFFFFFFFE, 4: 5, 5: 1_000_000, 6: 7}
    assert RIG_IN.pack([-2, 1]) == h("feffffff 01")
    mixed = P.Payload([(1, DataType.int8), (2, DataType.float32), (3, DataType.float64),
                       (4, DataType.int64), (5, DataType.uint16)])
    data = mixed.pack([-1, 0.5, -2.25, -3, 0x1234])
    assert data == h("ff 0000003f 00000000000002c0 fdffffffffffffff 3412")
    assert mixed.unpack(data) == {1: -1, 2: 0.5, 3: -2.25, 4: -3, 5: 0x1234}


def test_payload_errors_name_the_value_reference():
    with pytest.raises(ValueError, match="value reference 2 .uint8.: 256 is outside"):
        RIG_IN.pack([0, 256])
    with pytest.raises(ValueError, match="value reference 1 .int32.: 1.5 is not an integer"):
        RIG_IN.pack([1.5, 0])
    with pytest.raises(ValueError, match=r"no value for value reference\(s\) \[2\]"):
        RIG_IN.pack({1: 0})
    with pytest.raises(DcpDecodeError, match="4 bytes"):
        RIG_IN.unpack(b"\x00" * 4)
    with pytest.raises(ValueError, match="string is not supported"):
        P.Payload([(1, DataType.string)])
    with pytest.raises(ValueError, match="appears twice"):
        P.Payload([(1, DataType.uint8), (1, DataType.uint8)])


# --- .dcpx -------------------------------------------------------------------------------

def test_rig_description_round_trips_and_uses_schema_names():
    d = rig_description("127.0.0.1", 8090)
    xml = d.to_xml()
    assert SlaveDescription.from_xml(xml) == d
    text = xml.decode()
    for fragment in ('dcpMajorVersion="1"', 'dcpMinorVersion="0"', f'uuid="{RIG_UUID}"',
                     "<SoftRealTime/>",
                     '<Resolution numerator="1" denominator="1000" fixed="true"',
                     '<Control host="127.0.0.1" port="8090"/>', '<AvailablePort port="8090"/>',
                     '<Variable name="dac_code" valueReference="1"', '<Int32 start="0"/>',
                     '<Uint8 min="0" max="1" start="0"/>', '<Uint16 start="0"/>',
                     '<Uint64 start="0"/>', '<Output defaultSteps="1" fixedSteps="true">'):
        assert fragment in text, fragment
    # schema order of the children of dcpSlaveDescription
    order = [text.index(f"<{tag}") for tag in ("OpMode", "TimeRes", "TransportProtocols",
                                                "CapabilityFlags", "Variables")]
    assert order == sorted(order)
    assert [v.name for v in d.inputs] == ["dac_code", "enable", "command_for"]
    assert [v.name for v in d.outputs] == ["encoder_count", "status", "rig_time_ns",
                                           "sample", "applied_for"]
    assert d.payload(d.outputs[:4]) == RIG_OUT and d.payload(d.inputs[:2]) == RIG_IN
    assert d.payload(d.outputs[4:]) == P.Payload([(8, DataType.uint32)])  # applied_for
    assert d.payload(d.inputs[2:]) == P.Payload([(7, DataType.uint32)])   # command_for
    assert rig_description("h", 1, (1, 500)).time_resolutions == (TimeResolution(1, 500),)


HAND_WRITTEN_DCPX = b"""<?xml version="1.0" encoding="UTF-8"?>
<dcpSlaveDescription dcpMajorVersion="1" dcpMinorVersion="0" dcpSlaveName="io_box"
    uuid="0d3c8a3e-1c2b-4d5e-8f90-a1b2c3d4e5f6" variableNamingConvention="flat">
  <OpMode><HardRealTime/><SoftRealTime/></OpMode>
  <TimeRes>
    <Resolution numerator="1" denominator="2000"/>
    <ResolutionRange numeratorFrom="1" numeratorTo="10" denominator="1000"/>
  </TimeRes>
  <TransportProtocols>
    <UDP_IPv4 maxPduSize="1472">
      <Control host="10.0.0.5" port="5000"/>
      <DAT_input_output host="10.0.0.5">
        <AvailablePortRange from="5001" to="5010"/>
        <AvailablePort port="6000"/>
      </DAT_input_output>
    </UDP_IPv4>
  </TransportProtocols>
  <CapabilityFlags canAcceptConfigPdus="true"/>
  <Variables>
    <Variable name="u" valueReference="10" maxConsecMissedPdus="3">
      <Input><Float64 start="0.5" unit="V" min="-10" max="10"/></Input>
    </Variable>
    <Variable name="q" valueReference="11">
      <Output defaultSteps="2"><Int64/></Output>
    </Variable>
    <Variable name="gain" valueReference="12">
      <Parameter><Float32 start="2"/></Parameter>
    </Variable>
  </Variables>
</dcpSlaveDescription>
"""


def test_reads_a_hand_written_description():
    d = SlaveDescription.from_xml(HAND_WRITTEN_DCPX)
    assert (d.name, d.host, d.port, d.max_pdu_size) == ("io_box", "10.0.0.5", 5000, 1472)
    assert d.op_modes == {OpMode.HRT, OpMode.SRT}
    assert d.supports_time_resolution(1, 2000) and d.supports_time_resolution(2, 4000)
    assert d.supports_time_resolution(7, 1000) and not d.supports_time_resolution(11, 1000)
    assert d.accepts_dat_port(5005) and d.accepts_dat_port(6000)
    assert not d.accepts_dat_port(5000)
    u, q, gain = d.variables
    assert (u.causality, u.data_type, u.start, u.unit, u.min, u.max,
            u.max_consec_missed_pdus) == (Causality.INPUT, DataType.float64, 0.5, "V",
                                          -10.0, 10.0, 3)
    assert (q.causality, q.data_type, q.start, q.default_steps) == (
        Causality.OUTPUT, DataType.int64, None, 2)
    assert (gain.causality, gain.data_type, gain.start) == (
        Causality.PARAMETER, DataType.float32, 2.0)
    assert SlaveDescription.from_xml(d.to_xml()) == d


@pytest.mark.parametrize("change, fragment", [
    (("<Input><Float64 start=\"0.5\"", "<Input><Float64"), "Input needs a start value"),
    (('valueReference="11"', 'valueReference="10"'), "duplicate variable value reference"),
    (("<Int64/>", "<Int9/>"), "no supported data type element"),
    (('dcpMajorVersion="1"', 'dcpMajorVersion="2"'), "DCP version 2.0"),
    (("<UDP_IPv4", "<TCP_IPv4"), "no <UDP_IPv4>"),
    (('port="5000"', 'port="x"'), "attribute port='x' is not valid"),
    (("</Variables>", "</Variable>"), "not well-formed XML"),
])
def test_invalid_descriptions_are_reported(change, fragment):
    old, new = change
    text = HAND_WRITTEN_DCPX.decode()
    if old == "<UDP_IPv4":
        text = text.replace("</UDP_IPv4>", "</TCP_IPv4>")
    with pytest.raises(DcpDescriptionError, match=fragment.replace("(", r"\(")):
        SlaveDescription.from_xml(text.replace(old, new, 1), source="io_box.dcpx")


def test_variable_checks_values():
    v = Variable("status", 4, Causality.OUTPUT, DataType.uint16)
    assert v.check_value(65535) == 65535
    with pytest.raises(ValueError, match=r"value 70000 is outside \[0, 65535\]"):
        v.check_value(70000)
    with pytest.raises(DcpDescriptionError, match=r"start -1 is outside"):
        Variable("status", 4, Causality.OUTPUT, DataType.uint16, start=-1)
    with pytest.raises(DcpDescriptionError, match="unit on Float32/Float64 only"):
        Variable("n", 1, Causality.OUTPUT, DataType.int32, unit="counts")


# --- serial framing ----------------------------------------------------------------------

def test_crc16_ccitt_false():
    assert crc16(b"123456789") == crc16_ccitt_false(b"123456789") == 0x29B1  # check value
    rng = random.Random(7)
    for n in (0, 1, 5, 64, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        # binascii.crc_hqx: CRC-CCITT, poly 0x1021, not reflected: an independent oracle
        assert crc16(data) == crc16_ccitt_false(data) == binascii.crc_hqx(data, 0xFFFF)


@pytest.mark.parametrize("raw, encoded", [   # Cheshire & Baker / Wikipedia examples
    ("00", "01 01"),
    ("00 00", "01 01 01"),
    ("00 11 00", "01 02 11 01"),
    ("11 22 00 33", "03 11 22 02 33"),
    ("11 22 33 44", "05 11 22 33 44"),
    ("11 00 00 00", "02 11 01 01 01"),
])
def test_cobs_vectors(raw, encoded):
    assert cobs_encode(h(raw)) == h(encoded)
    assert cobs_decode(h(encoded)) == h(raw)


def test_cobs_long_blocks():
    # Wikipedia "Consistent Overhead Byte Stuffing", examples 7 to 11
    assert cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255))
    assert cobs_encode(b"\x00" + bytes(range(1, 255))) == (b"\x01\xff"
                                                          + bytes(range(1, 255)))
    assert cobs_encode(bytes(range(1, 256))) == (b"\xff" + bytes(range(1, 255))
                                                 + b"\x02\xff")
    assert cobs_encode(bytes(range(2, 256)) + b"\x00") == (b"\xff" + bytes(range(2, 256))
                                                          + b"\x01\x01")
    assert cobs_encode(bytes(range(3, 256)) + b"\x00\x01") == (
        b"\xfe" + bytes(range(3, 256)) + b"\x02\x01")
    rng = random.Random(3)
    for n in (0, 1, 253, 254, 255, 508, 1000):
        data = bytes(rng.choice((0, 0, rng.randrange(256))) for _ in range(n))
        enc = cobs_encode(data)
        assert 0 not in enc and cobs_decode(enc) == data
        assert len(enc) <= n + n // 254 + 1
        run = bytes(rng.randrange(1, 256) for _ in range(n))
        assert cobs_decode(cobs_encode(run)) == run
    assert cobs_decode(b"\xff" + bytes(range(1, 255)) + b"\x01") == bytes(range(1, 255))
    for bad in ("00", "05 11 22", "02 00"):
        with pytest.raises(CobsError):
            cobs_decode(h(bad))


def test_frame_worked_example():
    # RSP_ack(resp_seq_id=0, sender=1) = b0 00 00 01; crc16 = 0x6530 -> bytes 30 65
    assert binascii.crc_hqx(h("b0 00 00 01"), 0xFFFF) == 0x6530
    assert encode_frame(h("b0 00 00 01")) == h("02 b0 01 04 01 30 65 00")


def test_frame_decoder_drops_and_counts_corruption():
    rng = random.Random(11)
    pdus = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60))) for _ in range(40)]
    stream = b"".join(encode_frame(p) for p in pdus)
    dec = FrameDecoder()
    got = []
    for i in range(0, len(stream), 7):  # arbitrary chunking
        got += dec.feed(stream[i:i + 7])
    assert got == pdus and dec.frames == 40 and dec.dropped == 0

    good = encode_frame(h("e0 01 0b"))
    flipped = bytearray(good)
    flipped[2] ^= 0x10                       # one bit of the PDU: CRC catches it
    truncated = good[:3] + b"\x00"           # COBS block runs past the end
    garbage = bytes([0x07, 0x55, 0x00])      # 6 bytes announced, 1 present
    short = encode_frame(b"")                # CRC only, no PDU byte
    dec = FrameDecoder(max_pdu=32)
    out = dec.feed(b"\x00\x00" + bytes(flipped) + truncated + garbage + short
                   + b"\x01" * 200 + b"\x00" + good)
    assert out == [h("e0 01 0b")]
    assert (dec.crc_errors, dec.cobs_errors, dec.too_short, dec.oversize) == (1, 2, 1, 1)
    assert dec.frames == 1
