"""Slave side of the CiA 402 power state machine (CiA 402-2 section 8.1.3, figure 17).

The controlword commands and the statusword patterns come from handbus.protocol.cia402
(the tables the master side decodes with), so both sides of the wire agree by construction.

Transitions (number: from -> to, cause):
  0, 1  start -> NOT_READY -> SWITCH_ON_DISABLED   automatic at power-on / reset
  2     SWITCH_ON_DISABLED -> READY_TO_SWITCH_ON   shutdown
  3     READY_TO_SWITCH_ON -> SWITCHED_ON          switch on (enable operation does 3 + 4)
  4     SWITCHED_ON -> OPERATION_ENABLED           enable operation
  5     OPERATION_ENABLED -> SWITCHED_ON           disable operation
  6     SWITCHED_ON -> READY_TO_SWITCH_ON          shutdown
  7     READY_TO_SWITCH_ON -> SWITCH_ON_DISABLED   disable voltage / quick stop
  8     OPERATION_ENABLED -> READY_TO_SWITCH_ON    shutdown
  9     OPERATION_ENABLED -> SWITCH_ON_DISABLED    disable voltage
  10    SWITCHED_ON -> SWITCH_ON_DISABLED          disable voltage / quick stop
  11    OPERATION_ENABLED -> QUICK_STOP_ACTIVE     quick stop (controlword or internal)
  12    QUICK_STOP_ACTIVE -> SWITCH_ON_DISABLED    disable voltage, or the stop is complete
                                                   with 0x605A option 0, 1, 2
  13    any -> FAULT_REACTION_ACTIVE               a fault occurred
  14    FAULT_REACTION_ACTIVE -> FAULT             the fault reaction is complete
  15    FAULT -> SWITCH_ON_DISABLED                fault reset: RISING edge of bit 7 only
  16    QUICK_STOP_ACTIVE -> OPERATION_ENABLED     enable operation, 0x605A option 5 or 6

Quick stop option codes 0x605A supported: 0 stop without ramp (coast, straight to switch on
disabled), 1/5 ramp on the profile deceleration 0x6084, 2/6 ramp on the quick-stop
deceleration 0x6085; 1 and 2 then switch on disabled, 5 and 6 stay in quick stop active.
Codes 3, 4, 7, 8 (current / voltage limit stops) are refused by the drive (0x06090030).

A request the present state does not allow (enable operation from switch on disabled...)
changes nothing and is counted in ``ignored_requests``, once per new (controlword, state)
pair: RPDOs repeat the controlword every cycle, repetitions are not new requests.
"""

from __future__ import annotations

from typing import Callable

from handbus.protocol.cia402 import STATE_STATUSWORD, PowerState, StatusBit, decode_command

S = PowerState

SUPPORTED_QUICK_STOP_OPTIONS = (0, 1, 2, 5, 6)
STAY_IN_QUICK_STOP = (5, 6)

#: (state, command) -> ((next state, transition number), ...), applied in order.
TRANSITIONS: dict[tuple[PowerState, str], tuple[tuple[PowerState, int], ...]] = {
    (S.SWITCH_ON_DISABLED, "shutdown"): ((S.READY_TO_SWITCH_ON, 2),),
    (S.READY_TO_SWITCH_ON, "switch_on"): ((S.SWITCHED_ON, 3),),
    (S.READY_TO_SWITCH_ON, "enable_operation"): ((S.SWITCHED_ON, 3), (S.OPERATION_ENABLED, 4)),
    (S.READY_TO_SWITCH_ON, "disable_voltage"): ((S.SWITCH_ON_DISABLED, 7),),
    (S.READY_TO_SWITCH_ON, "quick_stop"): ((S.SWITCH_ON_DISABLED, 7),),
    (S.SWITCHED_ON, "enable_operation"): ((S.OPERATION_ENABLED, 4),),
    (S.SWITCHED_ON, "shutdown"): ((S.READY_TO_SWITCH_ON, 6),),
    (S.SWITCHED_ON, "disable_voltage"): ((S.SWITCH_ON_DISABLED, 10),),
    (S.SWITCHED_ON, "quick_stop"): ((S.SWITCH_ON_DISABLED, 10),),
    (S.OPERATION_ENABLED, "disable_operation"): ((S.SWITCHED_ON, 5),),
    (S.OPERATION_ENABLED, "shutdown"): ((S.READY_TO_SWITCH_ON, 8),),
    (S.OPERATION_ENABLED, "disable_voltage"): ((S.SWITCH_ON_DISABLED, 9),),
    (S.OPERATION_ENABLED, "quick_stop"): ((S.QUICK_STOP_ACTIVE, 11),),
    (S.QUICK_STOP_ACTIVE, "disable_voltage"): ((S.SWITCH_ON_DISABLED, 12),),
}

