"""The exceptions of the DCP layer (one module for the package).

Every message says what went wrong, where (PDU, slave address, field) and, where there
is one, what to do about it.
"""
from __future__ import annotations

from .constants import ErrorCode, State, enum_name


class DcpException(Exception):
    """Base class of everything the DCP layer raises."""


class DcpDecodeError(DcpException, ValueError):
    """A datagram or frame is not a well-formed DCP PDU.

    Attributes
    ----------
    type_id : int or None
        The first byte of the datagram, if there was one.
    error_code : ErrorCode or None
        The error a DCP slave answers with in an RSP_nack, when the datagram is a
        request that can be answered at all: ``INVALID_LENGTH`` for a known type with the
        wrong length, ``NOT_SUPPORTED_PDU`` for a type this implementation does not
        decode. ``None`` when the datagram cannot be answered (empty, unknown type id).
    """

    def __init__(self, message: str, *, type_id: int | None = None,
                 error_code: ErrorCode | None = None) -> None:
        super().__init__(message)
        self.type_id = type_id
        self.error_code = error_code


class DcpError(DcpException):
    """A DCP request was refused (RSP_nack) or failed.

    Attributes
    ----------
    pdu : object
        The request PDU (a dataclass from :mod:`hardware.dcp.pdu`) or a short text.
    error_code : ErrorCode or int or None
        The code from the RSP_nack, ``None`` when the failure has no DCP code.
    """

    def __init__(self, pdu: object, error_code: ErrorCode | int | None, message: str) -> None:
        super().__init__(message)
        self.pdu = pdu
        self.error_code = error_code


class DcpTimeout(DcpException, TimeoutError):
    """The slave did not answer (or did not reach the expected state) in time."""

    def __init__(self, pdu: object, address: object, timeout: float, waiting_for: str) -> None:
        name = getattr(pdu, "name", None) or str(pdu)
        super().__init__(
            f"DCP slave at {address} did not answer {name} within {timeout:g} s "
            f"(waiting for {waiting_for}); check that the slave runs, that it listens on "
            f"that address and that nothing (firewall, cable) drops its datagrams")
        self.pdu = pdu
        self.address = address
        self.timeout = timeout


class DcpSlaveFault(DcpException):
    """The slave announced ERROR_HANDLING or ERROR_RESOLVED (NTF_state_changed)."""

    def __init__(self, address: object, state: State, error_code: ErrorCode | int | None = None
                 ) -> None:
        code = "" if error_code is None else f", error {enum_name(ErrorCode, error_code)}"
        super().__init__(
            f"DCP slave at {address} went to {enum_name(State, state)}{code}: it has put "
            f"itself in its safe state; deregister it (or STC_reset) before running again")
        self.address = address
        self.state = state
        self.error_code = error_code


def nack_message(pdu: object, address: object, error_code: ErrorCode | int) -> str:
    """The message of a DcpError raised for an RSP_nack."""
    name = getattr(pdu, "name", None) or str(pdu)
    hint = _NACK_HINTS.get(error_code, "")
    return (f"DCP slave at {address} refused {name}: RSP_nack "
            f"{enum_name(ErrorCode, error_code)}" + (f" ({hint})" if hint else ""))


_NACK_HINTS = {
    ErrorCode.INVALID_STATE_ID: "the master's idea of the slave state is stale; query INF_state",
    ErrorCode.INVALID_SEQUENCE_ID: "a request was lost or repeated; re-register the slave",
    ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE: "wrong order of requests",
    ErrorCode.INVALID_UUID: "the .dcpx does not belong to this slave",
    ErrorCode.INVALID_TIME_RESOLUTION: "use a resolution listed in the .dcpx TimeRes",
    ErrorCode.INVALID_VALUE_REFERENCE: "a value reference is not in the slave's .dcpx",
    ErrorCode.INVALID_SOURCE_DATA_TYPE: "the data type cannot be cast to the variable's type",
    ErrorCode.INVALID_NETWORK_INFORMATION: "the port is not in the .dcpx AvailablePort(Range)",
    ErrorCode.INVALID_START_TIME: "start_time is in the past (Unix seconds, 0 = now)",
}


__all__ = ["DcpException", "DcpDecodeError", "DcpError", "DcpTimeout", "DcpSlaveFault",
           "nack_message"]


class DcpDescriptionError(DcpException, ValueError):
    """A .dcpx slave description is invalid or cannot be read."""


__all__ += ["DcpDescriptionError"]
