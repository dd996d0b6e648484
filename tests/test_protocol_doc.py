"""hardware/PROTOCOL.md against the code: the note a firmware author implements from
must say what the code sends, byte for byte.

The truth is the code: the .dcpx is ``rig_description``'s, the DAT payload layouts are
the rig description's payloads of the variables ``hardware.backends.DcpBackend``
configures (COMMAND, SAMPLE), the bytes are decoded with ``hardware.dcp.pdu``. The
document is only parsed: its tables, its examples and the comments of its captured
session. No network; the whole file runs in well under a second.
"""
from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

from hardware.backends import COMMAND, SAMPLE
from hardware.dcp import pdu as P
from hardware.dcp.constants import DATA_TYPE_SIZE, REQUEST_TYPE_IDS, PduType, State
from hardware.rig import rig_description
from hardware.dcp.master import DcpMaster
from hardware.dcp.serial_link import encode_frame

DOC = (Path(__file__).resolve().parents[1] / "hardware" / "PROTOCOL.md").read_text()
HEX = r"[0-9a-f]{2}(?: [0-9a-f]{2})*"

_master_defaults = inspect.signature(DcpMaster.__init__).parameters
INPUT_DATA_ID = _master_defaults["input_data_id"].default    # master -> rig
OUTPUT_DATA_ID = _master_defaults["output_data_id"].default  # rig -> master


def section(title: str) -> str:
    """The text of the section whose heading starts with ``title`` (e.g. "## 2.", "### 3.5")."""
    level = title.split()[0]
    match = re.search(rf"^{re.escape(title)}.*?$(.*?)(?=^#{{2,{len(level)}}} |\Z)", DOC, re.M | re.S)
    assert match, f"PROTOCOL.md has no section {title!r}"
    return match.group(1)


def the_rig():
    """The rig's description at the host and port the document's section 2 names."""
    host, port = re.search(r'rig_description\("([^"]+)", (\d+)\)', section("## 2.")).groups()
    return rig_description(host, int(port))


def payload_of(data_id: int):
    """The DAT payload layout the adapter configures for ``data_id``."""
    names = {INPUT_DATA_ID: COMMAND, OUTPUT_DATA_ID: SAMPLE}[data_id]
    return the_rig().payload(names)


def layout(data_id: int) -> list[tuple[int, str, str]]:
    """(offset in the payload, data type, variable name) of each position, from the code."""
    rig, offset, rows = the_rig(), 0, []
    for vr, data_type in payload_of(data_id).entries:
        rows.append((offset, data_type.name, rig.variable(vr).name))
        offset += DATA_TYPE_SIZE[data_type]
    return rows


def decode_hex(text: str) -> P.Pdu:
    return P.decode(bytes.fromhex(text.replace(" ", "")))


def values_of(dat: P.DatInputOutput) -> dict[str, int]:
    """A DAT_input_output's fields and payload values by name (``seq`` is pdu_seq_id)."""
    rig = the_rig()
    raw = payload_of(dat.data_id).unpack(dat.payload)
    return {"seq": dat.pdu_seq_id, **{rig.variable(vr).name: value for vr, value in raw.items()}}


#: how the prose names a value: word -> (key of values_of, scale)
ALIASES = {"encoder": ("encoder_count", 1), "rig_time": ("rig_time_ns", 1)}
_NUMBER = r"(-?(?:0x[0-9A-Fa-f]+|\d+))( ms)?"


def stated_values(text: str) -> dict[str, int]:
    """The ``name value`` pairs in a piece of prose ("sample 8, rig_time 8 ms, ..."),
    outside parentheses (explanations)."""
    names = set(COMMAND) | set(SAMPLE) | {"seq"}
    stated = {}
    for word, number, ms in re.findall(rf"\b(\w+) {_NUMBER}", re.sub(r"\([^)]*\)", "", text)):
        key, _ = ALIASES.get(word, (word, 1))
        if key in names:
            stated[key] = int(number, 0) * (1_000_000 if ms else 1)
    return stated


# --- (a) the .dcpx ------------------------------------------------------------------------

def test_dcpx_listing_is_rig_description():
    listing = re.search(r"```xml\n(.*?)```", section("## 2."), re.S).group(1)
    assert listing == the_rig().to_xml().decode()


# --- (b) the DAT examples of section 3.5 ---------------------------------------------------

def test_dat_examples_decode_to_the_values_the_text_states():
    text = section("### 3.5")
    examples = text[text.index("Examples:"):]
    pieces = re.split(rf"`({HEX})`", examples)  # prose, bytes, prose, bytes, ...
    pairs = list(zip(pieces[0::2], pieces[1::2]))
    assert {decode_hex(h).data_id for _, h in pairs} == {INPUT_DATA_ID, OUTPUT_DATA_ID}
    for prose, hex_text in pairs:
        dat = decode_hex(hex_text)
        assert isinstance(dat, P.DatInputOutput)
        values = values_of(dat)
        assert stated_values(prose) == values, f"{hex_text!r} decodes to {values}"


# --- (c) the captured session -------------------------------------------------------------

def capture_lines() -> list[tuple[str, str, str]]:
    """(direction, bytes, comment) of every line of the example capture."""
    text = DOC[DOC.index("A full session on loopback"):]
    block = re.search(r"```\n(.*?)```", text, re.S).group(1)
    lines = [re.fullmatch(rf"(M->S|S->M)  ({HEX})\s+(\S.*)", line) for line in block.splitlines()]
    assert all(lines), "every capture line is 'M->S|S->M  bytes  comment'"
    return [m.groups() for m in lines]


