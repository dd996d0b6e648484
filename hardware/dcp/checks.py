"""The checks a DCP slave makes of each request's own content (step 9 of
:mod:`.protocol`; DCPLib ``checkForError``, its per-PDU part), and the configuration
being received.

:class:`RequestChecks` holds what they depend on that does not change (the .dcpx and
the link); each check takes the PDU and the configuration so far (:class:`PendingConfig`)
and returns the ErrorCode of the refusal, or NONE. The order within a check is DCPLib's.
"""
from __future__ import annotations

import time
from typing import Mapping

from .constants import (CAST_ALLOWED, DATA_TYPE_SIZE, DCP_MAJOR_VERSION, DCP_MINOR_VERSION, DataType, ErrorCode,
                        OpMode, PduType, Scope, TransportProtocol)
from .description import Causality, SlaveDescription
from .pdu import (CfgInput, CfgOutput, CfgParameter, CfgParamNetworkInformation, CfgSourceNetworkInformation,
                  CfgSteps, CfgTimeRes, CfgTunableParameter, Pdu, StcRegister, StcRun)

__all__ = ["RequestChecks", "PendingConfig", "by_position", "no_gaps"]


class PendingConfig:
    """The configuration being received in CONFIGURATION (positions may have gaps)."""

    def __init__(self, description: SlaveDescription) -> None:
        self.input_pos: dict[int, dict[int, tuple[int, DataType]]] = {}
        self.output_pos: dict[int, dict[int, int]] = {}
        self.param_pos: dict[int, dict[int, tuple[int, DataType]]] = {}
        self.steps: dict[int, int] = {}
        self.scopes: dict[int, Scope] = {}
        self.sources: dict[int, tuple[str, int]] = {}
        self.targets: dict[int, tuple[str, int]] = {}
        self.param_sources: dict[int, tuple[str, int]] = {}
        # DCPLib (constructor and clearConfig): a fixed resolution of the .dcpx applies
        # until CFG_time_res sets another one (which it then must equal)
        fixed = next((r for r in description.time_resolutions if r.fixed), None)
        self.time_res: tuple[int, int] | None = (fixed.numerator, fixed.denominator) if fixed else None
        self.time_res_fixed = fixed is not None


def by_position(by_pos: Mapping[int, object]) -> list:
    return [by_pos[p] for p in sorted(by_pos)]


def no_gaps(by_id: Mapping[int, Mapping[int, object]]) -> bool:
    return all(sorted(positions) == list(range(len(positions))) for positions in by_id.values())



