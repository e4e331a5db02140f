"""Test-side scripted peer for the CiA 301 / 402 driver tests (no tests in this module).

``FakeDrive`` sits on a second python-can virtual bus on the same channel as the driver's
FramePump and answers frames exactly as docs/protocol.md defines: an expedited SDO server on
a dict built from the packaged EDS, NMT slave, heartbeat/EMCY producer, and a small CiA 402
slave (power state machine with the fault-reset edge, profile position handshake, homing)
that sends TPDO1 then TPDO2 on every SYNC. Tests can tell it to abort, go silent, send EMCY,
report FAULT. Everything it receives is recorded in ``rx`` (the host's frames on the wire).

It is deliberately independent of the driver code: it uses only handbus.protocol.
"""

from __future__ import annotations

import asyncio
import uuid
from contextlib import asynccontextmanager

import can

from handbus.bus import FramePump
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import (
    STATE_STATUSWORD,
    Mode,
    PowerState,
    decode_command,
)
from handbus.protocol.cob_id import NMT_ID, SYNC_ID, Function, cob_id
from handbus.protocol.eds import packaged_eds
from handbus.protocol.emcy import encode_emcy
from handbus.protocol.nmt import NmtCommand, NmtState, decode_nmt, encode_heartbeat, encode_sync
from handbus.protocol.pdo import decode_rpdo1, decode_rpdo2, encode_tpdo1, encode_tpdo2
from handbus.protocol.sdo import (
    AbortCode,
    decode_request,
    encode_abort,
    encode_read_response,
    encode_write_response,
)

S = PowerState


def slave_transition(state: PowerState, controlword: int, previous: int | None) -> PowerState:
    """Reference CiA 402 slave (CiA 402-2 figure 11), quick-stop option code 2 ignored:
    QUICK_STOP_ACTIVE is left only by disable voltage. Fault reset = rising edge of bit 7."""
    if state == S.FAULT:
        rising = controlword & 0x80 and not ((previous or 0) & 0x80)
        return S.SWITCH_ON_DISABLED if rising else S.FAULT
    if state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE):
        return state  # these leave on their own (see FakeDrive.on_sync)
    cmd = decode_command(controlword, state)
    table = {
        S.SWITCH_ON_DISABLED: {"shutdown": S.READY_TO_SWITCH_ON},
        S.READY_TO_SWITCH_ON: {"switch_on": S.SWITCHED_ON, "disable_voltage": S.SWITCH_ON_DISABLED,
                               "quick_stop": S.SWITCH_ON_DISABLED},
        S.SWITCHED_ON: {"enable_operation": S.OPERATION_ENABLED, "shutdown": S.READY_TO_SWITCH_ON,
                        "disable_voltage": S.SWITCH_ON_DISABLED, "quick_stop": S.SWITCH_ON_DISABLED},
        S.OPERATION_ENABLED: {"disable_operation": S.SWITCHED_ON, "shutdown": S.READY_TO_SWITCH_ON,
                              "disable_voltage": S.SWITCH_ON_DISABLED,
                              "quick_stop": S.QUICK_STOP_ACTIVE},
        S.QUICK_STOP_ACTIVE: {"disable_voltage": S.SWITCH_ON_DISABLED},
    }
    return table[state].get(cmd, state)


def sdo_cs(msg: can.Message) -> int:
    return msg.data[0] >> 5