def test_capture_lines_are_the_pdus_their_comments_name():
    lines = capture_lines()
    assert len(lines) > 40
    for direction, hex_text, comment in lines:
        pdu = decode_hex(hex_text)
        assert pdu.encode().hex(" ") == hex_text
        first = comment.split()[0].rstrip(",:")
        if first in State.__members__:  # a state name alone: the NTF announcing it
            assert pdu.type_id == PduType.NTF_state_changed and pdu.state_id == State[first], comment
        else:
            assert pdu.type_id == PduType[first], f"{hex_text} is {pdu.name}, the comment says {comment!r}"
        is_request = pdu.type_id in REQUEST_TYPE_IDS
        assert (direction == "M->S") == is_request or pdu.type_id == PduType.DAT_input_output, comment
        if pdu.type_id == PduType.DAT_input_output:
            assert (direction == "M->S") == (pdu.data_id == INPUT_DATA_ID), comment


def test_capture_dat_comments_state_decoded_values():
    for _, hex_text, comment in capture_lines():
        pdu = decode_hex(hex_text)
        if pdu.type_id == PduType.DAT_input_output:
            values = values_of(pdu)
            stated = stated_values(comment)
            assert stated == {k: values[k] for k in stated}, f"{hex_text}: {values}"


def test_capture_deadline_verdicts_follow_the_check():
    """"on time" when a sample's applied_for is the previous sample's number (the one the
    master answered), "late" otherwise: the rule of section 5 and BallScrewRig."""
    previous, verdicts = None, 0
    for direction, hex_text, comment in capture_lines():
        pdu = decode_hex(hex_text)
        if pdu.type_id != PduType.DAT_input_output or direction != "S->M":
            continue
        values = values_of(pdu)
        for verdict, on_time in (("on time", True), ("late", False)):
            if comment.endswith(verdict):
                assert (values["applied_for"] == previous) is on_time, comment
                verdicts += 1
        previous = values["sample"]
    assert verdicts >= 2


# --- (d) the payload tables against what DcpBackend configures -----------------------------

def payload_table() -> dict[int, tuple[int, list[tuple[int, str, str]]]]:
    """{data_id: (size, [(offset, type, name)])} from section 3.5's two-column table."""
    text = section("### 3.5")
    head = re.search(r"^\| data_id (\d+) .*?, (\d+) bytes \| \| data_id (\d+) .*?, (\d+) bytes \| \|$",
                     text, re.M)
    assert head, "section 3.5 has the table of the rig's payloads"
    left, right = [], []
    for row in re.findall(r"^\|(.*)\|$", text[head.end():], re.M):
        cells = [c.strip() for c in row.split("|")]
        if set("".join(cells)) <= set("-:"):
            continue
        for column, (where, name) in ((left, cells[0:2]), (right, cells[2:4])):
            if where:
                offset, type_name = re.fullmatch(r"offset (\d+), (\w+)", where).groups()
                column.append((int(offset), type_name, name))
    d1, s1, d2, s2 = map(int, head.groups())
    return {d1: (s1, left), d2: (s2, right)}


@pytest.mark.parametrize("data_id", [INPUT_DATA_ID, OUTPUT_DATA_ID])
def test_payload_table_matches_the_configuration(data_id):
    size, rows = payload_table()[data_id]
    assert rows == layout(data_id)
    assert size == payload_of(data_id).size


def test_capture_configures_the_payloads_of_the_table():
    """CFG_input and CFG_output of the capture: the positions, value references and
    source types of DcpBackend's payloads, in order."""
    inputs, outputs = [], []
    for _, hex_text, _ in capture_lines():
        pdu = decode_hex(hex_text)
        if isinstance(pdu, P.CfgInput):
            inputs.append((pdu.data_id, pdu.pos, pdu.target_vr, pdu.source_data_type))
        elif isinstance(pdu, P.CfgOutput):
            outputs.append((pdu.data_id, pdu.pos, pdu.source_vr))
    assert inputs == [(INPUT_DATA_ID, pos, vr, t) for pos, (vr, t) in enumerate(payload_of(INPUT_DATA_ID).entries)]
    assert outputs == [(OUTPUT_DATA_ID, pos, vr) for pos, (vr, _) in enumerate(payload_of(OUTPUT_DATA_ID).entries)]


def test_dat_sizes_in_the_capture():
    for _, hex_text, comment in capture_lines():
        pdu = decode_hex(hex_text)
        if pdu.type_id == PduType.DAT_input_output:
            assert len(pdu.payload) == payload_of(pdu.data_id).size, comment


# --- the other examples ---------------------------------------------------------------------

def test_section_3_examples_are_whole_pdus():
    examples = re.findall(rf"`({HEX})`", section("## 3."))
    assert len(examples) > 20
    for hex_text in examples:
        assert decode_hex(hex_text).encode().hex(" ") == hex_text


def test_serial_worked_examples():
    text = section("## 7.")
    pdus = re.findall(rf"^\s+PDU\s+({HEX})$", text, re.M)
    frames = re.findall(rf"^\s+frame\s+({HEX})$", text, re.M)
    inline = re.search(rf"= `({HEX})`, CRC 0x[0-9A-F]{{4}}:\nframe `({HEX})`", text)
    assert len(pdus) == len(frames) >= 2 and inline
    for pdu_hex, frame_hex in [*zip(pdus, frames), inline.groups()]:
        assert encode_frame(bytes.fromhex(pdu_hex.replace(" ", ""))).hex(" ") == frame_hex
