"""Base of every emulated node: NMT slave, heartbeat producer, frame routing hooks.

A node is single-threaded: the runner (handbus.firmware_sim.runner) calls every hook from its one
simulation thread, so node code needs no locks. Frames leave through ``self.transmit``,
which the runner wires to the bus (through the fault injector).

Hook order the runner guarantees:
- ``on_frame(msg, wall_time)`` for every frame whose id is in ``rx_ids()`` (NMT 0x000 and
  SYNC 0x080 are delivered to every node that lists them);
- ``pre_step(world, dt)`` before every physics substep (servo loops);
- ``on_sim_step(sim_time)`` after every physics substep (sample clocks in simulated time);
- ``on_sync(counter, sim_time)`` in lock-step after the world advanced one period, in the
  order tactile arrays, F/T boards, drives (docs/protocol.md "Clocks"); in free-running
  when the SYNC frame arrives;
- ``on_wall_tick(wall_time)`` about every millisecond of wall time: heartbeats and
  watchdogs are communication timers and run on wall time in both clocks, as the
  comms stack of a real node runs on its own timer whatever the physics does.
"""

from __future__ import annotations

import logging
from typing import Callable, Iterable

import can

from handbus.errors import ProtocolError
from handbus.protocol.cob_id import NMT_ID, Function, cob_id
from handbus.protocol.nmt import NmtCommand, NmtState, decode_nmt, encode_heartbeat

Transmit = Callable[[int, bytes], None]
log = logging.getLogger(__name__)


class EmulatedNode:
    """NMT slave + heartbeat producer. Subclasses add their protocol."""

    #: Order in which the runner answers a SYNC (lower first): tactile 0, F/T 1, drives 2.
    sync_order = 2

    def __init__(self, name: str, node_id: int, *, heartbeat_ms: int = 100):
        self.name = name
        self.node_id = node_id
        self.heartbeat_ms = heartbeat_ms
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self.transmit: Transmit = lambda arbitration_id, data: None
        self.world = None
        self.powered = True
        self.malformed_frames = 0
        self._next_heartbeat = 0.0
        self._heartbeat_id = cob_id(Function.HEARTBEAT, node_id)
        self._booted = False

    # -- wiring -------------------------------------------------------------------------
    def attach(self, transmit: Transmit, world=None) -> None:
        self.transmit = transmit
        self.world = world

    def rx_ids(self) -> Iterable[int]:
        """Identifiers this node listens to. Subclasses extend: ``[*super().rx_ids(), ...]``."""
        return (NMT_ID,)

    # -- hooks (override; call super for NMT/heartbeat behaviour) -----------------------
    def on_frame(self, msg: can.Message, wall_time: float) -> None:
        # An error frame (python-can gives it id 0) or a 29-bit id 0 is not an NMT command.
        if msg.is_error_frame or msg.is_extended_id:
            return
        if msg.arbitration_id == NMT_ID:
            self._on_nmt(bytes(msg.data))

    def pre_step(self, world, dt: float) -> None:
        pass

    def on_sim_step(self, sim_time: float) -> None:
        pass

    def on_sync(self, counter: int | None, sim_time: float) -> None:
        pass

    def on_wall_tick(self, wall_time: float) -> None:
        if not self.powered:
            return
        if not self._booted:
            self.boot(wall_time)
        if self.heartbeat_ms and wall_time >= self._next_heartbeat:
            self._next_heartbeat = wall_time + self.heartbeat_ms / 1000.0
            self.transmit(self._heartbeat_id, encode_heartbeat(self.nmt_state))

    # -- NMT ----------------------------------------------------------------------------
    def boot(self, wall_time: float = 0.0) -> None:
        """Power-on / reset: boot-up heartbeat, then pre-operational (CiA 301 7.3.2)."""
        self._booted = True
        self.reset_application()
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self.transmit(self._heartbeat_id, encode_heartbeat(NmtState.BOOT_UP))
        self._next_heartbeat = wall_time + self.heartbeat_ms / 1000.0

    def reboot(self) -> None:
        """Fault injection: the node resets as after a power cycle, at the next wall tick."""
        self._booted = False

    def power(self, on: bool) -> None:
        """Fault injection: a powered-off node sends nothing and ignores the bus."""
        self.powered = on
        if not on:
            self._booted = False
            self.nmt_state = NmtState.PRE_OPERATIONAL

    def reset_application(self) -> None:
        """Return the application (object dictionary, state machines) to power-on values."""

    def on_nmt_state_change(self, old: NmtState, new: NmtState) -> None:
        """Subclasses react, e.g. a drive quick-stops when leaving OPERATIONAL."""

    def _on_nmt(self, data: bytes) -> None:
        if not self.alive:
            return
        try:
            command, target = decode_nmt(data)
        except ProtocolError as exc:
            self.malformed_frames += 1
            log.debug("%s: ignoring malformed NMT frame: %s", self.name, exc)
            return
        if target not in (0, self.node_id):
            return
        if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.boot(self._next_heartbeat - self.heartbeat_ms / 1000.0)
            return
        new = {
            NmtCommand.START: NmtState.OPERATIONAL,
            NmtCommand.STOP: NmtState.STOPPED,
            NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL,
        }[command]
        old, self.nmt_state = self.nmt_state, new
        if old != new:
            self.on_nmt_state_change(old, new)

    @property
    def alive(self) -> bool:
        """Powered and booted: only then does the node listen and talk."""
        return self.powered and self._booted

    @property
    def operational(self) -> bool:
        return self.powered and self.nmt_state == NmtState.OPERATIONAL
