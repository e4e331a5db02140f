"""Slave-side CiA 402 power state machine: transitions 0-16, fault reset edge, statusword."""

from __future__ import annotations

import math

import pytest

from handbus.firmware_sim.cia402 import NumpyMotorPlant, ServoAmpFirmware
from handbus.firmware_sim.cia402.harness import DriveHarness
from handbus.firmware_sim.cia402.power_state import PowerStateMachine
from handbus.protocol.cia402 import PowerState as S
from handbus.protocol.cia402 import StatusBit, decode_state
from handbus.protocol.emcy import decode_emcy

DISABLE_VOLTAGE, QUICK_STOP, SHUTDOWN, SWITCH_ON, DISABLE_OPERATION, ENABLE = 0x00, 0x02, 0x06, 0x07, 0x07, 0x0F
FAULT_RESET = 0x80


class Recorder:
    def __init__(self, option: int = 2):
        self.option = option
        self.transitions: list[int] = []
        self.psm = PowerStateMachine(lambda: self.option, lambda old, new, n: self.transitions.append(n))


def reach(rec: Recorder, state: S) -> None:
    """Drive a fresh machine to ``state`` along the usual path."""
    path = {
        S.SWITCH_ON_DISABLED: [],
        S.READY_TO_SWITCH_ON: [SHUTDOWN],
        S.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
        S.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE],
        S.QUICK_STOP_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP],
    }[state]
    for word in path:
        rec.psm.apply_controlword(word)
    assert rec.psm.state == state
    rec.transitions.clear()


@pytest.mark.parametrize("start, word, end, numbers", [
    (S.SWITCH_ON_DISABLED, SHUTDOWN, S.READY_TO_SWITCH_ON, [2]),
    (S.READY_TO_SWITCH_ON, SWITCH_ON, S.SWITCHED_ON, [3]),
    (S.READY_TO_SWITCH_ON, ENABLE, S.OPERATION_ENABLED, [3, 4]),
    (S.SWITCHED_ON, ENABLE, S.OPERATION_ENABLED, [4]),
    (S.OPERATION_ENABLED, DISABLE_OPERATION, S.SWITCHED_ON, [5]),
    (S.SWITCHED_ON, SHUTDOWN, S.READY_TO_SWITCH_ON, [6]),
    (S.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, [7]),
    (S.READY_TO_SWITCH_ON, QUICK_STOP, S.SWITCH_ON_DISABLED, [7]),
    (S.OPERATION_ENABLED, SHUTDOWN, S.READY_TO_SWITCH_ON, [8]),
    (S.OPERATION_ENABLED, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, [9]),
    (S.SWITCHED_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, [10]),
    (S.SWITCHED_ON, QUICK_STOP, S.SWITCH_ON_DISABLED, [10]),
    (S.OPERATION_ENABLED, QUICK_STOP, S.QUICK_STOP_ACTIVE, [11]),
    (S.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, [12]),
])
def test_controlword_transitions(start, word, end, numbers):
    rec = Recorder()
    reach(rec, start)
    rec.psm.apply_controlword(word)
    assert rec.psm.state == end
    assert rec.transitions == numbers
    assert rec.psm.ignored_requests == 0


def test_power_on_is_switch_on_disabled():
    rec = Recorder()
    assert rec.psm.state == S.SWITCH_ON_DISABLED
    assert rec.psm.last_transition == 1


@pytest.mark.parametrize("start, word", [
    (S.SWITCH_ON_DISABLED, ENABLE),
    (S.SWITCH_ON_DISABLED, SWITCH_ON),
    (S.QUICK_STOP_ACTIVE, ENABLE),      # option 2: no way back to enabled
    (S.QUICK_STOP_ACTIVE, SHUTDOWN),
])
def test_impossible_requests_are_ignored_and_counted_once(start, word):
    rec = Recorder(option=2)
    reach(rec, start)
    for _ in range(5):  # an RPDO repeats the controlword each cycle: one request, not five
        rec.psm.apply_controlword(word)
    assert rec.psm.state == start
    assert rec.transitions == []
    assert rec.psm.ignored_requests == 1


def test_held_commands_are_not_counted():
    rec = Recorder()
    reach(rec, S.OPERATION_ENABLED)
    for _ in range(3):
        rec.psm.apply_controlword(ENABLE)
    assert rec.psm.ignored_requests == 0 and rec.transitions == []


def test_quick_stop_option_5_6_returns_to_enabled_with_transition_16():
    for option in (5, 6):
        rec = Recorder(option=option)
        reach(rec, S.QUICK_STOP_ACTIVE)
        rec.psm.quick_stop_complete()
        assert rec.psm.state == S.QUICK_STOP_ACTIVE  # stays: options 5 and 6
        rec.psm.apply_controlword(ENABLE)
        assert rec.psm.state == S.OPERATION_ENABLED and rec.transitions == [16]


def test_quick_stop_option_2_ends_in_switch_on_disabled_when_stopped():
    rec = Recorder(option=2)
    reach(rec, S.QUICK_STOP_ACTIVE)
    rec.psm.quick_stop_complete()
    assert rec.psm.state == S.SWITCH_ON_DISABLED and rec.transitions == [12]


def test_quick_stop_option_0_switches_off_at_once():
    rec = Recorder(option=0)
    reach(rec, S.OPERATION_ENABLED)
    rec.psm.apply_controlword(QUICK_STOP)
    assert rec.psm.state == S.SWITCH_ON_DISABLED and rec.transitions == [11, 12]


