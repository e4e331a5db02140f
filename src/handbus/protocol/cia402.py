"""CiA 402 drive profile as data: power states, controlword commands, statusword bits, modes.

Shared by the master-side driver (devices) and the slave-side firmware (firmware_sim); the
state machines themselves live on their own sides. Tables follow CiA 402-2 section 8 (the
same tables canopen's p402 profile keeps).
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    NONE = 0
    PROFILE_POSITION = 1
    PROFILE_VELOCITY = 3
    HOMING = 6
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


#: Bit of each mode in 0x6502 "supported drive modes".
SUPPORTED_MODE_BIT = {
    Mode.PROFILE_POSITION: 0,
    Mode.PROFILE_VELOCITY: 2,
    Mode.HOMING: 5,
    Mode.CYCLIC_SYNC_POSITION: 7,
    Mode.CYCLIC_SYNC_VELOCITY: 8,
    Mode.CYCLIC_SYNC_TORQUE: 9,
}


def supported_modes_mask(modes) -> int:
    mask = 0
    for m in modes:
        mask |= 1 << SUPPORTED_MODE_BIT[Mode(m)]
    return mask


def modes_from_mask(mask: int) -> set[Mode]:
    return {m for m, bit in SUPPORTED_MODE_BIT.items() if mask >> bit & 1}


class PowerState(IntEnum):
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


#: (mask, value) of the statusword for each state, checked in this order.
STATUSWORD_STATES: tuple[tuple[int, int, PowerState], ...] = (
    (0x4F, 0x00, PowerState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, PowerState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, PowerState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, PowerState.SWITCHED_ON),
    (0x6F, 0x27, PowerState.OPERATION_ENABLED),
    (0x6F, 0x07, PowerState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, PowerState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, PowerState.FAULT),
)

#: The statusword bits 0-6 a drive reports in each state (bit 4 voltage enabled is set
#: whenever the power stage has voltage, i.e. from READY_TO_SWITCH_ON on).
STATE_STATUSWORD: dict[PowerState, int] = {
    PowerState.NOT_READY_TO_SWITCH_ON: 0x00,
    PowerState.SWITCH_ON_DISABLED: 0x40,
    PowerState.READY_TO_SWITCH_ON: 0x31,
    PowerState.SWITCHED_ON: 0x33,
    PowerState.OPERATION_ENABLED: 0x37,
    PowerState.QUICK_STOP_ACTIVE: 0x17,
    PowerState.FAULT_REACTION_ACTIVE: 0x1F,
    PowerState.FAULT: 0x18,
}


def decode_state(statusword: int) -> PowerState:
    for mask, value, state in STATUSWORD_STATES:
        if statusword & mask == value:
            return state
    # Patterns no row matches (e.g. 0x0001) are not a valid state: report "not ready".
    return PowerState.NOT_READY_TO_SWITCH_ON


class Command(IntEnum):
    """Controlword values of the device-control commands (bits 0-3 and 7)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class ControlBit(IntEnum):
    SWITCH_ON = 0
    ENABLE_VOLTAGE = 1
    QUICK_STOP = 2        # active low: 0 requests a quick stop
    ENABLE_OPERATION = 3
    NEW_SET_POINT = 4     # profile position; "homing operation start" in homing mode
    CHANGE_SET_IMMEDIATELY = 5
    ABS_REL = 6
    FAULT_RESET = 7
    HALT = 8


class StatusBit(IntEnum):
    READY_TO_SWITCH_ON = 0
    SWITCHED_ON = 1
    OPERATION_ENABLED = 2
    FAULT = 3
    VOLTAGE_ENABLED = 4
    QUICK_STOP = 5        # active low: 0 while a quick stop is active
    SWITCH_ON_DISABLED = 6
    WARNING = 7
    REMOTE = 9
    TARGET_REACHED = 10
    INTERNAL_LIMIT = 11
    OP_SPECIFIC_12 = 12   # pp: set-point acknowledge; hm: homing attained; csv/cst: following command
    OP_SPECIFIC_13 = 13   # pp: following error; hm: homing error


MODE_SPECIFIC_CONTROL_MASK = 0x0170  # bits 4, 5, 6, 8


def decode_command(controlword: int, state: PowerState) -> str | None:
    """Name the transition a controlword asks for from ``state`` (CiA 402-2 table 28).

    Returns ``shutdown``, ``switch_on``, ``enable_operation``, ``disable_operation``,
    ``disable_voltage``, ``quick_stop`` or None (no state change requested). Fault reset
    is edge-triggered and handled by the caller, which keeps the previous controlword.
    """
    if controlword & 0x80:
        return None  # every device-control command has bit 7 clear; bit 7 is the fault reset
    cw = controlword & 0x8F
    if cw & 0x02 == 0:
        return "disable_voltage"
    if cw & 0x06 == 0x02:
        return "quick_stop"
    if cw & 0x87 == 0x06:
        return "shutdown"
    if cw & 0x8F == 0x07:
        return "disable_operation" if state == PowerState.OPERATION_ENABLED else "switch_on"
    if cw & 0x8F == 0x0F:
        return "enable_operation"
    return None
