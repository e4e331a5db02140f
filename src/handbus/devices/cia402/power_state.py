"""Master side of the CiA 402 power state machine (CiA 402-2 section 8.3, figure 11).

A pure table: from the state the statusword reports and the state we want, which
controlword to send next. The driver calls it once per statusword it receives, so a walk
advances one transition per feedback frame (one per SYNC in lock-step). Only the
device-control bits (0-3, 7) come from here; the driver adds the mode-specific bits.

Paths (transition numbers of CiA 402-2 figure 11):

- to OPERATION_ENABLED: SWITCH_ON_DISABLED -2-> READY_TO_SWITCH_ON -3-> SWITCHED_ON
  -4-> OPERATION_ENABLED. From QUICK_STOP_ACTIVE we go back through SWITCH_ON_DISABLED (12)
  rather than transition 16: 16 exists only for some quick-stop option codes, and
  re-enabling after an explicit quick stop should take the full, checked walk.
- to SWITCH_ON_DISABLED: disable voltage (7, 9, 10, 12) from any powered state.
- to QUICK_STOP_ACTIVE: quick stop (11) from OPERATION_ENABLED; from READY_TO_SWITCH_ON and
  SWITCHED_ON the same word leads to SWITCH_ON_DISABLED (7, 10), which is as stopped.
- out of FAULT: fault reset (15) is the RISING EDGE of bit 7. The drive may have seen
  bit 7 set last (our previous reset, or a word from before we started), so we first send
  a word with bit 7 clear and only then the word with bit 7 set; while the drive stays in
  FAULT the two alternate, each pair being one fresh reset attempt.
- NOT_READY_TO_SWITCH_ON and FAULT_REACTION_ACTIVE leave on their own (transitions 1, 14):
  we send disable voltage, which requests nothing and keeps bit 7 clear for the coming edge.
"""

from __future__ import annotations

from handbus.protocol.cia402 import Command, ControlBit, PowerState

S = PowerState
FAULT_RESET_BIT = 1 << ControlBit.FAULT_RESET

#: The states a walk can be asked to reach.
TARGETS = (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
           S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)

#: Word that keeps a drive in a state once it is there.
HOLD: dict[PowerState, Command] = {
    S.SWITCH_ON_DISABLED: Command.DISABLE_VOLTAGE,
    S.READY_TO_SWITCH_ON: Command.SHUTDOWN,
    S.SWITCHED_ON: Command.SWITCH_ON,
    S.OPERATION_ENABLED: Command.ENABLE_OPERATION,
    S.QUICK_STOP_ACTIVE: Command.QUICK_STOP,
}

# (current state, target) -> command, for the non-fault states. Missing pairs are holds.
_UP = {  # towards OPERATION_ENABLED, one rung at a time
    S.SWITCH_ON_DISABLED: Command.SHUTDOWN,
    S.READY_TO_SWITCH_ON: Command.SWITCH_ON,
    S.SWITCHED_ON: Command.ENABLE_OPERATION,
}
_RANK = {S.SWITCH_ON_DISABLED: 0, S.READY_TO_SWITCH_ON: 1, S.SWITCHED_ON: 2, S.OPERATION_ENABLED: 3}
_DOWN_ONE = {  # one rung down, towards SWITCH_ON_DISABLED
    S.OPERATION_ENABLED: Command.DISABLE_OPERATION,   # 5 -> SWITCHED_ON
    S.SWITCHED_ON: Command.SHUTDOWN,                  # 6 -> READY_TO_SWITCH_ON
    S.READY_TO_SWITCH_ON: Command.DISABLE_VOLTAGE,    # 7 -> SWITCH_ON_DISABLED
}


def next_controlword(state: PowerState, target: PowerState, last_controlword: int | None) -> int:
    """The controlword (bits 0-3 and 7) to send now, in ``state``, to move towards ``target``.

    ``last_controlword`` is the last word we sent (None if we do not know what the drive saw
    last); it matters only for the fault-reset edge. When ``state == target`` the result is
    the word that holds the state.
    """
    state, target = PowerState(state), PowerState(target)
    if target not in TARGETS:
        raise ValueError(f"{target.name} is not a state a master can ask for")
    if state == S.FAULT:
        if last_controlword is None or last_controlword & FAULT_RESET_BIT:
            return int(Command.DISABLE_VOLTAGE)   # bit 7 low first: the edge needs a low
        return int(Command.FAULT_RESET)           # rising edge
    if state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE):
        return int(Command.DISABLE_VOLTAGE)       # automatic transition pending
    if state == target:
        return int(HOLD[target])
    if target == S.QUICK_STOP_ACTIVE:
        return int(Command.QUICK_STOP)
    if state == S.QUICK_STOP_ACTIVE:
        return int(Command.DISABLE_VOLTAGE)       # 12: back to SWITCH_ON_DISABLED first
    if target == S.SWITCH_ON_DISABLED:
        return int(Command.DISABLE_VOLTAGE)
    if _RANK[state] < _RANK[target]:
        return int(_UP[state])
    return int(_DOWN_ONE[state])


def reached(state: PowerState, target: PowerState) -> bool:
    """True when a walk to ``target`` is over. A quick stop also ends in SWITCH_ON_DISABLED
    (quick-stop option codes 0-3 finish there, and from READY/SWITCHED_ON it goes there)."""
    if target == S.QUICK_STOP_ACTIVE:
        return state in (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED)
    return state == target