def test_fault_reaction_then_fault_then_reset_on_rising_edge_only():
    rec = Recorder()
    reach(rec, S.OPERATION_ENABLED)
    rec.psm.apply_controlword(ENABLE | FAULT_RESET)  # bit 7 already high before the fault
    rec.psm.fault()
    assert rec.psm.state == S.FAULT_REACTION_ACTIVE
    rec.psm.fault_reaction_complete()
    assert rec.psm.state == S.FAULT
    rec.psm.apply_controlword(FAULT_RESET)           # bit 7 still high: no edge
    assert rec.psm.state == S.FAULT
    rec.psm.apply_controlword(DISABLE_VOLTAGE)
    rec.psm.apply_controlword(FAULT_RESET)           # rising edge
    assert rec.psm.state == S.SWITCH_ON_DISABLED
    assert rec.transitions == [13, 14, 15]


def test_commands_in_fault_do_nothing():
    rec = Recorder()
    rec.psm.fault()
    rec.psm.fault_reaction_complete()
    for word in (SHUTDOWN, SWITCH_ON, ENABLE):
        rec.psm.apply_controlword(word)
    assert rec.psm.state == S.FAULT
    assert rec.psm.ignored_requests == 3


# ---- through the node: statusword and EMCY on the wire ------------------------------------

def servo() -> DriveHarness:
    motor = NumpyMotorPlant(2e-5, 119.2 * 2e-5)
    return DriveHarness(ServoAmpFirmware("amp", 2, motor), motor)


def test_statusword_along_the_enable_path():
    h = servo()
    remote = 1 << StatusBit.REMOTE
    expected = [(None, 0x0040), (SHUTDOWN, 0x0031), (SWITCH_ON, 0x0033), (ENABLE, 0x0037)]
    for word, bits in expected:
        if word is not None:
            h.controlword(word)
        sw = h.statusword()
        assert sw == bits | remote, f"after 0x{word or 0:04X}: 0x{sw:04X}"
    assert decode_state(sw) == S.OPERATION_ENABLED
    assert sw >> StatusBit.VOLTAGE_ENABLED & 1 and sw >> StatusBit.QUICK_STOP & 1


def test_fault_on_the_wire_with_emcy_and_error_reset():
    h = servo()
    h.enable(9)
    h.take()
    h.node.raise_fault(0x2310)  # over current
    (emcy,) = [d for i, d in h.take() if i == 0x82]
    assert decode_emcy(emcy).code == 0x2310 and decode_emcy(emcy).error_register == 0x03  # generic+current
    assert decode_state(h.statusword()) == S.FAULT_REACTION_ACTIVE
    h.step(1e-4)
    sw = h.statusword()
    assert decode_state(sw) == S.FAULT and sw >> StatusBit.FAULT & 1
    assert h.read_value(0x603F) == 0x2310 and h.read_value(0x1001) == 0x03
    h.controlword(0x00)
    h.controlword(FAULT_RESET)
    (reset,) = [d for i, d in h.take() if i == 0x82]
    assert decode_emcy(reset).code == 0 and decode_emcy(reset).error_register == 0
    assert decode_state(h.statusword()) == S.SWITCH_ON_DISABLED
    assert h.read_value(0x603F) == 0 and h.read_value(0x1001) == 0


def test_quick_stop_ramps_the_motor_down_then_disables():
    h = servo()
    h.node.od[0x6085, 0] = 160000  # 10 rev/s^2 = 62.8 rad/s^2
    h.enable(9)
    h.write_ok(0x60FF, 0, 32000)   # 2 rev/s
    h.step(1e-4, 1000)
    omega0 = h.plant.omega
    assert omega0 == pytest.approx(4 * math.pi, rel=1e-3)
    h.controlword(QUICK_STOP)
    sw = h.statusword()
    assert decode_state(sw) == S.QUICK_STOP_ACTIVE and not sw >> StatusBit.QUICK_STOP & 1
    speeds = []
    while decode_state(h.statusword()) == S.QUICK_STOP_ACTIVE and len(speeds) < 10000:
        h.step(1e-4)
        speeds.append(h.plant.omega)
    assert decode_state(h.statusword()) == S.SWITCH_ON_DISABLED
    # It took about omega0 / decel (0.2 s) plus the loop's settling, not an instant cut.
    assert 0.19 < len(speeds) * 1e-4 < 0.26
    mid = speeds[len(speeds) // 2 - 100: len(speeds) // 2 + 100]
    assert (mid[0] - mid[-1]) / (len(mid) * 1e-4) == pytest.approx(62.8, rel=0.1)


def test_quick_stop_option_6_holds_and_reports_target_reached():
    h = servo()
    h.write_ok(0x605A, 0, 6)
    h.enable(9)
    h.write_ok(0x60FF, 0, 16000)
    h.step(1e-4, 500)
    h.controlword(QUICK_STOP)
    h.step(1e-4, 3000)
    sw = h.statusword()
    assert decode_state(sw) == S.QUICK_STOP_ACTIVE and sw >> StatusBit.TARGET_REACHED & 1
    assert abs(h.plant.omega) < 0.05
    h.controlword(ENABLE)
    assert decode_state(h.statusword()) == S.OPERATION_ENABLED
