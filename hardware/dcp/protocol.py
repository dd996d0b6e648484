"""The DCP 1.0 slave's protocol logic in soft real time (SRT), with no socket and no thread.

This is DCPLib's AbstractDcpManagerSlave: the state, the checks of every received PDU,
the configuration and the transitions. :class:`SlaveProtocol` is fed datagrams
(:meth:`SlaveProtocol.receive`) and clock ticks (:meth:`SlaveProtocol.tick`); it answers
through a ``send(datagram, peer)`` callable and calls the application's hooks
(:class:`SlaveHooks`). When ticks happen is the :class:`.clock.TickClock`'s business and
where datagrams come from the serving loop's (:class:`.slave.DcpSlave`).

A received request goes through, in this order (the first failing check decides;
DCPLib ``checkForError``):

1. type_id is a request (STC_*, CFG_*, INF_*, DAT_*)            else dropped, no answer
2. receiver == our DCP id (in ALIVE: any receiver)               else dropped, no answer
   (DAT_*: data_id / param_id configured)                        else dropped
3. pdu_seq_id == previous + 1 (not in ALIVE)                     INVALID_SEQUENCE_ID
   (DAT: gaps are counted, never answered: DAT is not acknowledged)
4. STC_do_step outside NRT, CFG_logging/INF_log (no logging)     NOT_SUPPORTED_PDU
5. length of the type                                            INVALID_LENGTH
6. the PDU has a row in TRANSITIONS for the current state        ..._PDU_NOT_ALLOWED_IN_THIS_STATE
7. STC_*: state_id == current state                              INVALID_STATE_ID
8. INF_state / INF_error: answered by RSP_state_ack / RSP_error_ack (no RSP_ack)
9. the PDU's own checks (uuid, op mode, time resolution, value references, ...)
10. RSP_ack, then the action, with an NTF_state_changed for every state entered.

The sequence id check keeps one counter for the master (there is one master, DCP id 0)
and one per DAT data_id / param_id. A request refused for its sequence id does not
advance the counter; a request refused for any other reason does (as in DCPLib), so
the master's next request carries the next id. STC_reset and CFG_clear restart it at
the STC_register id.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol

from .checks import PendingConfig, RequestChecks, by_position
from .constants import (DATA_TYPE_SIZE, FLOAT_TYPES, REQUEST_TYPE_IDS, STC_TYPE_IDS, ErrorCode, OpMode, PduType,
                        Scope, State, TransportProtocol, enum_name)
from .description import SlaveDescription
from .errors import DcpDecodeError
from .pdu import (CfgParameter, DatInputOutput, NtfStateChanged, Payload, Pdu, RspAck, RspErrorAck, RspNack,
                  RspStateAck, StcRegister, StcRun, decode, request_header)

log = logging.getLogger(__name__)

_T, _S = PduType, State
_STOP = (_S.STOPPING, _S.STOPPED)       # STC_stop: the safe state between the two
_DATA = {_T.DAT_input_output: (), _T.DAT_parameter: ()}
_CFG = {t: () for t in (_T.CFG_time_res, _T.CFG_steps, _T.CFG_input, _T.CFG_output, _T.CFG_clear,
                        _T.CFG_target_network_information, _T.CFG_source_network_information,
                        _T.CFG_parameter, _T.CFG_tunable_parameter,
                        _T.CFG_param_network_information, _T.CFG_scope)}
#: (state, request) -> the states the slave enters, in order (empty: it stays). A request
#: without a row is refused with PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE. Only the
#: states a request can find the slave in have rows: the ones the slave passes through
#: within one request (PREPARING, CONFIGURING, INITIALIZING, SENDING_I, STOPPING,
#: ERROR_HANDLING) and the NRT ones (COMPUTING, COMPUTED, SENDING_D) never see one.
#: hardware/PROTOCOL.md section 4 states the same table (tests/test_dcp_slave.py compares).
TRANSITIONS: Mapping[State, Mapping[PduType, tuple[State, ...]]] = {
    _S.ALIVE: {_T.STC_register: (_S.CONFIGURATION,), _T.INF_state: ()},
    _S.CONFIGURATION: {_T.STC_prepare: (_S.PREPARING, _S.PREPARED), _T.STC_deregister: (_S.ALIVE,),
                       _T.INF_state: (), **_CFG},
    _S.PREPARED: {_T.STC_configure: (_S.CONFIGURING, _S.CONFIGURED), _T.STC_stop: _STOP, _T.INF_state: ()},
    _S.CONFIGURED: {_T.STC_initialize: (_S.INITIALIZING, _S.INITIALIZED), _T.STC_run: (_S.SYNCHRONIZING,),
                    _T.STC_stop: _STOP, _T.INF_state: (), **_DATA},
    _S.INITIALIZED: {_T.STC_send_outputs: (_S.SENDING_I, _S.CONFIGURED), _T.STC_stop: _STOP,
                     _T.INF_state: (), **_DATA},
    _S.SYNCHRONIZING: {_T.STC_stop: _STOP, _T.INF_state: (), **_DATA},
    _S.SYNCHRONIZED: {_T.STC_run: (_S.RUNNING,), _T.STC_stop: _STOP, _T.INF_state: (), **_DATA},
    _S.RUNNING: {_T.STC_stop: _STOP, _T.INF_state: (), **_DATA},
    _S.STOPPED: {_T.STC_deregister: (_S.ALIVE,), _T.STC_reset: (_S.CONFIGURATION,), _T.INF_state: (),
                 **_DATA},
    _S.ERROR_RESOLVED: {_T.STC_deregister: (_S.ALIVE,), _T.STC_reset: (_S.CONFIGURATION,),
                        _T.INF_state: (), _T.INF_error: (), **_DATA},
}
#: the transitions the slave makes on its own: (state, event) -> states entered
CLOCK_TRANSITIONS: Mapping[tuple[State, str], tuple[State, ...]] = {
    (_S.SYNCHRONIZING, "first tick"): (_S.SYNCHRONIZED,),
    (_S.SYNCHRONIZED, "tick at start_time"): (_S.RUNNING,),  # a second STC_run with a start time
}
#: any state but ALIVE, on an error inside the slave (the safe state between the two)
ERROR_TRANSITION = (_S.ERROR_HANDLING, _S.ERROR_RESOLVED)
del _T, _S, _STOP, _DATA, _CFG

#: states in which the sample clock runs and step() is called
CLOCKED_STATES = frozenset({State.SYNCHRONIZING, State.SYNCHRONIZED, State.RUNNING})
_RUN_SCOPES = frozenset({Scope.Run_NonRealTime, Scope.Initialization_Run_NonRealTime})
_INIT_SCOPES = frozenset({Scope.Initialization, Scope.Initialization_Run_NonRealTime})


def allowed(state: State, type_id: PduType) -> bool:
    """Whether a request of this type is accepted in this state (check 6)."""
    return type_id in TRANSITIONS.get(state, {})


@dataclass(frozen=True)
class SlaveConfiguration:
    """What the master configured, as the slave applies it (passed to on_configure).

    Attributes
    ----------
    dcp_id : int
        The slave's DCP id (STC_register receiver).
    op_mode : OpMode
    time_res : (numerator, denominator)
        One tick is numerator/denominator seconds.
    inputs : {data_id: Payload}
        Layout of each incoming DAT_input_output, in the *source* data types.
    outputs : {data_id: Payload}
        Layout of each outgoing DAT_input_output, in the outputs' own types.
    steps : {data_id: int}
        Send the outputs of data_id every ``steps`` ticks.
    scopes : {data_id: Scope}
    sources : {data_id: (ip, port)}
        Where the inputs of data_id arrive (empty on a point-to-point link).
    targets : {data_id: (ip, port)}
        Where the outputs of data_id go (empty on a point-to-point link).
    parameters : {param_id: Payload}
        Layout of each incoming DAT_parameter (tunable parameters), in the source types.
    parameter_sources : {param_id: (ip, port)}
        Where the DAT_parameter of param_id arrive.
    """

    dcp_id: int
    op_mode: OpMode
    time_res: tuple[int, int]
    inputs: Mapping[int, Payload]
    outputs: Mapping[int, Payload]
    steps: Mapping[int, int]
    scopes: Mapping[int, Scope]
    sources: Mapping[int, tuple[str, int]]
    targets: Mapping[int, tuple[str, int]]
    parameters: Mapping[int, Payload] = field(default_factory=dict)
    parameter_sources: Mapping[int, tuple[str, int]] = field(default_factory=dict)

    @property
    def period_s(self) -> float:
        """One tick, s."""
        return self.time_res[0] / self.time_res[1]


@dataclass
class SlaveStats:
    """Counters of a slave's protocol; read them from any thread (plain ints)."""

    requests: int = 0          # control requests answered (ack, nack, state/error ack)
    acks: int = 0
    nacks: int = 0
    dropped: int = 0           # datagrams not answered: malformed, unknown, other receiver
    dat_received: int = 0      # DAT_input_output applied
    dat_missed: int = 0        # gaps in the DAT pdu_seq_id (lost input samples)
    dat_stale: int = 0         # duplicated or reordered DAT (older than the last): dropped
    dat_dropped: int = 0       # DAT not applied: wrong length, state, unknown data_id
    dat_sent: int = 0
    parameters_received: int = 0  # DAT_parameter applied
    watchdog_trips: int = 0
    errors: int = 0
    safe_state_calls: int = 0


