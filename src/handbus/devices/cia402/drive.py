"""Host-side CiA 402 drive: bring-up over SDO, power state walks over PDOs, fault supervision.

Feedback arrives in TPDO1 (statusword, mode display, velocity) and TPDO2 (position,
current, torque). Drives send both on every SYNC, TPDO1 first (docs/protocol.md "Clocks"),
so a feedback listener registered with ``add_feedback_listener`` is called once per cycle,
after TPDO2, with the whole cycle's feedback in place: that is how the rig knows a drive's
lock-step cycle is complete.

How a power state walk (enable, disable, fault reset, quick stop) progresses: it is driven
by feedback, not by a timer. Each TPDO1 carries a fresh statusword; on it the driver asks
``power_state.next_controlword`` for the next word and sends it in RPDO1 at once. The drive
acts on the RPDO on reception and reports the new state in the TPDO1 of the next SYNC. So in
lock-step one transition takes one SYNC cycle (SWITCH_ON_DISABLED -> OPERATION_ENABLED is
three cycles, FAULT adds two for the reset edge), and the walk only moves while somebody
(the rig's cycle loop) keeps sending SYNC; the driver never sends SYNC itself. In
free-running the same code runs at the SYNC rate. ``enable`` fails with DeviceTimeout naming
the state it is stuck in, or saying that no TPDO1 came at all (node not OPERATIONAL, no SYNC).

Faults: a FAULT / FAULT_REACTION_ACTIVE statusword, an EMCY with a non-zero code, a lost
heartbeat or an unexpected boot-up latch ``drive.fault`` (a reason string) and call the fault
listeners once; the control runtime uses them to stop the controllers on this drive.
``enable`` (which resets a FAULT drive through the rising edge of bit 7) or ``fault_reset``
clear it.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import can

from handbus.devices.cia402 import power_state
from handbus.devices.cia402.units import DriveScaling
from handbus.devices.network.emcy import EmcyConsumer, describe_emcy
from handbus.devices.network.errors import DeviceFault, DeviceTimeout, NotReady, PdoMappingError
from handbus.devices.network.heartbeat import HeartbeatConsumer
from handbus.devices.network.sdo_client import SdoClient
from handbus.errors import ConfigError, ProtocolError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Command, Mode, PowerState, decode_state, modes_from_mask
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.eds import ObjectDictionary, load_eds, packaged_eds
from handbus.protocol.emcy import Emcy, EmcyCode
from handbus.protocol.nmt import NmtState
from handbus.protocol.pdo import MAPPING, decode_tpdo1, decode_tpdo2, encode_rpdo1, encode_rpdo2

log = logging.getLogger(__name__)

FaultListener = Callable[["Cia402Drive", str], None]
FeedbackListener = Callable[["Cia402Drive"], None]

#: PDO -> its mapping parameter object (CiA 301 0x1600.. RPDO, 0x1A00.. TPDO)
MAPPING_OBJECT = {"rpdo1": 0x1600, "rpdo2": 0x1601, "tpdo1": 0x1A00, "tpdo2": 0x1A01}
CIA402_PROFILE = 402


@dataclass(frozen=True)
class Identity:
    """0x1018 identity object."""

    vendor_id: int
    product_code: int
    revision: int
    serial: int


class _Walk:
    """One power state walk in progress: target state plus an extra completion check."""

    def __init__(self, target: PowerState, done: Callable[[], bool], purpose: str,
                 future: asyncio.Future, start_count: int):
        self.target = target
        self.done = done
        self.purpose = purpose
        self.future = future
        self.start_count = start_count


class _StatusWaiter:
    """Awaits a statusword condition: ``check()`` returns True when met, or raises to fail."""

    def __init__(self, check: Callable[[], bool], future: asyncio.Future):
        self.check = check
        self.future = future


class Cia402Drive:
    """Base driver of a CiA 402 node with the handbus default PDO mapping.

    Subclasses say which modes they can command (``DRIVER_MODES``) and add the SI interface.
    """

    DRIVER_MODES: frozenset[Mode] = frozenset()

    def __init__(
        self,
        pump,
        node_id: int,
        *,
        name: str,
        eds: str | ObjectDictionary = "servo_amp.eds",
        limits,
        heartbeat_timeout_s: float = 0.3,
        sdo_timeout_s: float = 0.5,
        watchdog_s: float = 0.1,
        state_timeout_s: float = 1.0,
    ):
        self.name = name
        self.node_id = node_id
        self.limits = limits
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.watchdog_s = watchdog_s
        self.state_timeout_s = state_timeout_s
        self.od = self._load_od(eds, node_id)
        self._pump = pump

        self.sdo = SdoClient(pump, node_id, od=self.od, timeout_s=sdo_timeout_s, name=name)
        self.heartbeat = HeartbeatConsumer(
            pump, node_id, name=name, timeout_s=heartbeat_timeout_s,
            on_timeout=self._on_heartbeat_lost, on_boot_up=self._on_boot_up)
        self.emcy = EmcyConsumer(pump, node_id, name=name, on_emcy=self._on_emcy)

        self._tpdo1_id = cob_id(Function.TPDO1, node_id)
        self._tpdo2_id = cob_id(Function.TPDO2, node_id)
        self._rpdo1_id = cob_id(Function.RPDO1, node_id)
        self._rpdo2_id = cob_id(Function.RPDO2, node_id)
        self._unsubscribers = [pump.subscribe(self._tpdo1_id, self._on_tpdo1, node=name),
                               pump.subscribe(self._tpdo2_id, self._on_tpdo2, node=name)]

        # bring-up results (configure)
        self.configured = False
        self.identity: Identity | None = None
        self.supported_modes: frozenset[Mode] = frozenset()
        self.scaling: DriveScaling | None = None
        self.factors: dict[str, int] = {}

        # latest feedback, wire units
        self.statusword: int | None = None
        self.power_state: PowerState | None = None
        self.mode_display: int | None = None
        self.velocity_raw = 0
        self.position_raw = 0
        self.current_raw = 0
        self.torque_raw = 0
        self.tpdo1_received = 0
        self.tpdo2_received = 0
        self.malformed_pdos = 0

        # what we command
        self.mode: Mode = Mode.NONE
        self._controlword: int | None = None   # last word sent; None: unknown to us
        self.target_velocity_raw = 0
        self.target_position_raw = 0
        self.target_torque_raw = 0

        self.fault: str | None = None
        self._fault_listeners: list[FaultListener] = []
        self._feedback_listeners: list[FeedbackListener] = []
        self._walk: _Walk | None = None
        self._waiters: list[_StatusWaiter] = []

    @staticmethod
    def _load_od(eds: str | ObjectDictionary, node_id: int) -> ObjectDictionary:
        if isinstance(eds, ObjectDictionary):
            return eds
        if Path(eds).is_file():
            return load_eds(eds, node_id)
        return packaged_eds(eds, node_id)

    # -- listeners -----------------------------------------------------------------------
    @property
    def faulted(self) -> bool:
        return self.fault is not None

    def add_fault_listener(self, callback: FaultListener) -> None:
        """``callback(drive, reason)`` when the drive enters a fault (once per fault)."""
        self._fault_listeners.append(callback)

    def remove_fault_listener(self, callback: FaultListener) -> None:
        self._fault_listeners.remove(callback)

    def add_feedback_listener(self, callback: FeedbackListener) -> None:
        """``callback(drive)`` after each TPDO2, i.e. once the cycle's feedback is complete."""
        self._feedback_listeners.append(callback)

    def remove_feedback_listener(self, callback: FeedbackListener) -> None:
        self._feedback_listeners.remove(callback)

    def close(self) -> None:
        for unsubscribe in self._unsubscribers:
            unsubscribe()
        self.sdo.close()
        self.heartbeat.close()
        self.emcy.close()
        self._fail_all(DeviceFault(f"{self.name}: driver closed"), including_walk=True)

    # -- bring-up ------------------------------------------------------------------------
    async def configure(self) -> None:
        """Read identity, modes and factor objects; write heartbeat, watchdog, max current;
        verify the PDO mapping. Call in PRE_OPERATIONAL (or OPERATIONAL), before ``enable``."""
        read = self.sdo.read
        device_type = await read(odi.DEVICE_TYPE)
        if device_type & 0xFFFF != CIA402_PROFILE:
            raise ConfigError(
                f"{self.name}: node {self.node_id} device type 0x{device_type:08X} is not a "
                f"CiA 402 drive: check the node id in the rig file")
        self.identity = Identity(*[await read(odi.IDENTITY, sub) for sub in (1, 2, 3, 4)])
        self._check_identity(self.identity)
        mask = await read(odi.SUPPORTED_DRIVE_MODES)
        self.supported_modes = frozenset(modes_from_mask(mask))

        f = self.factors
        f["encoder_increments"] = await read(odi.ENCODER_RESOLUTION, 1)
        f["encoder_motor_revolutions"] = await read(odi.ENCODER_RESOLUTION, 2)
        f["gear_motor_revolutions"] = await read(odi.GEAR_RATIO, 1)
        f["gear_shaft_revolutions"] = await read(odi.GEAR_RATIO, 2)
        if self.od.get(odi.FEED_CONSTANT, 1) is not None:
            f["feed_um"] = await read(odi.FEED_CONSTANT, 1)
            f["feed_shaft_revolutions"] = await read(odi.FEED_CONSTANT, 2)
        f["rated_current_ma"] = await read(odi.RATED_CURRENT)
        f["rated_torque_mnm"] = await read(odi.RATED_TORQUE)
        self.scaling = self._make_scaling(f)

        await self._check_pdo_mapping()
        # Producer heartbeat at a third of our timeout: two lost heartbeats are tolerated.
        await self.sdo.write(odi.PRODUCER_HEARTBEAT, 0, max(1, int(self.heartbeat_timeout_s * 1000 / 3)))
        await self.sdo.write(odi.WATCHDOG_MS, 0, round(self.watchdog_s * 1000))
        await self.sdo.write(odi.MAX_CURRENT, 0, self._max_current_per_mille())
        await self._configure_more()
        self.heartbeat.start_monitoring()
        self.configured = True
        log.info("%s: configured node %d, serial %d, modes %s", self.name, self.node_id,
                 self.identity.serial, sorted(m.name for m in self.supported_modes))

    def _check_identity(self, identity: Identity) -> None:
        expected = {sub: self.od.get(odi.IDENTITY, sub) for sub in (1, 2)}
        got = {1: identity.vendor_id, 2: identity.product_code}
        for sub, entry in expected.items():
            if entry is not None and entry.default != got[sub]:
                raise ConfigError(
                    f"{self.name}: node {self.node_id} reports {entry.name} 0x{got[sub]:08X}, "
                    f"but {Path(self.od.source).name} describes 0x{entry.default:08X}: wrong node "
                    f"id or wrong EDS for this node in the rig file")

    def _make_scaling(self, factors: dict[str, int]) -> DriveScaling:
        raise NotImplementedError

    async def _configure_more(self) -> None:
        """Subclass hook, runs at the end of ``configure``."""

    def _max_current_per_mille(self) -> int:
        rated_a = self.factors["rated_current_ma"] / 1000.0
        # round down: the drive's limit must never exceed the rig's
        return math.floor(self.limits.max_current / rated_a * 1000.0 + 1e-9)

    async def _check_pdo_mapping(self) -> None:
        for pdo, expected in MAPPING.items():
            index = MAPPING_OBJECT[pdo]
            count = await self.sdo.read(index, 0)
            actual = [await self.sdo.read(index, sub) for sub in range(1, count + 1)]
            wanted = [(i << 16) | (s << 8) | bits for i, s, bits in expected]
            if actual != wanted:
                show = lambda words: ", ".join(f"0x{w:08X}" for w in words) or "nothing"  # noqa: E731
                raise PdoMappingError(
                    f"{self.name}: node {self.node_id} {pdo.upper()} mapping 0x{index:04X} is "
                    f"[{show(actual)}], handbus needs the default [{show(wanted)}] "
                    f"(docs/protocol.md): restore the drive's default PDO mapping")

    # -- feedback ------------------------------------------------------------------------
    def _on_tpdo1(self, msg) -> None:
        try:
            statusword, mode_display, velocity = decode_tpdo1(bytes(msg.data))
        except ProtocolError as exc:
            self.malformed_pdos += 1
            log.debug("%s: ignoring malformed TPDO1: %s", self.name, exc)
            return
        state = decode_state(statusword)
        previous = self.power_state
        self.statusword = statusword
        self.power_state = state
        self.mode_display = mode_display
        self.velocity_raw = velocity
        self.tpdo1_received += 1
        if state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            self._set_fault(f"drive reports {state.name} (statusword 0x{statusword:04X})",
                            from_drive=True)
        elif previous == PowerState.OPERATION_ENABLED != state and self._holding_enabled():
            # The host still sends "enable operation" and started no walk, yet the drive
            # dropped out: a drive-side stop (its RPDO/SYNC watchdog, whose EMCY may have been
            # lost with the frames of a stall; an internal limit). Latch it like a fault, so
            # the rig stops and a person resets, instead of staying "enabled" with a dead axis.
            self._set_fault(f"drive left OPERATION_ENABLED on its own: now {state.name} (statusword "
                            f"0x{statusword:04X}) while the host held it enabled; reset, then enable",
                            from_drive=True)
        if self._walk is not None:
            self._advance_walk(state)
        if self._waiters:
            self._check_waiters()

    def _holding_enabled(self) -> bool:
        """The host's last controlword was "enable operation" (bits 0-3 set, no fault-reset
        edge; the halt bit does not matter) and no power-state walk is under way."""
        word = self._controlword
        return self._walk is None and self.fault is None and word is not None and word & 0x8F == 0x0F

    def _on_tpdo2(self, msg) -> None:
        try:
            self.position_raw, self.current_raw, self.torque_raw = decode_tpdo2(bytes(msg.data))
        except ProtocolError as exc:
            self.malformed_pdos += 1
            log.debug("%s: ignoring malformed TPDO2: %s", self.name, exc)
            return
        self.tpdo2_received += 1
        for callback in self._feedback_listeners:
            try:
                callback(self)
            except Exception:
                log.exception("%s: feedback listener %r failed", self.name, callback)

    @property
    def has_feedback(self) -> bool:
        return self.tpdo2_received > 0

    # -- faults --------------------------------------------------------------------------
    def _set_fault(self, reason: str, *, from_drive: bool = False) -> None:
        """Latch a fault. ``from_drive``: the drive itself says so (statusword/EMCY), which a
        running enable/fault-reset walk is there to clear, so it is not failed by it."""
        if self.fault is None:
            self.fault = reason
            log.warning("%s: fault: %s", self.name, reason)
            for callback in list(self._fault_listeners):
                try:
                    callback(self, reason)
                except Exception:
                    log.exception("%s: fault listener %r failed", self.name, callback)
        self._fail_all(DeviceFault(f"{self.name}: {reason}"), including_walk=not from_drive)

    def _fail_all(self, exc: Exception, *, including_walk: bool) -> None:
        for waiter in self._waiters:
            if not waiter.future.done():
                waiter.future.set_exception(exc)
        self._waiters = []
        if including_walk and self._walk is not None:
            if not self._walk.future.done():
                self._walk.future.set_exception(exc)
            self._walk = None

    def _on_emcy(self, emcy: Emcy) -> None:
        if emcy.code != EmcyCode.NO_ERROR:
            self._set_fault(describe_emcy(emcy), from_drive=True)

    def _on_heartbeat_lost(self) -> None:
        self._set_fault(f"heartbeat lost: nothing from node {self.node_id} for "
                        f"{self.heartbeat_timeout_s:g} s")

    def _on_boot_up(self) -> None:
        # The node restarted in SWITCH_ON_DISABLED: what its TPDO1s said before is history.
        # Left in place, a walk would start from it (enable() "succeeding" at once on the
        # OPERATION_ENABLED of before the reboot); cleared, a walk waits for fresh feedback.
        self.statusword = self.power_state = self.mode_display = None
        self._controlword = None
        if self.configured:
            self.configured = False
            self._set_fault(f"node {self.node_id} rebooted (boot-up heartbeat) and lost its "
                            f"configuration: configure() it again")

    # -- commands ------------------------------------------------------------------------
    def _send(self, arbitration_id: int, data: bytes) -> bool:
        return self._pump.send(can.Message(arbitration_id=arbitration_id, data=data,
                                           is_extended_id=False), node=self.name)

    def send_rpdo1(self, controlword: int) -> bool:
        """Controlword, mode and target velocity as last set.

        Returns the pump's answer: False means backlogged (it goes out later, in order) or
        failed. Either way the word is remembered as sent: a backlogged word does reach
        the drive, and for the fault-reset edge a wrong guess only costs one more attempt.
        """
        self._controlword = controlword
        return self._send(self._rpdo1_id, encode_rpdo1(controlword, int(self.mode),
                                                       self.target_velocity_raw))

    def send_rpdo2(self) -> bool:
        """Target position and target torque as last set."""
        return self._send(self._rpdo2_id, encode_rpdo2(self.target_position_raw,
                                                       self.target_torque_raw))

    def require_enabled(self, modes: Iterable[Mode], what: str) -> None:
        """NotReady unless OPERATION_ENABLED, unfaulted, in one of ``modes``."""
        if self.fault is not None:
            raise NotReady(f"{self.name}: cannot {what}: drive faulted ({self.fault}); "
                           f"enable() it again first")
        if self.power_state != PowerState.OPERATION_ENABLED:
            state = "unknown (no TPDO1 yet)" if self.power_state is None else self.power_state.name
            raise NotReady(f"{self.name}: cannot {what}: power state is {state}, not "
                           f"OPERATION_ENABLED: enable() it first")
        modes = tuple(modes)
        if self.mode not in modes:
            raise NotReady(f"{self.name}: cannot {what} in mode {self.mode.name}: needs "
                           f"{' or '.join(m.name for m in modes)}")

    # -- power state walks ---------------------------------------------------------------
    def _advance_walk(self, state: PowerState) -> None:
        walk = self._walk
        if walk.done():
            self._walk = None
            if not walk.future.done():
                walk.future.set_result(state)
            return
        word = power_state.next_controlword(state, walk.target, self._controlword)
        self.send_rpdo1(word)

    async def _run_walk(self, target: PowerState, done: Callable[[], bool], purpose: str,
                        timeout_s: float) -> PowerState:
        if self._walk is not None and not self._walk.future.done():
            self._walk.future.set_exception(
                DeviceFault(f"{self.name}: {self._walk.purpose} superseded by {purpose}"))
        fut = asyncio.get_running_loop().create_future()
        walk = _Walk(target, done, purpose, fut, self.tpdo1_received)
        self._walk = walk
        if self.power_state is not None:
            self._advance_walk(self.power_state)  # start now from the last known state
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except asyncio.TimeoutError:
            raise DeviceTimeout(self._stuck_message(purpose, timeout_s, walk.start_count)) from None
        finally:
            if self._walk is walk:
                self._walk = None

    def _stuck_message(self, purpose: str, timeout_s: float, start_count: int) -> str:
        if self.tpdo1_received == start_count:
            return (f"{self.name}: {purpose} timed out after {timeout_s:g} s: no TPDO1 from node "
                    f"{self.node_id} since it started (node not OPERATIONAL, or no SYNC being sent?)"
                    + ("" if self.power_state is None else
                       f"; last known state {self.power_state.name}"))
        mode = "" if self.mode_display is None else f", mode display {self.mode_display}"
        return (f"{self.name}: {purpose} timed out after {timeout_s:g} s: stuck in "
                f"{self.power_state.name} (statusword 0x{self.statusword:04X}{mode})")

    def _check_ready_to_enable(self, mode: Mode) -> None:
        if not self.configured:
            raise NotReady(f"{self.name}: configure() the drive before enabling it")
        if mode not in self.DRIVER_MODES:
            raise ValueError(f"{self.name}: {type(self).__name__} cannot command mode "
                             f"{mode.name}; it drives {sorted(m.name for m in self.DRIVER_MODES)}")
        if mode not in self.supported_modes:
            raise ValueError(f"{self.name}: node {self.node_id} does not support mode {mode.name} "
                             f"(0x6502 lists {sorted(m.name for m in self.supported_modes)})")
        if self.heartbeat.timeouts and not self.heartbeat.alive:
            raise DeviceFault(f"{self.name}: cannot enable, heartbeat lost ({self.fault})")
        hb = self.heartbeat.state
        if hb is not None and hb != NmtState.OPERATIONAL:
            raise NotReady(f"{self.name}: node {self.node_id} is NMT {hb.name}; PDOs flow only in "
                           f"OPERATIONAL: send NMT start first")

    async def enable(self, mode: Mode | int, *, timeout_s: float | None = None) -> None:
        """Walk to OPERATION_ENABLED in ``mode`` (resetting a FAULT on the way); returns when
        the drive reports OPERATION_ENABLED and displays the mode. Targets are zeroed first
        (velocity and torque 0, position target = actual position)."""
        mode = Mode(mode)
        self._check_ready_to_enable(mode)
        self.mode = mode  # carried in every RPDO1: this is how 0x6060 is set
        self.target_velocity_raw = 0
        self.target_torque_raw = 0
        self.target_position_raw = self.position_raw
        self.send_rpdo2()

        def done() -> bool:
            return (self.power_state == PowerState.OPERATION_ENABLED
                    and self.mode_display == int(mode))

        await self._run_walk(PowerState.OPERATION_ENABLED, done, f"enable in {mode.name}",
                             self.state_timeout_s if timeout_s is None else timeout_s)
        self._controlword = int(Command.ENABLE_OPERATION)
        if self.fault is not None:
            log.info("%s: fault cleared by enable: %s", self.name, self.fault)
        self.fault = None

    async def disable(self, *, timeout_s: float | None = None) -> None:
        """Disable voltage: walk to SWITCH_ON_DISABLED (a FAULT drive counts as disabled: its
        power stage is off and it is not reset here)."""
        self.target_velocity_raw = 0
        self.target_torque_raw = 0
        await self._run_walk(
            PowerState.SWITCH_ON_DISABLED,
            lambda: self.power_state in (PowerState.SWITCH_ON_DISABLED, PowerState.FAULT),
            "disable", self.state_timeout_s if timeout_s is None else timeout_s)

    def quick_stop(self) -> bool:
        """Send quick stop now (the drive ramps down on its quick-stop deceleration); the walk
        keeps the word going until the drive reports QUICK_STOP_ACTIVE or SWITCH_ON_DISABLED.
        Returns False if the frame could not be queued."""
        self.target_velocity_raw = 0
        self.target_torque_raw = 0
        if self._walk is not None and not self._walk.future.done():
            self._walk.future.set_exception(DeviceFault(f"{self.name}: quick stop requested"))
        fut = asyncio.get_running_loop().create_future()
        fut.add_done_callback(lambda f: f.cancelled() or f.exception())  # nobody awaits it
        self._walk = _Walk(PowerState.QUICK_STOP_ACTIVE,
                           lambda: power_state.reached(self.power_state, PowerState.QUICK_STOP_ACTIVE),
                           "quick stop", fut, self.tpdo1_received)
        return self.send_rpdo1(int(Command.QUICK_STOP))

    async def fault_reset(self, *, timeout_s: float | None = None) -> None:
        """Reset the drive (rising edge of controlword bit 7) to SWITCH_ON_DISABLED and clear
        the latched fault. Also used to acknowledge an EMCY or a heartbeat loss."""
        if self.heartbeat.timeouts and not self.heartbeat.alive:
            raise DeviceFault(f"{self.name}: cannot reset, heartbeat still lost ({self.fault})")
        await self._run_walk(PowerState.SWITCH_ON_DISABLED,
                             lambda: self.power_state == PowerState.SWITCH_ON_DISABLED,
                             "fault reset", self.state_timeout_s if timeout_s is None else timeout_s)
        self.fault = None

    # -- statusword conditions -------------------------------------------------------------
    def _check_waiters(self) -> None:
        keep = []
        for waiter in self._waiters:
            if waiter.future.done():
                continue
            try:
                met = waiter.check()
            except Exception as exc:
                waiter.future.set_exception(exc)
                continue
            if met:
                waiter.future.set_result(None)
            else:
                keep.append(waiter)
        self._waiters = keep

    async def wait_status(self, check: Callable[[], bool], what: str, timeout_s: float, *,
                          check_now: bool = False) -> None:
        """Wait until ``check()`` is true on a received TPDO1 (it may raise to fail the wait);
        ``check_now`` also accepts the feedback already received. A fault latched meanwhile
        fails the wait with DeviceFault."""
        if self.fault is not None:
            raise DeviceFault(f"{self.name}: {self.fault}")
        if check_now and self.statusword is not None and check():
            return
        fut = asyncio.get_running_loop().create_future()
        waiter = _StatusWaiter(check, fut)
        self._waiters.append(waiter)
        start = self.tpdo1_received
        try:
            await asyncio.wait_for(fut, timeout_s)
        except asyncio.TimeoutError:
            raise DeviceTimeout(self._stuck_message(what, timeout_s, start)) from None
        finally:
            if waiter in self._waiters:
                self._waiters.remove(waiter)
