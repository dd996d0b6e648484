"""The .dcpx slave description: write and read (the rig's own is in hardware/rig.py).

Element and attribute names follow the DCP 1.0 schema as DCPLib ships it
(include/xml/dcp/xml/XSD.hpp, DcpSlaveDescriptionWriter.hpp): root
``dcpSlaveDescription`` with children in schema order ``OpMode``, ``TimeRes``,
``TransportProtocols``, ``CapabilityFlags``, ``Variables``; a variable is
``<Variable name valueReference>`` holding ``<Input>``, ``<Output>`` or ``<Parameter>``,
which hold one data type element: ``Int8 Int16 Int32 Int64 Uint8 Uint16 Uint32 Uint64
Float32 Float64`` (note ``Uint``, not ``UInt``). Inputs and parameters require ``start``.
"""
from __future__ import annotations

import enum
import os
import uuid as uuid_module
from dataclasses import dataclass, field
from typing import Iterable

from lxml import etree

from .constants import (DATA_TYPE_FORMAT, DCP_MAJOR_VERSION, DCP_MINOR_VERSION,
                        FLOAT_TYPES, INTEGER_RANGE, DataType, OpMode)
from .errors import DcpDescriptionError
from .pdu import Payload


class Causality(str, enum.Enum):
    """Which element holds the variable's type: ``<Input>``, ``<Output>``, ``<Parameter>``."""

    INPUT = "Input"
    OUTPUT = "Output"
    PARAMETER = "Parameter"


#: .dcpx element name of each data type
TYPE_ELEMENT: dict[DataType, str] = {
    DataType.int8: "Int8", DataType.int16: "Int16", DataType.int32: "Int32",
    DataType.int64: "Int64", DataType.uint8: "Uint8", DataType.uint16: "Uint16",
    DataType.uint32: "Uint32", DataType.uint64: "Uint64", DataType.float32: "Float32",
    DataType.float64: "Float64",
}
_ELEMENT_TYPE = {v: k for k, v in TYPE_ELEMENT.items()}

_OP_MODE_ELEMENT = {OpMode.HRT: "HardRealTime", OpMode.SRT: "SoftRealTime",
                    OpMode.NRT: "NonRealTime"}
_ELEMENT_OP_MODE = {v: k for k, v in _OP_MODE_ELEMENT.items()}


@dataclass(frozen=True)
class Variable:
    """One variable of a slave.

    Parameters
    ----------
    name : str
        Unique name (flat naming convention).
    value_reference : int
        Unique uint64, the id used in CFG_input/CFG_output.
    causality : Causality
    data_type : DataType
        A fixed-size numeric type.
    start : int or float or None
        Start value; required for inputs and parameters.
    description : str
    unit : str or None
        Unit (float types only: the schema has ``unit`` for Float32/Float64 alone).
    min, max : int or float or None
        Declared range.
    default_steps : int
        Outputs: default CFG_steps (``defaultSteps``), fixed (``fixedSteps="true"``).
    max_consec_missed_pdus : int or None
        Inputs: ``maxConsecMissedPdus``.
    """

    name: str
    value_reference: int
    causality: Causality
    data_type: DataType
    start: int | float | None = None
    description: str = ""
    unit: str | None = None
    min: int | float | None = None
    max: int | float | None = None
    default_steps: int = 1
    max_consec_missed_pdus: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "causality", Causality(self.causality))
        object.__setattr__(self, "data_type", DataType(self.data_type))
        where = f"variable {self.name!r} (vr {self.value_reference})"
        if not self.name:
            raise DcpDescriptionError("a variable needs a name")
        if not 0 <= self.value_reference < 2**64:
            raise DcpDescriptionError(f"{where}: value reference outside uint64")
        if self.data_type not in DATA_TYPE_FORMAT:
            raise DcpDescriptionError(f"{where}: data type {self.data_type.name} is not "
                                      f"supported (fixed-size numeric types only)")
        if self.causality is not Causality.OUTPUT and self.start is None:
            raise DcpDescriptionError(f"{where}: {self.causality.value} needs a start value")
        for label in ("start", "min", "max"):
            value = getattr(self, label)
            if value is not None:
                try:
                    object.__setattr__(self, label, self.check_value(value, label))
                except ValueError as exc:
                    raise DcpDescriptionError(str(exc)) from None
        if self.unit is not None and self.data_type not in FLOAT_TYPES:
            raise DcpDescriptionError(f"{where}: the schema allows a unit on Float32/Float64 "
                                      f"only, not on {self.data_type.name}")
        if self.default_steps < 1:
            raise DcpDescriptionError(f"{where}: default_steps must be >= 1")

    def check_value(self, value, label: str = "value") -> int | float:
        """Return ``value`` converted to the variable's type; ValueError if it does not fit."""
        where = f"variable {self.name!r} (vr {self.value_reference}, {self.data_type.name})"
        if self.data_type in FLOAT_TYPES:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{where}: {label} {value!r} is not a number")
            return float(value)
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ValueError(f"{where}: {label} {value!r} is not an integer")
        lo, hi = INTEGER_RANGE[self.data_type]
        if not lo <= value <= hi:
            raise ValueError(f"{where}: {label} {value} is outside [{lo}, {hi}]")
        return value


