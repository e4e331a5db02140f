"""The rig's state as the API shows it, and what each state allows.

    offline --rig up--> ready --arm--> armed --a controller or jog active--> running
    running --nothing active--> armed;  disarm: armed/running -> ready
    any device fault (ready, armed, running) -> fault;  estop (any state) -> estop
    reset: fault/estop -> ready (only once no device is faulted any more)

Motion commands (enable, grasp, release, jog) need armed or running: refused with
``not_armed`` otherwise. The machine only records and checks; the daemon does the stopping
(a fault or an e-stop quick-stops every axis before the state changes).
"""

from __future__ import annotations

import enum
import logging
import time
from typing import Callable

from handbus.daemon.hints import cli

log = logging.getLogger(__name__)


class RigState(str, enum.Enum):
    OFFLINE = "offline"
    READY = "ready"
    ARMED = "armed"
    RUNNING = "running"
    FAULT = "fault"
    ESTOP = "estop"


class StateError(Exception):
    """A command the state does not allow; ``code`` is the API error code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


StateListener = Callable[[RigState, RigState, str], None]


class StateMachine:
    def __init__(self) -> None:
        self.state = RigState.OFFLINE
        self.reason = "starting"
        self.since = time.time()
        self._listeners: list[StateListener] = []

    def add_listener(self, callback: StateListener) -> None:
        """``callback(old, new, reason)`` after every change."""
        self._listeners.append(callback)

    def _go(self, new: RigState, reason: str) -> None:
        old = self.state
        if old == new:
            return
        self.state, self.reason, self.since = new, reason, time.time()
        log.info("state %s -> %s (%s)", old.value, new.value, reason)
        for callback in list(self._listeners):
            try:
                callback(old, new, reason)
            except Exception:
                log.exception("state listener failed")

    # -- questions ---------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.state in (RigState.ARMED, RigState.RUNNING)

    def require_motion(self, command: str) -> None:
        """Motion is allowed only when armed (or running)."""
        if self.armed:
            return
        if self.state in (RigState.FAULT, RigState.ESTOP):
            raise StateError("not_armed", f"{command} refused: the rig is in {self.state.value} "
                             f"({self.reason}); first: {cli('reset')}, then {cli('arm')}")
        raise StateError("not_armed", f"{command} refused: the rig is {self.state.value}, not armed; "
                         f"first: {cli('arm')}")

    # -- transitions -------------------------------------------------------------------
    def rig_up(self) -> None:
        if self.state == RigState.OFFLINE:
            self._go(RigState.READY, "rig up")

    def arm(self) -> None:
        if self.state in (RigState.ARMED, RigState.RUNNING):
            return
        if self.state != RigState.READY:
            raise StateError("wrong_state", f"arm refused: the rig is in {self.state.value} "
                             f"({self.reason}); " + (f"first: {cli('reset')}" if self.state in
                                                      (RigState.FAULT, RigState.ESTOP) else "wait for ready"))
        self._go(RigState.ARMED, "armed")

    def disarm(self) -> None:
        if self.state in (RigState.ARMED, RigState.RUNNING):
            self._go(RigState.READY, "disarmed")

    def activity(self, active: bool, what: str = "") -> None:
        """A controller or a jog started (True) or nothing runs any more (False)."""
        if active and self.state == RigState.ARMED:
            self._go(RigState.RUNNING, what or "running")
        elif not active and self.state == RigState.RUNNING:
            self._go(RigState.ARMED, what or "idle")

    def fault(self, reason: str) -> None:
        """A device faulted: fault from any working state (an e-stop stays an e-stop)."""
        if self.state in (RigState.READY, RigState.ARMED, RigState.RUNNING, RigState.FAULT):
            if self.state == RigState.FAULT:
                return
            self._go(RigState.FAULT, reason)

    def estop(self, reason: str = "e-stop") -> None:
        self._go(RigState.ESTOP, reason)

    def reset(self, faulted_devices: list[str]) -> None:
        if self.state not in (RigState.FAULT, RigState.ESTOP):
            raise StateError("wrong_state", f"reset is for fault or estop; the rig is {self.state.value}")
        if faulted_devices:
            raise StateError("device_fault", "reset refused: still faulted: " + "; ".join(faulted_devices)
                             + " (clear the cause, e.g. a lost heartbeat, then reset again)")
        self._go(RigState.READY, "reset")

    def offline(self, reason: str) -> None:
        self._go(RigState.OFFLINE, reason)