class FakeDrive:
    """Scripted CiA 402 peer. Construct inside the running loop; ``close()`` at the end."""

    def __init__(self, channel: str, node_id: int = 3, eds: str = "servo_amp.eds", *,
                 operational: bool = True, state: PowerState = S.SWITCH_ON_DISABLED,
                 heartbeat: bool = True):
        self.node_id = node_id
        self.od = packaged_eds(eds, node_id)
        self.values = self.od.defaults()
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.rx: list[can.Message] = []
        self.nmt = NmtState.OPERATIONAL if operational else NmtState.PRE_OPERATIONAL
        self.state = state
        self.controlword: int | None = None
        self.mode = 0
        self.target_velocity = 0
        self.target_position = 0
        self.target_torque = 0
        self.position = 0
        self.velocity = 0
        self.current = 0
        self.torque = 0
        # scripting knobs
        self.sdo_silent = False
        self.sdo_abort: dict[tuple[int, int], int] = {}  # (index, sub) -> abort code
        self.sdo_reply_override = None                   # callable(request msg) -> bytes | None
        self.sdo_delay_s = 0.0
        self.pdo_silent = False
        self.ignore_controlword = False   # a drive stuck in its power state
        self.pp_step = 1000          # increments per SYNC in profile position
        self.homing_cycles = 2
        self.homing_fails = False
        # observations
        self.sdo_in_flight = 0
        self.sdo_max_in_flight = 0
        self.sdo_requests: list[tuple[str, int, int]] = []
        self.sdo_aborts_received: list[tuple[int, int, int]] = []
        self.syncs = 0
        self.log: list[tuple[str, int]] = []   # ("rpdo1", controlword) / ("tpdo1", statusword)
        self._setpoint_ack = False
        self._pp_target: int | None = None
        self._homing_left: int | None = None
        self._homing_attained = False
        self._homing_error = False
        self.heartbeat_on = heartbeat    # producer heartbeat at the period in 0x1017
        self._loop = asyncio.get_running_loop()
        self._notifier = can.Notifier(self.bus, [self._on_frame], timeout=0.02, loop=self._loop)
        self._hb_timer = self._loop.call_soon(self._heartbeat_tick)

    def _heartbeat_tick(self) -> None:
        period_ms = self.values[(odi.PRODUCER_HEARTBEAT, 0)]
        if self.heartbeat_on and period_ms:
            self.heartbeat()
        self._hb_timer = self._loop.call_later((period_ms or 100) / 1000, self._heartbeat_tick)

    def go_silent(self) -> None:
        """Unplugged: no heartbeat, no SDO answers, no PDOs."""
        self.heartbeat_on = False
        self.sdo_silent = True
        self.pdo_silent = True

    # -- plumbing ------------------------------------------------------------------------
    def send(self, fn: Function, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id(fn, self.node_id), data=data,
                                  is_extended_id=False))

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def close(self) -> None:
        self._hb_timer.cancel()
        self._notifier.stop(timeout=0.5)
        self.bus.shutdown()

    def frames(self, fn: Function) -> list[can.Message]:
        aid = cob_id(fn, self.node_id)
        return [m for m in self.rx if m.arbitration_id == aid]

    def rpdo1s(self):
        return [decode_rpdo1(bytes(m.data)) for m in self.frames(Function.RPDO1)]

    def rpdo2s(self):
        return [decode_rpdo2(bytes(m.data)) for m in self.frames(Function.RPDO2)]

    def _on_frame(self, msg: can.Message) -> None:
        self.rx.append(msg)
        aid = msg.arbitration_id
        if aid == NMT_ID:
            self._on_nmt(bytes(msg.data))
        elif aid == SYNC_ID:
            self.on_sync()
        elif aid == cob_id(Function.SDO_REQUEST, self.node_id):
            self._on_sdo(msg)
        elif aid == cob_id(Function.RPDO1, self.node_id):
            self._on_rpdo1(bytes(msg.data))
        elif aid == cob_id(Function.RPDO2, self.node_id):
            rp = decode_rpdo2(bytes(msg.data))
            self.target_position, self.target_torque = rp.target_position, rp.target_torque

    # -- NMT / heartbeat / EMCY -----------------------------------------------------------
    def _on_nmt(self, data: bytes) -> None:
        command, target = decode_nmt(data)
        if target not in (0, self.node_id):
            return
        if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.reboot()
        else:
            self.nmt = {NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
                        NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL}[command]

    def heartbeat(self, state: NmtState | None = None) -> None:
        self.send(Function.HEARTBEAT, encode_heartbeat(self.nmt if state is None else state))

    def reboot(self) -> None:
        self.values = self.od.defaults()
        self.state = S.SWITCH_ON_DISABLED
        self.nmt = NmtState.PRE_OPERATIONAL
        self.heartbeat(NmtState.BOOT_UP)

    def emcy(self, code: int, register: int = 0x01) -> None:
        self.send(Function.EMCY, encode_emcy(code, register))

    def fault(self, emcy_code: int | None = None) -> None:
        self.state = S.FAULT
        if emcy_code is not None:
            self.emcy(emcy_code)

    # -- SDO server ----------------------------------------------------------------------
    def _on_sdo(self, msg: can.Message) -> None:
        req = decode_request(bytes(msg.data))
        if req.kind == "abort":
            self.sdo_aborts_received.append((req.index, req.subindex, req.abort_code))
            return
        self.sdo_requests.append((req.kind, req.index, req.subindex))
        if self.sdo_silent:
            return
        self.sdo_in_flight += 1
        self.sdo_max_in_flight = max(self.sdo_max_in_flight, self.sdo_in_flight)
        if self.sdo_delay_s:
            self._loop.call_later(self.sdo_delay_s, self._answer_sdo, msg, req)
        else:
            self._answer_sdo(msg, req)

    def _answer_sdo(self, msg, req) -> None:
        self.sdo_in_flight -= 1
        reply = self._sdo_reply(msg, req)
        self.send(Function.SDO_RESPONSE, reply)

    def _sdo_reply(self, msg, req) -> bytes:
        key = (req.index, req.subindex)
        if self.sdo_reply_override is not None:
            override = self.sdo_reply_override(msg)
            if override is not None:
                return override
        if key in self.sdo_abort:
            return encode_abort(req.index, req.subindex, self.sdo_abort[key])
        entry = self.od.get(*key)
        if entry is None:
            code = AbortCode.NO_SUBINDEX if self.od.has_index(req.index) else AbortCode.NO_OBJECT
            return encode_abort(req.index, req.subindex, code)
        if req.kind == "read":
            if key == (odi.STATUSWORD, 0):
                return encode_read_response(*key, entry.encode(self.statusword()))
            return encode_read_response(*key, entry.encode(self.values[key]))
        if not entry.writable:
            return encode_abort(req.index, req.subindex, AbortCode.READ_ONLY)
        if len(req.data) != entry.size:
            return encode_abort(req.index, req.subindex, AbortCode.LENGTH_MISMATCH)
        value = entry.decode(req.data)
        lo, hi = entry.limits()
        if value > hi:
            return encode_abort(req.index, req.subindex, AbortCode.VALUE_TOO_HIGH)
        if value < lo:
            return encode_abort(req.index, req.subindex, AbortCode.VALUE_TOO_LOW)
        self.values[key] = value
        return encode_write_response(*key)

    # -- CiA 402 slave ---------------------------------------------------------------------
    def statusword(self) -> int:
        sw = STATE_STATUSWORD[self.state] | (1 << 9)  # remote
        if self.state == S.OPERATION_ENABLED:
            if self.mode == Mode.PROFILE_POSITION:
                if self._setpoint_ack:
                    sw |= 1 << 12
                if self._pp_target is None or self.position == self._pp_target:
                    sw |= 1 << 10
            elif self.mode == Mode.HOMING:
                if self._homing_attained:
                    sw |= (1 << 12) | (1 << 10)
                if self._homing_error:
                    sw |= 1 << 13
        return sw

    def _on_rpdo1(self, data: bytes) -> None:
        rp = decode_rpdo1(data)
        self.log.append(("rpdo1", rp.controlword))
        previous = self.controlword
        self.controlword = rp.controlword
        self.mode = rp.mode
        self.target_velocity = rp.target_velocity
        if not self.ignore_controlword:
            self.state = slave_transition(self.state, rp.controlword, previous)
        bit4 = bool(rp.controlword & 0x10)
        bit4_rose = bit4 and not ((previous or 0) & 0x10)
        if self.state != S.OPERATION_ENABLED:
            return
        if self.mode == Mode.PROFILE_POSITION:
            if bit4_rose and not self._setpoint_ack:
                self._pp_target = self.target_position
                self._setpoint_ack = True
            elif not bit4:
                self._setpoint_ack = False
        elif self.mode == Mode.HOMING and bit4_rose:
            self._homing_attained = False
            self._homing_error = False
            self._homing_left = self.homing_cycles

    def on_sync(self) -> None:
        self.syncs += 1
        if self.state == S.OPERATION_ENABLED:
            if self.mode == Mode.PROFILE_POSITION and self._pp_target is not None:
                delta = self._pp_target - self.position
                step = max(-self.pp_step, min(self.pp_step, delta))
                self.position += step
                self.velocity = step
            elif self.mode in (Mode.PROFILE_VELOCITY, Mode.CYCLIC_SYNC_VELOCITY):
                self.velocity = self.target_velocity
                self.position += self.target_velocity // 100
            elif self.mode == Mode.HOMING and self._homing_left is not None:
                self._homing_left -= 1
                if self._homing_left <= 0:
                    self._homing_left = None
                    if self.homing_fails:
                        self._homing_error = True
                    else:
                        self._homing_attained = True
                        self.position = 0
        if self.nmt != NmtState.OPERATIONAL or self.pdo_silent:
            return
        statusword = self.statusword()
        self.log.append(("tpdo1", statusword))
        self.send(Function.TPDO1, encode_tpdo1(statusword, self.mode, self.velocity))
        self.send(Function.TPDO2, encode_tpdo2(self.position, self.current, self.torque))


