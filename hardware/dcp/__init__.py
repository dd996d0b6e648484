"""DCP 1.0 (Distributed Co-Simulation Protocol) in soft real time, over UDP and serial.

The protocol note a firmware author implements from is hardware/PROTOCOL.md.

Modules: constants (ids and codes), pdu (encode/decode, DAT payload layout),
description (.dcpx), transport (UDP), serial_link (COBS + CRC-16 framing on a tty/pty),
protocol (the slave's state machine, no socket), checks (its checks of each request),
clock (the slave's tick clock), slave (the serving loop and the hooks of a slave),
master (a master for one slave), errors (the exceptions). Nothing here knows the
ball-screw rig (hardware/rig.py).
"""
from .clock import TickClock
from .constants import DataType, ErrorCode, OpMode, PduType, Scope, State, TransportProtocol
from .description import Causality, SlaveDescription, TimeResolution, Variable
from .errors import (DcpDecodeError, DcpDescriptionError, DcpError, DcpException,
                     DcpSlaveFault, DcpTimeout)
from .master import DcpMaster, MasterStats
from .pdu import Payload, decode
from .protocol import TRANSITIONS, SlaveConfiguration, SlaveProtocol, SlaveStats
from .serial_link import SerialTransport
from .slave import DcpSlave
from .transport import UdpTransport

__all__ = [
    "DataType", "ErrorCode", "OpMode", "PduType", "Scope", "State", "TransportProtocol",
    "Causality", "SlaveDescription", "TimeResolution", "Variable",
    "DcpDecodeError", "DcpDescriptionError", "DcpError", "DcpException", "DcpSlaveFault",
    "DcpTimeout", "DcpMaster", "MasterStats", "Payload", "decode", "SerialTransport",
    "DcpSlave", "SlaveConfiguration", "SlaveProtocol", "SlaveStats", "TickClock", "TRANSITIONS",
    "UdpTransport",
]
