"""CiA 402 tables: statusword decoding, controlword commands, mode codes and the supported
modes mask, against canopen's p402 profile tables and the shipped EDS defaults.
"""

from __future__ import annotations

import re

import pytest
from canopen.profiles.p402 import OperationMode, State402
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.protocol import cia402, definition_path
from handbus.protocol.cia402 import Command, Mode, PowerState
from handbus.protocol.eds import packaged_eds

PROPERTY = settings(max_examples=500, deadline=None)

#: canopen's state names -> ours
STATE_NAMES = {
    "NOT READY TO SWITCH ON": PowerState.NOT_READY_TO_SWITCH_ON,
    "SWITCH ON DISABLED": PowerState.SWITCH_ON_DISABLED,
    "READY TO SWITCH ON": PowerState.READY_TO_SWITCH_ON,
    "SWITCHED ON": PowerState.SWITCHED_ON,
    "OPERATION ENABLED": PowerState.OPERATION_ENABLED,
    "QUICK STOP ACTIVE": PowerState.QUICK_STOP_ACTIVE,
    "FAULT REACTION ACTIVE": PowerState.FAULT_REACTION_ACTIVE,
    "FAULT": PowerState.FAULT,
}


def test_statusword_table_is_canopens():
    ours = {state: (mask, value) for mask, value, state in cia402.STATUSWORD_STATES}
    theirs = {STATE_NAMES[name]: mv for name, mv in State402.SW_MASK.items()}
    assert ours == theirs
    assert set(ours) == set(PowerState)


def test_decode_state_agrees_with_the_mask_table_for_every_statusword():
    for statusword in range(1 << 16):
        matches = [s for mask, value, s in cia402.STATUSWORD_STATES if statusword & mask == value]
        assert len(matches) <= 1, f"statusword 0x{statusword:04x} matches {matches}"
        # Patterns outside the table (e.g. 0x0001) fall back to "not ready", never raise.
        expected = matches[0] if matches else PowerState.NOT_READY_TO_SWITCH_ON
        assert cia402.decode_state(statusword) == expected, f"0x{statusword:04x}"


@pytest.mark.parametrize("state", list(PowerState))
def test_state_statusword_decodes_to_its_state(state):
    statusword = cia402.STATE_STATUSWORD[state]
    assert cia402.decode_state(statusword) == state
    # bit 4 voltage enabled from READY_TO_SWITCH_ON on (docs of the table)
    powered = state not in (PowerState.NOT_READY_TO_SWITCH_ON, PowerState.SWITCH_ON_DISABLED)
    assert bool(statusword >> cia402.StatusBit.VOLTAGE_ENABLED & 1) == powered


@PROPERTY
@given(state=st.sampled_from(list(PowerState)), high=st.integers(0, 0xFF), warning=st.booleans())
def test_state_survives_the_bits_above_the_state_pattern(state, high, warning):
    # bits 7 (warning) and 8-15 (remote, target reached, mode specific) never change the state
    statusword = cia402.STATE_STATUSWORD[state] | warning << 7 | high << 8
    assert cia402.decode_state(statusword) == state


def test_command_values_are_canopens():
    assert Command.DISABLE_VOLTAGE == State402.CW_DISABLE_VOLTAGE
    assert Command.QUICK_STOP == State402.CW_QUICK_STOP
    assert Command.SHUTDOWN == State402.CW_SHUTDOWN
    assert Command.SWITCH_ON == State402.CW_SWITCH_ON
    assert Command.ENABLE_OPERATION == State402.CW_OPERATION_ENABLED
    assert Command.FAULT_RESET == State402.CW_SWITCH_ON_DISABLED  # canopen's name for 0x80


ALL_BUT_ENABLED = [s for s in PowerState if s != PowerState.OPERATION_ENABLED]


@pytest.mark.parametrize(("controlword", "expected"), [
    (Command.SHUTDOWN, "shutdown"),
    (Command.SWITCH_ON, "switch_on"),
    (Command.ENABLE_OPERATION, "enable_operation"),
    (Command.DISABLE_VOLTAGE, "disable_voltage"),
    (Command.QUICK_STOP, "quick_stop"),
    # CiA 402-2 table: don't-care bits of each command set
    (0x000E, "shutdown"),        # shutdown: bit 3 is X
    (0x0001, "disable_voltage"),  # disable voltage: bits 0, 2, 3 are X
    (0x000D, "disable_voltage"),
    (0x0003, "quick_stop"),       # quick stop: bits 0 and 3 are X
    (0x000B, "quick_stop"),
    (0x0008, "disable_voltage"),
])
@pytest.mark.parametrize("state", ALL_BUT_ENABLED, ids=lambda s: s.name)
def test_standard_controlwords(controlword, expected, state):
    assert cia402.decode_command(controlword, state) == expected


