"""``Cia402Node``: the communication side every emulated CiA 402 drive shares.

On top of EmulatedNode (NMT slave + heartbeat) it adds:
- the object dictionary from the drive's EDS (``eds_name``), with construction overrides;
- the SDO server (pre-operational and operational; a stopped node answers nothing);
- RPDO reception per the mapping objects, applied on reception (transmission type 254/255)
  or at the next SYNC (0..240); the objects of one RPDO are written in mapping order except
  the controlword, which goes last so it acts on the targets and mode that came with it.
  A wrong DLC -> EMCY 0x8210 (once, while the error lasts), the frame is ignored; the
  error resets (EMCY 0x0000) with the next good RPDO. A value the drive refuses (unsupported mode...) is dropped alone and
  counted in ``rejected_pdo_values``;
- TPDO1 then TPDO2 on each SYNC (``on_sync``) while NMT operational;
- EMCY producer (not in NMT stopped) with error register 0x1001 and error code 0x603F;
  faults (``raise_fault``) put the power state machine in fault reaction; a fault reset
  (rising edge of controlword bit 7) clears them and sends the error-reset EMCY (code 0);
- the firmware watchdog 0x2000 (ms, 0 = off), on wall time (``on_wall_tick``): while
  operation enabled, no RPDO and no SYNC for longer than the timeout -> quick stop and
  EMCY 0x8250 (reset, EMCY 0x0000, when RPDOs or SYNCs come back);
- leaving NMT operational while operation enabled -> quick stop;
- ``reset_application`` (NMT reset node/communication, power cycle) restores the OD.

Subclasses (the drive kinds) implement the motion: ``control(dt)`` at every physics substep,
``motion_status()`` (statusword bits 10-13), and optionally ``on_controlword``,
``on_mode_change``, ``on_power_state``, ``reset_motion``.
"""

from __future__ import annotations

import logging
from typing import ClassVar, Mapping

import can

from handbus.firmware_sim.cia402.error_status import ErrorStatus
from handbus.firmware_sim.cia402.object_dictionary import RuntimeObjectDictionary, SdoAbort, key_text
from handbus.firmware_sim.cia402.pdo_map import RECEIVE, TRANSMIT, PdoChannel, PdoMap
from handbus.firmware_sim.cia402.power_state import SUPPORTED_QUICK_STOP_OPTIONS, PowerStateMachine
from handbus.firmware_sim.cia402.sdo_server import SdoServer
from handbus.firmware_sim.node import EmulatedNode
from handbus.errors import ProtocolError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Mode, PowerState, modes_from_mask
from handbus.protocol.cob_id import NMT_ID, SYNC_ID, Function, cob_id
from handbus.protocol.eds import packaged_eds
from handbus.protocol.emcy import EmcyCode
from handbus.protocol.nmt import NmtState, decode_sync
from handbus.protocol.sdo import AbortCode

log = logging.getLogger(__name__)

#: Objects that must not be zero (they divide or they bound a ramp that must end).
NON_ZERO = (
    (odi.PROFILE_ACCELERATION, 0), (odi.PROFILE_DECELERATION, 0),
    (odi.QUICK_STOP_DECELERATION, 0), (odi.PROFILE_VELOCITY, 0), (odi.HOMING_ACCELERATION, 0),
    (odi.MAX_MOTOR_SPEED, 0), (odi.RATED_CURRENT, 0), (odi.RATED_TORQUE, 0),
    (odi.ENCODER_RESOLUTION, 1), (odi.ENCODER_RESOLUTION, 2), (odi.GEAR_RATIO, 1),
    (odi.GEAR_RATIO, 2), (odi.FEED_CONSTANT, 1), (odi.FEED_CONSTANT, 2),
)
#: Unit factors: changing them under a moving axis would make it jump.
FACTORS = (
    (odi.RATED_CURRENT, 0), (odi.RATED_TORQUE, 0), (odi.ENCODER_RESOLUTION, 1),
    (odi.ENCODER_RESOLUTION, 2), (odi.GEAR_RATIO, 1), (odi.GEAR_RATIO, 2),
    (odi.FEED_CONSTANT, 1), (odi.FEED_CONSTANT, 2),
)
#: Power states in which the power stage drives the motor.
POWERED_STATES = (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE)