#: Commands that ask for nothing new in a state (held commands), never counted as ignored.
STEADY: dict[PowerState, frozenset[str]] = {
    S.SWITCH_ON_DISABLED: frozenset({"disable_voltage", "quick_stop"}),
    S.READY_TO_SWITCH_ON: frozenset({"shutdown"}),
    S.SWITCHED_ON: frozenset({"switch_on"}),
    S.OPERATION_ENABLED: frozenset({"enable_operation"}),
    S.QUICK_STOP_ACTIVE: frozenset({"quick_stop"}),
    S.FAULT_REACTION_ACTIVE: frozenset({"disable_voltage", "quick_stop"}),
    S.FAULT: frozenset({"disable_voltage", "quick_stop"}),
}

Listener = Callable[[PowerState, PowerState, int], None]


class PowerStateMachine:
    """State, controlword handling and statusword bits 0-6 of one drive."""

    def __init__(self, quick_stop_option: Callable[[], int], on_transition: Listener | None = None):
        self._quick_stop_option = quick_stop_option
        self._listeners: list[Listener] = [on_transition] if on_transition else []
        self.reset()

    def add_listener(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def reset(self) -> None:
        """Power-on: transitions 0 and 1 run at once (the self-test always passes)."""
        self.state = S.SWITCH_ON_DISABLED
        self.last_transition: int | None = 1
        self.ignored_requests = 0
        self._previous_controlword = 0
        self._last_evaluated: tuple[int, PowerState] | None = None

    # -- commands ----------------------------------------------------------------------
    def apply_controlword(self, controlword: int) -> None:
        previous, self._previous_controlword = self._previous_controlword, controlword
        if controlword & 0x80 and not previous & 0x80:  # rising edge of fault reset
            if self.state == S.FAULT:
                self._go(S.SWITCH_ON_DISABLED, 15)
                self._last_evaluated = (controlword, self.state)
                return
        command = decode_command(controlword, self.state)
        if command is None:
            return
        steps = self._steps(command)
        if steps:
            for state, number in steps:
                self._go(state, number)
        elif command not in STEADY.get(self.state, ()):
            if self._last_evaluated != (controlword, self.state):
                self.ignored_requests += 1
        self._last_evaluated = (controlword, self.state)

    def _steps(self, command: str) -> tuple[tuple[PowerState, int], ...]:
        if self.state == S.QUICK_STOP_ACTIVE and command == "enable_operation":
            return ((S.OPERATION_ENABLED, 16),) if self.stays_in_quick_stop else ()
        steps = TRANSITIONS.get((self.state, command), ())
        if steps and steps[-1][0] == S.QUICK_STOP_ACTIVE and self.quick_stop_option == 0:
            return steps + ((S.SWITCH_ON_DISABLED, 12),)  # option 0: no ramp, power off now
        return steps

    def quick_stop(self) -> bool:
        """Internal quick-stop request (watchdog, leaving NMT operational): transition 11."""
        if self.state != S.OPERATION_ENABLED:
            return False
        self._go(S.QUICK_STOP_ACTIVE, 11)
        if self.quick_stop_option == 0:
            self._go(S.SWITCH_ON_DISABLED, 12)
        return True

    def quick_stop_complete(self) -> None:
        """The motion layer finished the quick-stop ramp (the axis stands still)."""
        if self.state == S.QUICK_STOP_ACTIVE and not self.stays_in_quick_stop:
            self._go(S.SWITCH_ON_DISABLED, 12)

    def fault(self) -> None:
        """A fault occurred: transition 13 from any state except the fault states."""
        if self.state not in (S.FAULT_REACTION_ACTIVE, S.FAULT):
            self._go(S.FAULT_REACTION_ACTIVE, 13)

    def fault_reaction_complete(self) -> None:
        if self.state == S.FAULT_REACTION_ACTIVE:
            self._go(S.FAULT, 14)

    def _go(self, state: PowerState, number: int) -> None:
        old, self.state, self.last_transition = self.state, state, number
        for listener in self._listeners:
            listener(old, state, number)

    # -- queries -----------------------------------------------------------------------
    @property
    def quick_stop_option(self) -> int:
        return self._quick_stop_option()

    @property
    def stays_in_quick_stop(self) -> bool:
        return self.quick_stop_option in STAY_IN_QUICK_STOP

    @property
    def operation_enabled(self) -> bool:
        return self.state == S.OPERATION_ENABLED

    @property
    def previous_controlword(self) -> int:
        return self._previous_controlword

    def statusword(self, *, warning: bool = False, remote: bool = True,
                   target_reached: bool = False, internal_limit: bool = False,
                   op_specific_12: bool = False, op_specific_13: bool = False) -> int:
        word = STATE_STATUSWORD[self.state]
        for flag, bit in ((warning, StatusBit.WARNING), (remote, StatusBit.REMOTE),
                          (target_reached, StatusBit.TARGET_REACHED),
                          (internal_limit, StatusBit.INTERNAL_LIMIT),
                          (op_specific_12, StatusBit.OP_SPECIFIC_12),
                          (op_specific_13, StatusBit.OP_SPECIFIC_13)):
            if flag:
                word |= 1 << bit
        return word