@dataclass(frozen=True)
class TimeResolution:
    """One ``<Resolution>``: numerator/denominator seconds per step."""

    numerator: int
    denominator: int
    fixed: bool = True
    recommended: bool = True

    @property
    def seconds(self) -> float:
        return self.numerator / self.denominator


@dataclass(frozen=True)
class SlaveDescription:
    """A DCP slave description (.dcpx), restricted to what this package uses.

    Parameters
    ----------
    name : str
        ``dcpSlaveName``.
    uuid : uuid.UUID
        The slave's identity; STC_register must carry the same 16 bytes.
    variables : sequence of Variable
    host, port : str, int
        UDP_IPv4 ``<Control host port>``: where the slave receives control PDUs.
    time_resolutions : sequence of TimeResolution
    op_modes : set of OpMode
        Supported operating modes (this package implements SRT).
    dat_host : str or None
        ``<DAT_input_output host>``; ``None`` (or empty) means ``host``.
    dat_ports : sequence of (from, to)
        Ports on which the slave can receive DAT_input_output (inclusive ranges; one
        port is written as ``<AvailablePort>``). Empty: the control port only.
    param_ports : sequence of (from, to)
        Ports on which the slave can receive DAT_parameter (``<DAT_parameter>``); empty:
        none (DCPLib then refuses every CFG_param_network_information).
    """

    name: str
    uuid: uuid_module.UUID
    variables: tuple[Variable, ...]
    host: str
    port: int
    time_resolutions: tuple[TimeResolution, ...] = (TimeResolution(1, 1000),)
    op_modes: frozenset[OpMode] = frozenset({OpMode.SRT})
    dat_host: str | None = None
    dat_ports: tuple[tuple[int, int], ...] = ()
    param_ports: tuple[tuple[int, int], ...] = ()
    max_pdu_size: int = 65507
    can_accept_config_pdus: bool = True
    can_handle_reset: bool = True
    can_handle_variable_steps: bool = False
    can_monitor_heartbeat: bool = False
    description: str = ""
    generation_tool: str = "ballscrew-cosim hardware.dcp"
    time_resolution_ranges: tuple[tuple[int, int, int], ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "uuid", uuid_module.UUID(str(self.uuid)))
        object.__setattr__(self, "variables", tuple(self.variables))
        object.__setattr__(self, "time_resolutions", tuple(self.time_resolutions))
        object.__setattr__(self, "op_modes", frozenset(OpMode(m) for m in self.op_modes))
        object.__setattr__(self, "dat_ports", tuple(tuple(r) for r in self.dat_ports))
        object.__setattr__(self, "param_ports", tuple(tuple(r) for r in self.param_ports))
        object.__setattr__(self, "dat_host", self.dat_host or self.host)
        names = [v.name for v in self.variables]
        vrs = [v.value_reference for v in self.variables]
        for label, items in (("name", names), ("value reference", vrs)):
            dup = sorted({x for x in items if items.count(x) > 1}, key=str)
            if dup:
                raise DcpDescriptionError(f"slave {self.name!r}: duplicate variable "
                                          f"{label}(s) {dup}")
        if not 0 < self.port < 65536:
            raise DcpDescriptionError(f"slave {self.name!r}: control port {self.port} "
                                      f"outside 1..65535")
        if not self.time_resolutions and not self.time_resolution_ranges:
            raise DcpDescriptionError(f"slave {self.name!r}: no time resolution")

    # --- look-ups ---------------------------------------------------------------------
    def variable(self, key: str | int) -> Variable:
        """The variable with this name (str) or value reference (int)."""
        for v in self.variables:
            if (v.name == key) if isinstance(key, str) else (v.value_reference == key):
                return v
        raise KeyError(f"slave {self.name!r} has no variable {key!r}; it has "
                       f"{[v.name for v in self.variables]}")

    @property
    def inputs(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.causality is Causality.INPUT)

    @property
    def outputs(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.causality is Causality.OUTPUT)

    @property
    def parameters(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.causality is Causality.PARAMETER)

    def payload(self, variables: Iterable[Variable | str | int]) -> Payload:
        """The DAT payload layout of these variables, in this order, in their types."""
        vs = [v if isinstance(v, Variable) else self.variable(v) for v in variables]
        return Payload([(v.value_reference, v.data_type) for v in vs])

    def supports_time_resolution(self, numerator: int, denominator: int) -> bool:
        """Whether CFG_time_res numerator/denominator is allowed by ``<TimeRes>``."""
        if numerator <= 0 or denominator <= 0:
            return False
        for r in self.time_resolutions:
            if r.numerator * denominator == numerator * r.denominator:
                return True
        return any(den == denominator and lo <= numerator <= hi
                   for lo, hi, den in self.time_resolution_ranges)

    def accepts_dat_port(self, port: int) -> bool:
        """Whether the slave can receive DAT_input_output on ``port``."""
        if not self.dat_ports:
            return port == self.port
        return any(lo <= port <= hi for lo, hi in self.dat_ports)

    def accepts_param_port(self, port: int) -> bool:
        """Whether the slave can receive DAT_parameter on ``port``."""
        return any(lo <= port <= hi for lo, hi in self.param_ports)

    # --- XML --------------------------------------------------------------------------
    def to_xml(self) -> bytes:
        """The .dcpx document (UTF-8, with XML declaration)."""
        root = etree.Element("dcpSlaveDescription")
        root.set("dcpMajorVersion", str(DCP_MAJOR_VERSION))
        root.set("dcpMinorVersion", str(DCP_MINOR_VERSION))
        root.set("dcpSlaveName", self.name)
        root.set("uuid", str(self.uuid))
        if self.description:
            root.set("description", self.description)
        if self.generation_tool:
            root.set("generationTool", self.generation_tool)
        root.set("variableNamingConvention", "flat")

        op = etree.SubElement(root, "OpMode")
        for mode in (OpMode.HRT, OpMode.SRT, OpMode.NRT):  # schema order
            if mode in self.op_modes:
                etree.SubElement(op, _OP_MODE_ELEMENT[mode])

        tr = etree.SubElement(root, "TimeRes")
        for r in self.time_resolutions:
            etree.SubElement(tr, "Resolution", numerator=str(r.numerator),
                             denominator=str(r.denominator), fixed=_bool(r.fixed),
                             recommended=_bool(r.recommended))
        for lo, hi, den in self.time_resolution_ranges:
            etree.SubElement(tr, "ResolutionRange", numeratorFrom=str(lo),
                             numeratorTo=str(hi), denominator=str(den))

        self._xml_transport(etree.SubElement(root, "TransportProtocols"))
        etree.SubElement(root, "CapabilityFlags",
                         canAcceptConfigPdus=_bool(self.can_accept_config_pdus),
                         canHandleReset=_bool(self.can_handle_reset),
                         canHandleVariableSteps=_bool(self.can_handle_variable_steps),
                         canMonitorHeartbeat=_bool(self.can_monitor_heartbeat),
                         canProvideLogOnRequest="false",
                         canProvideLogOnNotification="false")
        variables = etree.SubElement(root, "Variables")
        for v in self.variables:
            _xml_variable(variables, v)
        return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)

    def _xml_transport(self, tp) -> None:
        udp = etree.SubElement(tp, "UDP_IPv4")
        if self.max_pdu_size != 65507:
            udp.set("maxPduSize", str(self.max_pdu_size))
        etree.SubElement(udp, "Control", host=self.host, port=str(self.port))
        _xml_ports(etree.SubElement(udp, "DAT_input_output", host=self.dat_host),
                   self.dat_ports or ((self.port, self.port),))
        if self.param_ports:
            _xml_ports(etree.SubElement(udp, "DAT_parameter", host=self.dat_host), self.param_ports)

    def write(self, path: str | os.PathLike) -> None:
        """Write the .dcpx file."""
        with open(path, "wb") as f:
            f.write(self.to_xml())

    @classmethod
    def from_xml(cls, data: bytes | str, source: str = "<string>") -> "SlaveDescription":
        """Read a .dcpx document (this package's subset: UDP_IPv4, numeric variables)."""
        if isinstance(data, str):
            data = data.encode()
        try:
            root = etree.fromstring(data)
        except etree.XMLSyntaxError as exc:
            raise DcpDescriptionError(f"{source}: not well-formed XML: {exc}") from None
        return _Reader(source).slave(root)

    @classmethod
    def read(cls, path: str | os.PathLike) -> "SlaveDescription":
        """Read a .dcpx file."""
        with open(path, "rb") as f:
            return cls.from_xml(f.read(), source=os.fspath(path))