class SlaveHooks(Protocol):
    """What the application behind the protocol does (``DcpSlave`` subclasses override them)."""

    def on_configure(self, config: SlaveConfiguration) -> None: ...
    def on_initialize(self) -> None: ...
    def on_run(self, start_time: int) -> None: ...
    def on_inputs(self, data_id: int, values: Mapping[int, int | float]) -> None: ...
    def step(self) -> None: ...
    def on_stop(self) -> None: ...
    def on_watchdog(self) -> None: ...
    def on_deregister(self) -> None: ...
    def safe_state(self) -> None: ...


class LinkLost(Exception):
    """A send failed: the slave has already gone to its safe state (ERROR_RESOLVED)."""


class SlaveProtocol:
    """One DCP slave's protocol state machine (see the module docstring).

    Parameters
    ----------
    description : SlaveDescription
        The slave's .dcpx.
    hooks : SlaveHooks
        Called for the actions (configure, tick, inputs, stop, safe state, ...).
    send : callable ``(datagram, peer)``
        Sends one PDU; may raise OSError (the link is lost: safe state, ERROR_RESOLVED).
    clock : TickClock
        Started at STC_run from CONFIGURED, stopped on every way out of the clocked states.
    link : TransportProtocol or None
        The control transport's protocol: UDP_IPv4, or None on a point-to-point link
        (network information is then accepted and not required).
    watchdog_steps : int or None
        In RUNNING, call ``hooks.on_watchdog`` once when this many ticks passed without a
        DAT_input_output; None disables the watchdog.

    Attributes
    ----------
    state, dcp_id, op_mode, error_code
    values : {value_reference: value}
        The one store of every variable value (inputs written by DAT_input_output,
        outputs written by the application in step()), initialised with the start values.
    configuration : SlaveConfiguration or None
        Set at STC_prepare.
    tick, tick_deadline_ns
        Index and time.monotonic_ns deadline of the current (or last) tick.
    watchdog_tripped : bool
        Latched when the watchdog fires; cleared by the next STC_run from CONFIGURED.
    """

    def __init__(self, description: SlaveDescription, hooks: SlaveHooks,
                 send: Callable[[bytes, object], object], clock, *,
                 link: TransportProtocol | None = TransportProtocol.UDP_IPv4,
                 watchdog_steps: int | None = None) -> None:
        if watchdog_steps is not None and watchdog_steps < 1:
            raise ValueError(f"watchdog_steps must be >= 1 or None, not {watchdog_steps}")
        self.description = description
        self.hooks = hooks
        self.clock = clock
        self.link = link
        self.watchdog_steps = watchdog_steps
        self._send_raw = send
        self.state = State.ALIVE
        self.dcp_id = 0
        self.op_mode = OpMode.SRT
        self.error_code = ErrorCode.NONE
        self.values: dict[int, int | float] = {
            v.value_reference: (v.start if v.start is not None else
                                (0.0 if v.data_type in FLOAT_TYPES else 0))
            for v in description.variables}
        self._vars = {v.value_reference: v for v in description.variables}
        self.configuration: SlaveConfiguration | None = None
        self.stats = SlaveStats()
        self.tick = 0
        self.tick_deadline_ns = 0
        self.watchdog_tripped = False
        self.checks = RequestChecks(description, link)
        self._cfg = PendingConfig(description)
        self._master_address = None
        self._register_seq = 0
        self._last_seq = 0
        self._dat_in_seq: dict[tuple[int, int], int] = {}  # (type_id, data_id or param_id) -> last seq
        self._dat_out_seq: dict[int, int] = {}
        self._max_missed: dict[int, int] = {}
        self._ticks_without_input = 0
        self._run_at_ns: int | None = None  # a second STC_run's start_time, monotonic ns
        self._run_start_time = 0

    @property
    def name(self) -> str:
        return self.description.name

    # --- receiving ---------------------------------------------------------------------
    def receive(self, datagram: bytes, peer) -> None:
        """Process one received datagram (answers go out through ``send``)."""
        try:
            header = request_header(datagram)
        except DcpDecodeError as exc:
            return self._drop(f"{exc} from {peer}")
        type_id = header.type_id
        if type_id not in REQUEST_TYPE_IDS:
            return self._drop(f"type_id 0x{type_id:02X} from {peer} is not a request")
        try:
            if type_id == PduType.DAT_input_output:
                return self._handle_dat(datagram, header.pdu_seq_id, header.data_id)
            if type_id == PduType.DAT_parameter:
                return self._handle_parameters(datagram, header.pdu_seq_id, header.data_id)
            if self.state != State.ALIVE and header.receiver != self.dcp_id:
                return self._drop(f"{PduType(type_id).name} for receiver {header.receiver} "
                                  f"(we are {self.dcp_id})")
            self._handle_request(datagram, header, peer)
        except LinkLost:
            pass  # in ERROR_RESOLVED, safe; the serving loop goes on for STC_deregister/reset

    def _drop(self, why: str) -> None:
        self.stats.dropped += 1
        log.debug("DCP slave %s: dropped %s", self.name, why)

    def _handle_request(self, datagram: bytes, header, peer) -> None:
        type_id = PduType(header.type_id)
        seq, receiver = header.pdu_seq_id, header.receiver
        register = type_id == PduType.STC_register
        error, pdu, deferred = self._first_checks(datagram, type_id, seq)
        if not error and not allowed(self.state, type_id):
            error = ErrorCode.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
        if not error and deferred:  # an invalid enum value: after the state check
            if register:
                return self._nack_register(seq, receiver, deferred, peer)
            error = deferred
        if not error and type_id in STC_TYPE_IDS and pdu.state_id != self.state:
            if register:
                return self._nack_register(seq, receiver, ErrorCode.INVALID_STATE_ID, peer)
            error = ErrorCode.INVALID_STATE_ID
        if not error and type_id == PduType.INF_state:
            sender = receiver if self.state == State.ALIVE else self.dcp_id
            return self._reply(RspStateAck(seq, sender, self.state), peer)
        if not error and type_id == PduType.INF_error:
            return self._reply(RspErrorAck(seq, self.dcp_id, self.error_code), peer)
        if not error:
            error = self._check(pdu)
            if error and register:  # DCPLib answers STC_register's own checks as the requested id
                return self._nack_register(seq, receiver, error, peer)
        if error:
            return self._nack(seq, error, peer, type_id)
        self._reply(RspAck(seq, receiver if register else self.dcp_id), peer)
        self.stats.acks += 1
        self._apply(pdu, peer)

    def _first_checks(self, datagram: bytes, type_id: PduType, seq: int):
        """Checks 3 to 5: sequence id, support, length -> (error, pdu, deferred error)."""
        if self.state != State.ALIVE:
            if seq != (self._last_seq + 1) & 0xFFFF:
                return ErrorCode.INVALID_SEQUENCE_ID, None, ErrorCode.NONE
            self._last_seq = seq
        if type_id == PduType.STC_do_step and self.op_mode != OpMode.NRT:
            return ErrorCode.NOT_SUPPORTED_PDU, None, ErrorCode.NONE
        if type_id in (PduType.CFG_logging, PduType.INF_log):
            # the .dcpx declares no log categories (canProvideLogOn* false)
            return ErrorCode.NOT_SUPPORTED_PDU, None, ErrorCode.NONE
        try:
            pdu = decode(datagram)
        except DcpDecodeError as exc:
            if exc.error_code == ErrorCode.INVALID_LENGTH:
                return ErrorCode.INVALID_LENGTH, None, ErrorCode.NONE
            return ErrorCode.NONE, None, exc.error_code or ErrorCode.PROTOCOL_ERROR_GENERIC
        if isinstance(pdu, CfgParameter):
            size = DATA_TYPE_SIZE.get(pdu.source_data_type)
            if size is not None and len(pdu.configuration) != size:
                return ErrorCode.INVALID_LENGTH, pdu, ErrorCode.NONE
        return ErrorCode.NONE, pdu, ErrorCode.NONE

    def _reply(self, pdu: Pdu, peer) -> None:
        self.stats.requests += 1
        self.send(pdu.encode(), peer)

    def _nack(self, seq: int, error: ErrorCode, peer, type_id: PduType) -> None:
        self.stats.nacks += 1
        log.info("DCP slave %s: RSP_nack %s for %s (seq %d) in %s", self.name, error.name,
                 type_id.name, seq, self.state.name)
        self._reply(RspNack(seq, self.dcp_id, (self._last_seq + 1) & 0xFFFF, error), peer)

    def _nack_register(self, seq: int, receiver: int, error: ErrorCode, peer) -> None:
        # DCPLib: an STC_register is refused with the requested id as sender and seq + 1
        # as the expected id
        self.stats.nacks += 1
        log.info("DCP slave %s: RSP_nack %s for STC_register", self.name, error.name)
        self._reply(RspNack(seq, receiver, (seq + 1) & 0xFFFF, error), peer)

    def send(self, data: bytes, peer) -> None:
        """Send one PDU; a failed send is link loss: the safe state, ERROR_RESOLVED, LinkLost."""
        try:
            self._send_raw(data, peer)
        except OSError as exc:  # no notification can get through
            if self.state in (State.ERROR_HANDLING, State.ERROR_RESOLVED):
                log.error("DCP slave %s: send failed: %s", self.name, exc)
                return
            self._enter_error(ErrorCode.PROTOCOL_ERROR_GENERIC, f"send failed: {exc}", notify=False)
            raise LinkLost(str(exc)) from exc

    def _enter(self, *states: State) -> None:
        """Enter each state in turn, with its NTF_state_changed to the registered master."""
        for state in states:
            log.debug("DCP slave %s: %s -> %s", self.name, self.state.name, state.name)
            self.state = state
            if self._master_address is not None or self.link is None:
                self.send(NtfStateChanged(self.dcp_id, state).encode(), self._master_address)

    def _check(self, pdu: Pdu) -> ErrorCode:
        """Step 9, the PDU's own checks (:mod:`.checks`), on the configuration so far."""
        return self.checks.check(pdu, self._cfg)

    # --- actions (after RSP_ack) -------------------------------------------------------
    def _apply(self, pdu: Pdu, peer) -> None:
        action = _ACTIONS.get(pdu.type_id)
        if action is None:
            return
        try:
            action(self, pdu, peer)
        except LinkLost:
            raise
        except Exception as exc:
            log.exception("DCP slave %s: %s failed in %s", self.name, pdu.name, self.state.name)
            self._enter_error(ErrorCode.PROTOCOL_ERROR_GENERIC, f"{pdu.name}: {exc!r}")

    def _do_register(self, pdu: StcRegister, peer) -> None:
        self.dcp_id = pdu.receiver
        self.op_mode = pdu.op_mode
        self._master_address = peer
        self._register_seq = self._last_seq = pdu.pdu_seq_id
        self._enter(*TRANSITIONS[self.state][pdu.type_id])

    def _do_configuration(self, pdu: Pdu, peer) -> None:
        cfg, t = self._cfg, pdu.type_id
        if t == PduType.CFG_time_res:
            cfg.time_res = (pdu.numerator, pdu.denominator)
        elif t == PduType.CFG_steps:
            cfg.steps[pdu.data_id] = pdu.steps
        elif t == PduType.CFG_input:
            cfg.input_pos.setdefault(pdu.data_id, {})[pdu.pos] = (pdu.target_vr, pdu.source_data_type)
        elif t == PduType.CFG_output:
            cfg.output_pos.setdefault(pdu.data_id, {})[pdu.pos] = pdu.source_vr
        elif t == PduType.CFG_tunable_parameter:
            cfg.param_pos.setdefault(pdu.param_id, {})[pdu.pos] = (pdu.parameter_vr, pdu.source_data_type)
        elif t == PduType.CFG_scope:
            cfg.scopes[pdu.data_id] = pdu.scope
        elif t == PduType.CFG_source_network_information:
            cfg.sources[pdu.data_id] = (pdu.ip_address, pdu.port)
        elif t == PduType.CFG_target_network_information:
            cfg.targets[pdu.data_id] = (pdu.ip_address, pdu.port)
        elif t == PduType.CFG_param_network_information:
            cfg.param_sources[pdu.param_id] = (pdu.ip_address, pdu.port)

    def _do_parameter(self, pdu: CfgParameter, peer) -> None:
        (value,) = Payload([(pdu.parameter_vr, pdu.source_data_type)]).unpack(pdu.configuration).values()
        self._store({pdu.parameter_vr: value})

    def _store(self, raw: Mapping[int, int | float]) -> dict[int, int | float]:
        """Values (source types unpacked) into :attr:`values`, in the variables' own types."""
        values = {vr: (float(v) if self._vars[vr].data_type in FLOAT_TYPES else v) for vr, v in raw.items()}
        self.values.update(values)
        return values

    def _do_clear(self, pdu: Pdu, peer) -> None:
        self._clear_config()
        self._last_seq = self._register_seq  # DCPLib: the numbering restarts

    def _do_prepare(self, pdu: Pdu, peer) -> None:
        preparing, prepared = TRANSITIONS[self.state][pdu.type_id]
        self._enter(preparing)
        self._prepare()
        self._enter(prepared)

    def _do_configure(self, pdu: Pdu, peer) -> None:
        configuring, configured = TRANSITIONS[self.state][pdu.type_id]
        self._enter(configuring)
        self.hooks.on_configure(self.configuration)
        self._enter(configured)

    def _do_initialize(self, pdu: Pdu, peer) -> None:
        initializing, initialized = TRANSITIONS[self.state][pdu.type_id]
        self._enter(initializing)
        self.hooks.on_initialize()
        self._enter(initialized)

    def _do_send_outputs(self, pdu: Pdu, peer) -> None:
        sending, configured = TRANSITIONS[self.state][pdu.type_id]
        self._enter(sending)
        self._send_outputs(_INIT_SCOPES)
        self._enter(configured)

    def _do_run(self, pdu: StcRun, peer) -> None:
        states = TRANSITIONS[self.state][pdu.type_id]
        if self.state == State.CONFIGURED:  # the clock starts: at once, or at start_time
            self.tick, self.watchdog_tripped, self._run_at_ns = 0, False, None
            self.clock.start(self.configuration.time_res, pdu.start_time)
            self._enter(*states)
        elif pdu.start_time == 0:
            self._start_running(0)
        else:  # stay SYNCHRONIZED (ticking, not driving) until the first tick at start_time
            self._run_at_ns = self.clock.monotonic_at(pdu.start_time)
            self._run_start_time = pdu.start_time

    def _start_running(self, start_time: int) -> None:
        self._run_at_ns = None
        self.hooks.on_run(start_time)
        self._ticks_without_input = 0
        self._enter(State.RUNNING)

    def _do_stop(self, pdu: Pdu, peer) -> None:
        stopping, stopped = TRANSITIONS[self.state][pdu.type_id]
        self._enter(stopping)
        self.stop_clock()
        self.hooks.on_stop()
        self._safe("STC_stop")
        self._enter(stopped)

    def _do_deregister(self, pdu: Pdu, peer) -> None:
        self.stop_clock()
        self._safe("STC_deregister")
        self._clear_config()
        self.error_code = ErrorCode.NONE
        self._enter(*TRANSITIONS[self.state][pdu.type_id])  # still with our id, to the master that registered us
        self.dcp_id = 0
        self._master_address = None
        self.hooks.on_deregister()

    def _do_reset(self, pdu: Pdu, peer) -> None:
        self._clear_config()
        self.error_code = ErrorCode.NONE
        self._last_seq = self._register_seq  # DCPLib: the numbering restarts
        self._enter(*TRANSITIONS[self.state][pdu.type_id])

    def _prepare(self) -> None:
        cfg = self._cfg
        inputs = {data_id: Payload(by_position(by_pos)) for data_id, by_pos in cfg.input_pos.items()}
        outputs = {data_id: self.description.payload(by_position(by_pos))
                   for data_id, by_pos in cfg.output_pos.items()}
        parameters = {param_id: Payload(by_position(by_pos)) for param_id, by_pos in cfg.param_pos.items()}
        self._max_missed = {}
        for data_id, positions in cfg.input_pos.items():
            limits = [self._vars[vr].max_consec_missed_pdus for vr, _ in positions.values()
                      if self._vars[vr].max_consec_missed_pdus is not None]
            if limits:
                self._max_missed[data_id] = min(limits)
        self.configuration = SlaveConfiguration(
            dcp_id=self.dcp_id, op_mode=self.op_mode, time_res=cfg.time_res, inputs=inputs, outputs=outputs,
            steps=dict(cfg.steps), scopes=dict(cfg.scopes), sources=dict(cfg.sources), targets=dict(cfg.targets),
            parameters=parameters, parameter_sources=dict(cfg.param_sources))

    def _clear_config(self) -> None:
        self._cfg = PendingConfig(self.description)
        self.configuration = None
        self._dat_in_seq.clear()
        self._dat_out_seq.clear()
        self._max_missed = {}

    def listening_addresses(self) -> set[tuple[str, int]]:
        """Where the configuration says DAT_input_output and DAT_parameter arrive (UDP only)."""
        c = self.configuration
        if c is None or self.link is not TransportProtocol.UDP_IPv4:
            return set()
        return set(c.sources.values()) | set(c.parameter_sources.values())

    # --- the clock's ticks -------------------------------------------------------------
    def tick_at(self, k: int, deadline_ns: int) -> None:
        """Tick k of the sample clock, due at ``deadline_ns`` (called by the TickClock)."""
        self.tick, self.tick_deadline_ns = k, deadline_ns
        try:
            if self.state == State.SYNCHRONIZED and self._run_at_ns is not None \
                    and deadline_ns >= self._run_at_ns:
                self._start_running(self._run_start_time)
            self._watchdog_tick()
            if self.clock.running:
                self.hooks.step()
            if not self.clock.running:  # a hook went to the error state
                return
            self._send_outputs(_RUN_SCOPES, k)
            if self.state == State.SYNCHRONIZING:
                self._enter(*CLOCK_TRANSITIONS[(State.SYNCHRONIZING, "first tick")])
        except LinkLost:
            return
        except Exception as exc:
            log.exception("DCP slave %s: tick %d failed", self.name, k)
            self._enter_error(ErrorCode.PROTOCOL_ERROR_GENERIC, f"tick: {exc!r}")

    def _watchdog_tick(self) -> None:
        if self.state != State.RUNNING or self.watchdog_steps is None:
            return
        self._ticks_without_input += 1
        if self._ticks_without_input >= self.watchdog_steps and not self.watchdog_tripped:
            self.watchdog_tripped = True
            self.stats.watchdog_trips += 1
            log.warning("DCP slave %s: watchdog: no DAT_input_output for %d ticks", self.name,
                        self._ticks_without_input)
            self.hooks.on_watchdog()

    def _send_outputs(self, scopes, tick: int | None = None) -> None:
        config = self.configuration
        for data_id, payload in config.outputs.items():
            if config.scopes.get(data_id) not in scopes:
                continue
            if tick is not None and tick % config.steps[data_id]:
                continue
            seq = self._dat_out_seq.get(data_id, 0)
            self._dat_out_seq[data_id] = (seq + 1) & 0xFFFF
            self.send(DatInputOutput(seq, data_id, payload.pack(self.values)).encode(), config.targets.get(data_id))
            self.stats.dat_sent += 1

    def stop_clock(self) -> None:
        self.clock.stop()
        self._run_at_ns = None

    # --- DAT_input_output and DAT_parameter ---------------------------------------------
    def _new_data(self, type_id: PduType, key: int, seq: int) -> int | None:
        """The sequence check of a DAT PDU: the number of PDUs missed before it, or None
        when it is a duplicate or older than the last one (dropped, counted)."""
        last = self._dat_in_seq.get((type_id, key))
        missed = 0
        if last is not None:
            diff = (seq - last) & 0xFFFF
            if diff == 0 or diff >= 0x8000:
                self.stats.dat_stale += 1
                return None
            missed = diff - 1
        self._dat_in_seq[(type_id, key)] = seq
        return missed

    def _handle_dat(self, datagram: bytes, seq: int, data_id: int) -> None:
        st = self.stats
        if data_id not in self._cfg.input_pos:
            st.dat_dropped += 1
            return
        missed = self._new_data(PduType.DAT_input_output, data_id, seq)
        if missed is None:
            return
        st.dat_missed += missed
        limit = self._max_missed.get(data_id)
        if limit is not None and missed > limit and self.state in CLOCKED_STATES:
            self._enter_error(ErrorCode.PROTOCOL_ERROR_PROPERTY_VIOLATED,
                              f"{missed} consecutive DAT_input_output data_id {data_id} missed "
                              f"(maxConsecMissedPdus {limit})")
            return
        config = self.configuration
        payload = config.inputs.get(data_id) if config is not None else None
        if payload is None or not allowed(self.state, PduType.DAT_input_output) \
                or len(datagram) != 5 + payload.size:
            st.dat_dropped += 1
            return
        values = self._store(payload.unpack(datagram[5:]))
        st.dat_received += 1
        self._ticks_without_input = 0
        try:
            self.hooks.on_inputs(data_id, values)
        except Exception as exc:
            log.exception("DCP slave %s: on_inputs failed", self.name)
            self._enter_error(ErrorCode.PROTOCOL_ERROR_GENERIC, f"on_inputs: {exc!r}")

    def _handle_parameters(self, datagram: bytes, seq: int, param_id: int) -> None:
        config = self.configuration
        payload = config.parameters.get(param_id) if config is not None else None
        if payload is None or self._new_data(PduType.DAT_parameter, param_id, seq) is None \
                or not allowed(self.state, PduType.DAT_parameter) or len(datagram) != 5 + payload.size:
            self.stats.dat_dropped += 1
            return
        self._store(payload.unpack(datagram[5:]))
        self.stats.parameters_received += 1

    # --- errors and the safe state -----------------------------------------------------
    def enter_error(self, error_code: ErrorCode = ErrorCode.PROTOCOL_ERROR_GENERIC, reason: str = "",
                    notify: bool = True) -> None:
        """Go to ERROR_HANDLING, safe state, then ERROR_RESOLVED (from the serving thread);
        ``notify=False`` when the link is gone (no NTF can get through)."""
        self._enter_error(ErrorCode(error_code), reason or "requested by the slave", notify)

    def _enter_error(self, error_code: ErrorCode, reason: str, notify: bool = True) -> None:
        self.stats.errors += 1
        log.error("DCP slave %s: error %s in %s: %s", self.name, enum_name(ErrorCode, error_code),
                  self.state.name, reason)
        self.stop_clock()
        self.error_code = error_code
        if self.state in (State.ALIVE, State.ERROR_HANDLING, State.ERROR_RESOLVED) or not notify:
            self._safe(reason)
            if self.state != State.ALIVE:
                self.state = State.ERROR_RESOLVED
            return
        handling, resolved = ERROR_TRANSITION
        self._enter(handling)  # from here a failed send is only logged
        self._safe(reason)
        self._enter(resolved)

    def safe(self, reason: str) -> None:
        """The application's safe state, counted; never raises."""
        self._safe(reason)

    def _safe(self, reason: str) -> None:
        self.stats.safe_state_calls += 1
        try:
            self.hooks.safe_state()
        except Exception:
            log.critical("DCP slave %s: safe_state() failed (%s)", self.name, reason, exc_info=True)


_ACTIONS = {
    PduType.STC_register: SlaveProtocol._do_register,
    PduType.STC_prepare: SlaveProtocol._do_prepare,
    PduType.STC_configure: SlaveProtocol._do_configure,
    PduType.STC_initialize: SlaveProtocol._do_initialize,
    PduType.STC_send_outputs: SlaveProtocol._do_send_outputs,
    PduType.STC_run: SlaveProtocol._do_run,
    PduType.STC_stop: SlaveProtocol._do_stop,
    PduType.STC_deregister: SlaveProtocol._do_deregister,
    PduType.STC_reset: SlaveProtocol._do_reset,
    PduType.CFG_parameter: SlaveProtocol._do_parameter,
    PduType.CFG_clear: SlaveProtocol._do_clear,
    **{t: SlaveProtocol._do_configuration for t in (
        PduType.CFG_time_res, PduType.CFG_steps, PduType.CFG_input, PduType.CFG_output,
        PduType.CFG_scope, PduType.CFG_source_network_information, PduType.CFG_target_network_information,
        PduType.CFG_tunable_parameter, PduType.CFG_param_network_information)},
}