class Cia402Node(EmulatedNode):
    """Communication side of a CiA 402 drive; subclasses add the motion control."""

    eds_name: ClassVar[str] = ""

    def __init__(self, name: str, node_id: int, *, heartbeat_ms: int | None = None,
                 od_overrides: Mapping[tuple[int, int], int] | None = None):
        overrides = dict(od_overrides or {})
        if heartbeat_ms is not None:
            overrides[(odi.PRODUCER_HEARTBEAT, 0)] = heartbeat_ms
        self.od = RuntimeObjectDictionary(packaged_eds(self.eds_name, node_id), overrides)
        super().__init__(name, node_id, heartbeat_ms=self.od[odi.PRODUCER_HEARTBEAT, 0])
        self.supported_modes = modes_from_mask(self.od[odi.SUPPORTED_DRIVE_MODES, 0])
        self.psm = PowerStateMachine(lambda: self.od[odi.QUICK_STOP_OPTION, 0], self._on_transition)
        self.errors = ErrorStatus(self._send_emcy)
        self.sdo = SdoServer(self.od)
        self.pdos = PdoMap(self.od, lambda: self.nmt_state == NmtState.OPERATIONAL)
        self._sdo_request_id = cob_id(Function.SDO_REQUEST, node_id)
        self._sdo_response_id = cob_id(Function.SDO_RESPONSE, node_id)
        self._emcy_id = cob_id(Function.EMCY, node_id)
        self._rpdo_by_id = {self.pdos.cob_id(ch): ch for ch in RECEIVE}
        # TPDO communication parameters, read at every SYNC: cached per OD generation
        self.od.watch([(ch.comm_index, sub) for ch in TRANSMIT for sub in (1, 2)])
        self._tpdo_params: tuple[int, list] = (-1, [])
        # Diagnostics, kept across resets (they describe the emulation, not the device).
        self.rpdo_length_errors = 0
        self.rejected_pdo_values = 0
        self.watchdog_trips = 0
        self.mode_display = Mode(self.od[odi.MODES_OF_OPERATION, 0])
        self._register_objects()
        self.od.check_overrides()
        self._reset_communication_runtime()

    # -- objects -----------------------------------------------------------------------
    def _register_objects(self) -> None:
        od = self.od
        od.on_write(odi.CONTROLWORD, 0, action=self._on_controlword_written)
        od.on_read(odi.STATUSWORD, 0, self.statusword)
        od.on_write(odi.MODES_OF_OPERATION, 0, validate=self._check_mode, action=self._set_mode)
        od.on_read(odi.MODES_DISPLAY, 0, lambda: int(self.mode_display))
        od.on_read(odi.ERROR_REGISTER, 0, lambda: self.errors.register)
        od.on_read(odi.ERROR_CODE, 0, lambda: self.errors.error_code)
        od.on_write(odi.PRODUCER_HEARTBEAT, 0, action=self._set_heartbeat)
        od.on_write(odi.QUICK_STOP_OPTION, 0, validate=self._check_quick_stop_option)
        od.on_write(odi.COB_ID_SYNC, 0, validate=self._check_sync_cob_id)
        for key in NON_ZERO:
            if key in od.eds:
                od.on_write(*key, validate=self._non_zero(key))
        for key in FACTORS:
            if key in od.eds:
                od.on_write(*key, validate=self._not_while_enabled(key))

    def _check_mode(self, value: int) -> None:
        if value != Mode.NONE and value not in {int(m) for m in self.supported_modes}:
            supported = ", ".join(f"{int(m)} {m.name.lower()}" for m in sorted(self.supported_modes))
            raise SdoAbort(AbortCode.INVALID_VALUE,
                           f"mode {value} not supported by this drive (0x6502: {supported})")

    def _set_mode(self, value: int) -> None:
        old, self.mode_display = self.mode_display, Mode(value)
        if old != self.mode_display:
            self.on_mode_change(old, self.mode_display)

    def _set_heartbeat(self, value: int) -> None:
        self.heartbeat_ms = value

    @staticmethod
    def _check_quick_stop_option(value: int) -> None:
        if value not in SUPPORTED_QUICK_STOP_OPTIONS:
            raise SdoAbort(AbortCode.INVALID_VALUE,
                           f"quick stop option {value} not supported (use one of {SUPPORTED_QUICK_STOP_OPTIONS})")

    @staticmethod
    def _check_sync_cob_id(value: int) -> None:
        if value != SYNC_ID:
            raise SdoAbort(AbortCode.INVALID_VALUE,
                           f"this drive consumes SYNC on 0x{SYNC_ID:03X} only and never produces it")

    @staticmethod
    def _non_zero(key):
        def check(value: int) -> None:
            if value == 0:
                raise SdoAbort(AbortCode.VALUE_TOO_LOW, f"{key_text(*key)} must not be 0")
        return check

    def _not_while_enabled(self, key):
        def check(_value: int) -> None:
            if self.psm.state in POWERED_STATES:
                raise SdoAbort(AbortCode.DEVICE_STATE,
                               f"{key_text(*key)} is a unit factor: change it with the drive disabled")
        return check

    # -- power state machine -----------------------------------------------------------
    def _on_controlword_written(self, controlword: int) -> None:
        previous = self.psm.previous_controlword
        self.psm.apply_controlword(controlword)
        self.on_controlword(controlword, previous)

    def _on_transition(self, old: PowerState, new: PowerState, number: int) -> None:
        if number == 15:
            self.errors.clear_faults()
        if new == PowerState.OPERATION_ENABLED:
            self._comm_pending = True  # the watchdog counts from enabling, not from the last frame
        self.on_power_state(old, new, number)

    def raise_fault(self, code: int, manufacturer: bytes = b"") -> None:
        """A drive fault (fault injection, or the firmware's own checks): EMCY + fault reaction."""
        self.errors.raise_error(code, fault=True, manufacturer=manufacturer)
        self.psm.fault()

    def statusword(self) -> int:
        return self.psm.statusword(warning=self.errors.warning, **self.motion_status())

    @property
    def power_stage_on(self) -> bool:
        return self.psm.state in POWERED_STATES

    # -- frames ------------------------------------------------------------------------
    def rx_ids(self):
        return (*super().rx_ids(), SYNC_ID, self._sdo_request_id, *self._rpdo_by_id)

    def on_frame(self, msg: can.Message, wall_time: float) -> None:
        if not self.powered or msg.is_error_frame or msg.is_extended_id:
            return
        arbitration_id = msg.arbitration_id
        if arbitration_id == NMT_ID:
            super().on_frame(msg, wall_time)
            return
        if msg.is_remote_frame:
            self.malformed_frames += 1  # no object of this node is served by RTR
            return
        data = bytes(msg.data)
        if arbitration_id == SYNC_ID:
            self._on_sync_frame(data, wall_time)
        elif arbitration_id == self._sdo_request_id:
            self._on_sdo_request(data)
        elif arbitration_id in self._rpdo_by_id:
            self._on_rpdo(self._rpdo_by_id[arbitration_id], data, wall_time)

    def _on_sync_frame(self, data: bytes, wall_time: float) -> None:
        try:
            decode_sync(data)
        except ProtocolError as exc:
            self.malformed_frames += 1
            log.debug("%s: ignoring malformed SYNC: %s", self.name, exc)
            return
        if self.nmt_state != NmtState.STOPPED:
            self._communication_seen(wall_time)

    def _on_sdo_request(self, data: bytes) -> None:
        if self.nmt_state == NmtState.STOPPED:
            return  # CiA 301: a stopped node serves NMT (and heartbeat) only
        if len(data) != 8:
            self.malformed_frames += 1
        answer = self.sdo.handle(data)
        if answer is not None:
            self.transmit(self._sdo_response_id, answer)

    def _on_rpdo(self, channel: PdoChannel, data: bytes, wall_time: float) -> None:
        if not self.operational or not self.pdos.valid(channel):
            return
        try:
            values = self.pdos.unpack(channel, data)
        except ProtocolError as exc:
            self.rpdo_length_errors += 1
            log.debug("%s: %s", self.name, exc)
            self.errors.raise_error(EmcyCode.PDO_LENGTH, fault=False)
            return
        self.errors.clear(EmcyCode.PDO_LENGTH)
        self._communication_seen(wall_time)
        if self.pdos.transmission_type(channel) <= 240:
            self._sync_rpdos[channel.name] = values  # synchronous: takes effect at the next SYNC
        else:
            self._apply_rpdo(values)

    def _apply_rpdo(self, values: list[tuple[int, int, int]]) -> None:
        ordered = sorted(values, key=lambda item: item[0] == odi.CONTROLWORD)  # stable sort
        for index, sub, value in ordered:
            try:
                self.od.write(index, sub, value)
            except SdoAbort as exc:
                self.rejected_pdo_values += 1
                log.debug("%s: RPDO value %s = %d refused: %s", self.name, key_text(index, sub), value, exc)

    def on_sync(self, counter: int | None, sim_time: float) -> None:
        if not self.powered or self.nmt_state == NmtState.STOPPED:
            return
        self._communication_seen(None)
        if not self.operational:
            return
        pending, self._sync_rpdos = self._sync_rpdos, {}
        for values in pending.values():
            self._apply_rpdo(values)
        counts = self._tpdo_sync_count
        for channel, name, cob, transmission_type in self._valid_tpdos():
            counts[name] += 1
            if counts[name] % transmission_type == 0:
                self.transmit(cob, self.pdos.pack(channel))

    def _valid_tpdos(self) -> list:
        """(channel, name, COB-ID, transmission type) of each valid TPDO, in TRANSMIT order;
        recomputed only when a TPDO communication object may have changed."""
        generation, tpdos = self._tpdo_params
        if generation != self.od.generation:
            pdos = self.pdos
            tpdos = [(ch, ch.name, pdos.cob_id(ch), pdos.transmission_type(ch)) for ch in TRANSMIT if pdos.valid(ch)]
            self._tpdo_params = (self.od.generation, tpdos)
        return tpdos

    def _send_emcy(self, payload: bytes) -> None:
        if self.powered and self.nmt_state != NmtState.STOPPED:
            self.transmit(self._emcy_id, payload)

    # -- watchdog (wall time) ----------------------------------------------------------
    def _communication_seen(self, wall_time: float | None) -> None:
        if wall_time is None:
            self._comm_pending = True  # on_sync carries no wall time: the next tick stamps it
        else:
            self._last_comm = max(self._last_comm, wall_time)
        self.errors.clear(EmcyCode.RPDO_TIMEOUT)

    def on_wall_tick(self, wall_time: float) -> None:
        super().on_wall_tick(wall_time)
        if not self.powered:
            return
        if self._comm_pending:
            self._comm_pending = False
            self._last_comm = max(self._last_comm, wall_time)
        if not self.psm.operation_enabled:  # checked first: the OD read is not needed then
            return
        timeout_ms = self.od[odi.WATCHDOG_MS, 0]
        if timeout_ms and wall_time - self._last_comm > timeout_ms / 1000.0:
            self.watchdog_trips += 1
            log.info("%s: no RPDO/SYNC for %.0f ms (watchdog %d ms): quick stop", self.name,
                     (wall_time - self._last_comm) * 1000.0, timeout_ms)
            self.psm.quick_stop()
            self.errors.raise_error(EmcyCode.RPDO_TIMEOUT, fault=False)

    # -- NMT ---------------------------------------------------------------------------
    def on_nmt_state_change(self, old: NmtState, new: NmtState) -> None:
        if old == NmtState.OPERATIONAL:
            self.psm.quick_stop()  # no more RPDOs will come: stop the axis under control
            self._sync_rpdos = {}
        if new == NmtState.OPERATIONAL:
            self._tpdo_sync_count = {ch.name: 0 for ch in TRANSMIT}

    def reset_application(self) -> None:
        self.od.reset()
        self.pdos.invalidate()
        self.errors.reset()
        self.heartbeat_ms = self.od[odi.PRODUCER_HEARTBEAT, 0]
        self.mode_display = Mode(self.od[odi.MODES_OF_OPERATION, 0])  # the power-on mode
        self.psm.reset()
        self._reset_communication_runtime()
        self.reset_motion()

    def _reset_communication_runtime(self) -> None:
        self._sync_rpdos: dict[str, list[tuple[int, int, int]]] = {}
        self._tpdo_sync_count = {ch.name: 0 for ch in TRANSMIT}
        self._last_comm = float("-inf")
        self._comm_pending = False

    # -- physics -----------------------------------------------------------------------
    def pre_step(self, world, dt: float) -> None:
        if not self.powered:
            self.output_off()
            return
        self.control(dt)
        if self.psm.state == PowerState.FAULT_REACTION_ACTIVE:
            self.psm.fault_reaction_complete()  # the reaction (power stage off) took one step

    # -- subclass interface ------------------------------------------------------------
    def control(self, dt: float) -> None:
        """One control step before a physics substep of ``dt`` seconds."""

    def output_off(self) -> None:
        """Power stage off (node powered down): no torque / hold."""

    def motion_status(self) -> dict[str, bool]:
        """Statusword bits 10-13 as keyword flags of PowerStateMachine.statusword."""
        return {}

    def on_controlword(self, controlword: int, previous: int) -> None:
        """Mode-specific controlword bits (4, 5, 6, 8), after the power state was updated."""

    def on_mode_change(self, old: Mode, new: Mode) -> None:
        pass

    def on_power_state(self, old: PowerState, new: PowerState, number: int) -> None:
        pass

    def reset_motion(self) -> None:
        """Power-on values of the motion side (encoder zero, profile state)."""