def _xml_ports(parent, ranges) -> None:
    for lo, hi in ranges:
        if lo == hi:
            etree.SubElement(parent, "AvailablePort", port=str(lo))
        else:
            etree.SubElement(parent, "AvailablePortRange", **{"from": str(lo), "to": str(hi)})


def _xml_variable(parent, v: Variable) -> None:
    ve = etree.SubElement(parent, "Variable", name=v.name,
                          valueReference=str(v.value_reference))
    if v.description:
        ve.set("description", v.description)
    if v.max_consec_missed_pdus is not None:
        ve.set("maxConsecMissedPdus", str(v.max_consec_missed_pdus))
    ce = etree.SubElement(ve, v.causality.value)
    if v.causality is Causality.OUTPUT:
        ce.set("defaultSteps", str(v.default_steps))
        ce.set("fixedSteps", "true")
    te = etree.SubElement(ce, TYPE_ELEMENT[v.data_type])
    for label in ("min", "max"):
        if getattr(v, label) is not None:
            te.set(label, _number(getattr(v, label)))
    if v.unit is not None:
        te.set("unit", v.unit)
    if v.start is not None:
        te.set("start", _number(v.start))


def _bool(value: bool) -> str:
    return "true" if value else "false"


def _number(value: int | float) -> str:
    return repr(float(value)) if isinstance(value, float) else str(int(value))


