"""The ball-screw rig as a DCP slave: its identity, its variables and its .dcpx.

What a firmware author implements (hardware/PROTOCOL.md section 2), and what the virtual
rig (:mod:`hardware.virtual_rig`) and the DCP backend (:mod:`hardware.backends`) use.
The DCP package (:mod:`hardware.dcp`) is generic and knows nothing of the rig; the
status bits are :class:`hardware.device.RigStatus`, beside the device interface every
backend implements.
"""
from __future__ import annotations

import uuid as uuid_module
from typing import Sequence

from .dcp.constants import DataType, OpMode
from .dcp.description import Causality, SlaveDescription, TimeResolution, Variable
from .device import RigStatus

__all__ = ["RIG_UUID", "RIG_VARIABLES", "COMMAND", "SAMPLE", "rig_description", "RigStatus"]

#: the rig's identity (uuid5 of urn:ballscrew-cosim:dcp:virtual-rig)
RIG_UUID = uuid_module.UUID("b9799275-ca85-5207-b325-b1e8e69e3068")

#: the rig's variables (value references 1..8)
RIG_VARIABLES: tuple[Variable, ...] = (
    Variable("dac_code", 1, Causality.INPUT, DataType.int32, start=0,
             description="DAC code, signed; 0 is 0 V at the amplifier input"),
    Variable("enable", 2, Causality.INPUT, DataType.uint8, start=0, min=0, max=1,
             description="amplifier enable: 1 on, 0 off"),
    Variable("encoder_count", 3, Causality.OUTPUT, DataType.uint32, start=0,
             description="raw encoder counter register, counts, wraps modulo 2**32"),
    Variable("status", 4, Causality.OUTPUT, DataType.uint16, start=0,
             description="bit flags: 0 watchdog tripped, 1 limit, 2 amplifier enabled, "
                         "3 fault"),
    Variable("rig_time_ns", 5, Causality.OUTPUT, DataType.uint64, start=0,
             description="the rig's own clock at the sampling instant, ns"),
    Variable("sample", 6, Causality.OUTPUT, DataType.uint32, start=0,
             description="sample counter, +1 per step, wraps modulo 2**32"),
    Variable("command_for", 7, Causality.INPUT, DataType.uint32, start=0,
             description="the sample this command answers (the master's deadline check)"),
    Variable("applied_for", 8, Causality.OUTPUT, DataType.uint32, start=0,
             description="command_for of the command in force at this sample (a command is on time "
                         "when the next sample carries its number)"),
)

#: what the adapter sends (data_id 1) and receives (data_id 2), in payload order
COMMAND = ("dac_code", "enable", "command_for")
SAMPLE = ("encoder_count", "status", "rig_time_ns", "sample", "applied_for")


def rig_description(host: str, port: int, time_res: tuple[int, int] = (1, 1000), *,
                    variables: Sequence[Variable] = RIG_VARIABLES,
                    uuid: uuid_module.UUID = RIG_UUID,
                    name: str = "ballscrew_rig") -> SlaveDescription:
    """The .dcpx of the rig: SRT over UDP_IPv4 at ``host:port``.

    ``time_res`` (numerator, denominator) seconds is the rig's fixed sample period;
    DAT_input_output is received on the control port.
    """
    numerator, denominator = time_res
    return SlaveDescription(
        name=name, uuid=uuid, variables=tuple(variables), host=host, port=port,
        time_resolutions=(TimeResolution(numerator, denominator, fixed=True,
                                         recommended=True),),
        op_modes=frozenset({OpMode.SRT}), dat_ports=((port, port),),
        description="ball-screw rig: DAC, amplifier enable and the sample a command answers in; "
                    "encoder counter, status, rig clock, sample counter and the command in force out")
