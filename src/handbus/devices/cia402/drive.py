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

Where things are: the bring-up over SDO (``configure``, the host watch, the PDO mapping
check, Identity) is in drive_bringup.py, the power state walks (``enable``, ``disable``,
``quick_stop``, ``fault_reset``, ``wait_status``) in drive_walks.py; the listeners, the
feedback, faults and the PDO commands here.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, Iterable

import can

from handbus.devices.cia402.units import DriveScaling
from handbus.devices.network.emcy import EmcyConsumer, describe_emcy
from handbus.devices.network.errors import DeviceFault, NotReady
from handbus.devices.network.heartbeat import HeartbeatConsumer
from handbus.devices.network.sdo_client import SdoClient
from handbus.errors import ProtocolError
from handbus.protocol.cia402 import Mode, PowerState, decode_state
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.eds import ObjectDictionary, load_eds, packaged_eds
from handbus.protocol.emcy import Emcy, EmcyCode
from handbus.protocol.pdo import decode_tpdo1, decode_tpdo2, encode_rpdo1, encode_rpdo2
# The bring-up over SDO and the power state walks are their own modules, mixed into
# Cia402Drive; the names callers import from here stay importable.
from handbus.devices.cia402.drive_bringup import CIA402_PROFILE, MAPPING_OBJECT, Identity, _DriveBringUp  # noqa: F401
from handbus.devices.cia402.drive_walks import _DriveWalks, _StatusWaiter, _Walk  # noqa: F401

log = logging.getLogger(__name__)

FaultListener = Callable[["Cia402Drive", str], None]
FeedbackListener = Callable[["Cia402Drive"], None]

class Cia402Drive(_DriveBringUp, _DriveWalks):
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
        master_node_id: int | None = None,
        consumer_heartbeat_s: float = 0.0,
    ):
        self.name = name
        self.node_id = node_id
        self.limits = limits
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.watchdog_s = watchdog_s
        self.state_timeout_s = state_timeout_s
        #: The host's heartbeat the drive watches (0x1016:1): the master's node id and the
        #: drive's consumer time (s); None / 0: the drive does not watch the host.
        self.master_node_id = master_node_id
        self.consumer_heartbeat_s = consumer_heartbeat_s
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
