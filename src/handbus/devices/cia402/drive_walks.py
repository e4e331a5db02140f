"""A CiA 402 drive's power state walks and statusword waits (drive.py, "How a power state walk
progresses" in its docstring): enable, disable, quick stop and fault reset, each driven by the
TPDO1 feedback, and ``wait_status`` for any other statusword condition.

Cia402Drive takes these methods from ``_DriveWalks``; its TPDO1 handler advances the walk and
checks the waiters (``_advance_walk``, ``_check_waiters``) on every statusword.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Callable

from handbus.devices.cia402 import power_state
from handbus.devices.network.errors import DeviceFault, DeviceTimeout, NotReady
from handbus.protocol.cia402 import Command, Mode, PowerState
from handbus.protocol.nmt import NmtState

# the drive's logger, as before these methods had a module of their own
log = logging.getLogger("handbus.devices.cia402.drive")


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

class _DriveWalks:
    """Cia402Drive's power state walks (see the module docstring)."""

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