class _Reader:
    """Parse the elements; every error names the file and the element."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, element, message: str):
        line = getattr(element, "sourceline", None)
        where = f"{self.source}:{line}" if line else self.source
        raise DcpDescriptionError(f"{where}: <{element.tag}>: {message}")

    def attr(self, element, name: str, convert=str, default=None, required=False):
        raw = element.get(name)
        if raw is None:
            if required:
                self.fail(element, f"attribute {name!r} is required")
            return default
        try:
            return convert(raw.strip())
        except ValueError:
            self.fail(element, f"attribute {name}={raw!r} is not valid")

    def child(self, element, tag: str, required=True):
        found = element.find(tag)
        if found is None and required:
            self.fail(element, f"element <{tag}> is missing")
        return found

    def slave(self, root) -> SlaveDescription:
        if root.tag != "dcpSlaveDescription":
            self.fail(root, "the root element must be <dcpSlaveDescription>")
        major = self.attr(root, "dcpMajorVersion", int, required=True)
        minor = self.attr(root, "dcpMinorVersion", int, required=True)
        if (major, minor) != (DCP_MAJOR_VERSION, DCP_MINOR_VERSION):
            self.fail(root, f"DCP version {major}.{minor}; this package implements "
                            f"{DCP_MAJOR_VERSION}.{DCP_MINOR_VERSION}")
        op_modes = {_ELEMENT_OP_MODE[e.tag] for e in self.child(root, "OpMode")
                    if e.tag in _ELEMENT_OP_MODE}
        resolutions, ranges = self.time_res(self.child(root, "TimeRes"))
        flags = self.child(root, "CapabilityFlags")

        def flag(name):
            return self.attr(flags, name, _parse_bool, False)

        variables = [self.variable(e) for e in self.child(root, "Variables")
                     if e.tag == "Variable"]
        try:
            return SlaveDescription(
                name=self.attr(root, "dcpSlaveName", required=True),
                uuid=self.attr(root, "uuid", uuid_module.UUID, required=True),
                variables=tuple(variables),
                time_resolutions=resolutions, op_modes=frozenset(op_modes),
                can_accept_config_pdus=flag("canAcceptConfigPdus"),
                can_handle_reset=flag("canHandleReset"),
                can_handle_variable_steps=flag("canHandleVariableSteps"),
                can_monitor_heartbeat=flag("canMonitorHeartbeat"),
                description=root.get("description", ""),
                generation_tool=root.get("generationTool", ""),
                time_resolution_ranges=ranges,
                **self.udp(self.child(root, "TransportProtocols")))
        except DcpDescriptionError as exc:
            raise DcpDescriptionError(f"{self.source}: {exc}") from None

    def time_res(self, element):
        resolutions, ranges = [], []
        for e in element:
            if e.tag == "Resolution":
                resolutions.append(TimeResolution(
                    self.attr(e, "numerator", int, 1), self.attr(e, "denominator", int, 1000),
                    self.attr(e, "fixed", _parse_bool, True),
                    self.attr(e, "recommended", _parse_bool, False)))
            elif e.tag == "ResolutionRange":
                ranges.append((self.attr(e, "numeratorFrom", int, required=True),
                               self.attr(e, "numeratorTo", int, required=True),
                               self.attr(e, "denominator", int, required=True)))
        return tuple(resolutions), tuple(ranges)

    def udp(self, tp) -> dict:
        udp = self.child(tp, "UDP_IPv4", required=False)
        if udp is None:
            self.fail(tp, "no <UDP_IPv4>: this package speaks DCP over UDP_IPv4")
        control = self.child(udp, "Control")
        dat = self.child(udp, "DAT_input_output", required=False)
        return dict(host=self.attr(control, "host", required=True),
                    port=self.attr(control, "port", int, required=True),
                    dat_host=(dat.get("host") or None) if dat is not None else None,
                    dat_ports=self.ports(dat),
                    param_ports=self.ports(self.child(udp, "DAT_parameter", required=False)),
                    max_pdu_size=self.attr(udp, "maxPduSize", int, 65507))

    def ports(self, element) -> tuple[tuple[int, int], ...]:
        """The AvailablePort / AvailablePortRange of a DAT element, as inclusive ranges."""
        ranges = []
        for e in (element if element is not None else ()):
            if e.tag == "AvailablePort":
                p = self.attr(e, "port", int, required=True)
                ranges.append((p, p))
            elif e.tag == "AvailablePortRange":
                ranges.append((self.attr(e, "from", int, required=True), self.attr(e, "to", int, required=True)))
        return tuple(ranges)

    def variable(self, e) -> Variable:
        name = self.attr(e, "name", required=True)
        vr = self.attr(e, "valueReference", int, required=True)
        holder = next((c for c in e if c.tag in {c.value for c in Causality}), None)
        if holder is None:
            self.fail(e, f"variable {name!r}: no <Input>, <Output> or <Parameter> (structural "
                         f"parameters are not supported)")
        te = next((c for c in holder if c.tag in _ELEMENT_TYPE), None)
        if te is None:
            self.fail(holder, f"variable {name!r}: no supported data type element "
                              f"({', '.join(_ELEMENT_TYPE)})")
        data_type = _ELEMENT_TYPE[te.tag]
        num = float if data_type in FLOAT_TYPES else int

        def number(label):
            raw = te.get(label)
            if raw is None:
                return None
            parts = raw.split()  # the schema allows a list (arrays): scalars only here
            if len(parts) != 1:
                self.fail(te, f"variable {name!r}: {label}={raw!r}: only scalars supported")
            try:
                return num(parts[0])
            except ValueError:
                self.fail(te, f"variable {name!r}: {label}={raw!r} is not a {data_type.name}")

        try:
            return Variable(
                name=name, value_reference=vr, causality=Causality(holder.tag),
                data_type=data_type, start=number("start"),
                description=e.get("description", ""), unit=te.get("unit"),
                min=number("min"), max=number("max"),
                default_steps=self.attr(holder, "defaultSteps", int, 1),
                max_consec_missed_pdus=self.attr(e, "maxConsecMissedPdus", int))
        except DcpDescriptionError as exc:
            self.fail(e, str(exc))


def _parse_bool(raw: str) -> bool:
    if raw in ("true", "1"):
        return True
    if raw in ("false", "0"):
        return False
    raise ValueError(raw)