SYNC = can.Message(arbitration_id=SYNC_ID, data=encode_sync(None), is_extended_id=False)


async def until(predicate, timeout: float = 5.0) -> None:
    """Wait until ``predicate()`` holds; the timeout is a safety limit, not a measurement."""
    async with asyncio.timeout(timeout):
        while not predicate():
            await asyncio.sleep(0.001)


class LockStep:
    """Host-side lock-step clock for tests: the next SYNC goes out when the drive's TPDO2
    of the previous one arrived (the drive's feedback listener), as the rig does."""

    def __init__(self, pump, drive, max_cycles: int = 200):
        self.pump = pump
        self.drive = drive
        self.max_cycles = max_cycles
        self.cycles = 0
        self.running = False
        drive.add_feedback_listener(self._on_feedback)

    def start(self) -> None:
        self.running = True
        self.tick()

    def stop(self) -> None:
        self.running = False

    def tick(self) -> None:
        self.cycles += 1
        self.pump.send(SYNC)

    def _on_feedback(self, drive) -> None:
        if self.running and self.cycles < self.max_cycles:
            self.tick()


@asynccontextmanager
async def bus_with_peer(node_id: int = 3, eds: str = "servo_amp.eds", **peer_kwargs):
    """(pump, peer) on a fresh virtual channel; everything is shut down afterwards."""
    channel = f"test_dev_cia402_{uuid.uuid4().hex}"
    host_bus = can.Bus(interface="virtual", channel=channel)
    pump = FramePump(host_bus, owns_bus=True)
    pump.start()
    peer = FakeDrive(channel, node_id, eds, **peer_kwargs)
    try:
        yield pump, peer
    finally:
        peer.close()
        await pump.stop()