class RequestChecks:
    """The per-PDU checks of one slave (see the module docstring)."""

    def __init__(self, description: SlaveDescription, link: TransportProtocol | None) -> None:
        self.description = description
        self.link = link
        self._vars = {v.value_reference: v for v in description.variables}

    def check(self, pdu: Pdu, cfg: PendingConfig) -> ErrorCode:
        """The code of the refusal of ``pdu``, or NONE (``cfg``: the configuration so far)."""
        check = _CHECKS.get(pdu.type_id)
        return check(self, pdu, cfg) if check is not None else ErrorCode.NONE

    def _check_register(self, pdu: StcRegister, cfg: PendingConfig) -> ErrorCode:
        d = self.description
        if pdu.slave_uuid != d.uuid:
            return ErrorCode.INVALID_UUID
        if pdu.op_mode not in d.op_modes or pdu.op_mode != OpMode.SRT:
            return ErrorCode.INVALID_OP_MODE
        if pdu.major_version != DCP_MAJOR_VERSION:
            return ErrorCode.INVALID_MAJOR_VERSION
        if pdu.minor_version != DCP_MINOR_VERSION:
            return ErrorCode.INVALID_MINOR_VERSION
        return ErrorCode.NONE

    def _check_run(self, pdu: StcRun, cfg: PendingConfig) -> ErrorCode:
        if 0 < pdu.start_time < int(time.time()):
            return ErrorCode.INVALID_START_TIME
        return ErrorCode.NONE

    def _check_time_res(self, pdu: CfgTimeRes, cfg: PendingConfig) -> ErrorCode:
        if cfg.time_res_fixed and cfg.time_res is not None and (
                cfg.time_res[0] * pdu.denominator != pdu.numerator * cfg.time_res[1]):
            return ErrorCode.INVALID_TIME_RESOLUTION
        if not self.description.supports_time_resolution(pdu.numerator, pdu.denominator):
            return ErrorCode.INVALID_TIME_RESOLUTION
        return ErrorCode.NONE

    def _check_steps(self, pdu: CfgSteps, cfg: PendingConfig) -> ErrorCode:
        if pdu.steps < 1:
            return ErrorCode.INVALID_STEPS
        for vr in cfg.output_pos.get(pdu.data_id, {}).values():
            if not self._steps_supported(vr, pdu.steps):
                return ErrorCode.INVALID_STEPS
        return ErrorCode.NONE

    def _check_input(self, pdu: CfgInput, cfg: PendingConfig) -> ErrorCode:
        return self._check_variable(pdu.target_vr, Causality.INPUT, pdu.source_data_type)

    def _check_parameter(self, pdu: CfgParameter | CfgTunableParameter, cfg: PendingConfig) -> ErrorCode:
        return self._check_variable(pdu.parameter_vr, Causality.PARAMETER, pdu.source_data_type)

    def _check_variable(self, vr: int, causality: Causality, source: DataType) -> ErrorCode:
        var = self._vars.get(vr)
        if var is None or var.causality is not causality:
            return ErrorCode.INVALID_VALUE_REFERENCE
        if source not in CAST_ALLOWED[var.data_type] or source not in DATA_TYPE_SIZE:
            return ErrorCode.INVALID_SOURCE_DATA_TYPE
        return ErrorCode.NONE

    def _check_output(self, pdu: CfgOutput, cfg: PendingConfig) -> ErrorCode:
        var = self._vars.get(pdu.source_vr)
        if var is None or var.causality is not Causality.OUTPUT:
            return ErrorCode.INVALID_VALUE_REFERENCE
        steps = cfg.steps.get(pdu.data_id)
        if steps is not None and not self._steps_supported(pdu.source_vr, steps):
            return ErrorCode.INVALID_STEPS
        return ErrorCode.NONE

    def _check_network(self, pdu, cfg: PendingConfig) -> ErrorCode:
        """CFG_source/target/param_network_information: the transport, then the port."""
        if pdu.transport_protocol != TransportProtocol.UDP_IPv4:
            return ErrorCode.INVALID_TRANSPORT_PROTOCOL
        if self.link is not TransportProtocol.UDP_IPv4:
            return ErrorCode.NONE  # a point-to-point link: no address to act on
        d = self.description
        if isinstance(pdu, CfgSourceNetworkInformation) and not d.accepts_dat_port(pdu.port):
            return ErrorCode.INVALID_NETWORK_INFORMATION
        if isinstance(pdu, CfgParamNetworkInformation) and not d.accepts_param_port(pdu.port):
            return ErrorCode.INVALID_NETWORK_INFORMATION
        if pdu.type_id == PduType.CFG_target_network_information and pdu.port == 0:
            return ErrorCode.INVALID_NETWORK_INFORMATION  # our extension: DCPLib does not check
        return ErrorCode.NONE

    def _steps_supported(self, vr: int, steps: int) -> bool:
        # outputs are written with fixedSteps="true": only defaultSteps is allowed
        return steps == self._vars[vr].default_steps

    def _check_complete(self, pdu: Pdu | None, cfg: PendingConfig) -> ErrorCode:
        """STC_prepare: is the configuration complete? (DCPLib's order of checks)"""
        for by_id, error in ((cfg.input_pos, ErrorCode.INCOMPLETE_CONFIG_GAP_INPUT_POS),
                             (cfg.output_pos, ErrorCode.INCOMPLETE_CONFIG_GAP_OUTPUT_POS),
                             (cfg.param_pos, ErrorCode.INCOMPLETE_CONFIG_GAP_TUNABLE_POS)):
            if not no_gaps(by_id):
                return error
        if self.link is not None:  # addresses matter only on a network
            for ids, where, error in ((cfg.input_pos, cfg.sources, ErrorCode.INCOMPLETE_CONFIG_NW_INFO_INPUT),
                                      (cfg.output_pos, cfg.targets, ErrorCode.INCOMPLETE_CONFIG_NW_INFO_OUTPUT),
                                      (cfg.param_pos, cfg.param_sources,
                                       ErrorCode.INCOMPLETE_CONFIG_NW_INFO_TUNABLE)):
                if any(data_id not in where for data_id in ids):
                    return error
        if any(data_id not in cfg.steps for data_id in cfg.output_pos):
            return ErrorCode.INCOMPLETE_CONFIG_STEPS
        if cfg.time_res is None:
            return ErrorCode.INCOMPLETE_CONFIG_TIME_RESOLUTION
        if any(data_id not in cfg.scopes for data_id in (*cfg.input_pos, *cfg.output_pos)):
            return ErrorCode.INCOMPLETE_CONFIG_SCOPE
        limit = self.description.max_pdu_size
        for positions in cfg.output_pos.values():
            if 5 + sum(DATA_TYPE_SIZE[self._vars[vr].data_type] for vr in positions.values()) > limit:
                return ErrorCode.NOT_SUPPORTED_PDU_SIZE
        return ErrorCode.NONE


_CHECKS = {
    PduType.STC_register: RequestChecks._check_register,
    PduType.STC_prepare: RequestChecks._check_complete,
    PduType.STC_run: RequestChecks._check_run,
    PduType.CFG_time_res: RequestChecks._check_time_res,
    PduType.CFG_steps: RequestChecks._check_steps,
    PduType.CFG_input: RequestChecks._check_input,
    PduType.CFG_output: RequestChecks._check_output,
    PduType.CFG_source_network_information: RequestChecks._check_network,
    PduType.CFG_target_network_information: RequestChecks._check_network,
    PduType.CFG_param_network_information: RequestChecks._check_network,
    PduType.CFG_parameter: RequestChecks._check_parameter,
    PduType.CFG_tunable_parameter: RequestChecks._check_parameter,
}