def test_switch_on_from_operation_enabled_is_disable_operation():
    assert cia402.decode_command(Command.DISABLE_OPERATION, PowerState.OPERATION_ENABLED) == "disable_operation"
    assert cia402.decode_command(Command.ENABLE_OPERATION, PowerState.OPERATION_ENABLED) == "enable_operation"


@pytest.mark.parametrize("controlword", [0x0086, 0x0087, 0x008F])
def test_no_command_while_fault_reset_bit_is_held_with_power_commands(controlword):
    assert cia402.decode_command(controlword, PowerState.SWITCHED_ON) is None


@PROPERTY
@given(controlword=st.integers(0, 0xFFFF), state=st.sampled_from(list(PowerState)))
def test_only_bits_0_to_3_and_7_select_the_command(controlword, state):
    # halt, new set-point, change immediately, abs/rel and bits 9-15 are mode specific
    assert cia402.decode_command(controlword, state) == cia402.decode_command(controlword & 0x8F, state)
    assert cia402.decode_command(controlword, state) == cia402.decode_command(
        controlword | cia402.MODE_SPECIFIC_CONTROL_MASK, state)


# ---- modes ------------------------------------------------------------------------------

#: canopen's mode names -> ours
MODE_NAMES = {
    "NO MODE": Mode.NONE,
    "PROFILED POSITION": Mode.PROFILE_POSITION,
    "PROFILED VELOCITY": Mode.PROFILE_VELOCITY,
    "HOMING": Mode.HOMING,
    "CYCLIC SYNCHRONOUS POSITION": Mode.CYCLIC_SYNC_POSITION,
    "CYCLIC SYNCHRONOUS VELOCITY": Mode.CYCLIC_SYNC_VELOCITY,
    "CYCLIC SYNCHRONOUS TORQUE": Mode.CYCLIC_SYNC_TORQUE,
}


def test_mode_codes_and_supported_bits_are_canopens():
    for name, mode in MODE_NAMES.items():
        assert OperationMode.NAME2CODE[name] == mode, name
        if mode != Mode.NONE:
            assert OperationMode.SUPPORTED[name] == 1 << cia402.SUPPORTED_MODE_BIT[mode], name
    assert set(MODE_NAMES.values()) == set(Mode)


@PROPERTY
@given(modes=st.sets(st.sampled_from(list(cia402.SUPPORTED_MODE_BIT))))
def test_modes_from_mask_inverts_supported_modes_mask(modes):
    assert cia402.modes_from_mask(cia402.supported_modes_mask(modes)) == modes
    assert cia402.supported_modes_mask(int(m) for m in modes) == cia402.supported_modes_mask(modes)


@PROPERTY
@given(mask=st.integers(0, 0xFFFF_FFFF))
def test_supported_modes_mask_inverts_modes_from_mask_on_known_bits(mask):
    known = sum(1 << bit for bit in cia402.SUPPORTED_MODE_BIT.values())
    assert cia402.supported_modes_mask(cia402.modes_from_mask(mask)) == mask & known


#: EDS description abbreviations (CiA 402 short names) -> modes
ABBREVIATIONS = {"pp": Mode.PROFILE_POSITION, "pv": Mode.PROFILE_VELOCITY, "homing": Mode.HOMING,
                 "csp": Mode.CYCLIC_SYNC_POSITION, "csv": Mode.CYCLIC_SYNC_VELOCITY,
                 "cst": Mode.CYCLIC_SYNC_TORQUE}


@pytest.mark.parametrize("eds", ["servo_amp.eds", "ball_screw_table.eds"])
def test_eds_supported_modes_are_the_described_ones(eds):
    # [FileInfo] Description=... (CiA 402: pv, csv, cst)
    text = definition_path(eds).read_text(encoding="utf-8")
    described = re.search(r"^Description=.*\(CiA 402: ([^)]*)\)", text, re.MULTILINE).group(1)
    mask = packaged_eds(eds)[(0x6502, 0)].default
    assert cia402.modes_from_mask(mask) == {ABBREVIATIONS[m] for m in described.split(", ")}
    assert cia402.supported_modes_mask(cia402.modes_from_mask(mask)) == mask
