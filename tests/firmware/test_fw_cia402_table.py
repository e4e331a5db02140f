"""Ball-screw table firmware: profile position, the paper's move-down, homing, limits, pv."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handbus.firmware_sim.cia402 import BallScrewTableFirmware, NumpyTablePlant
from handbus.firmware_sim.cia402.harness import DriveHarness
from handbus.protocol.cia402 import PowerState, StatusBit
from handbus.protocol.nmt import NmtCommand
from handbus.protocol.pdo import decode_tpdo1, decode_tpdo2

M_PER_INC = 10e-3 / 4000          # ball_screw_table.eds: 10 mm feed, 4000 increments/rev, 1:1
ENABLE, NEW_SET_POINT, IMMEDIATE, RELATIVE, HALT = 0x0F, 0x10, 0x20, 0x40, 0x100


def table(start: float = 0.0, **kwargs) -> DriveHarness:
    plant = NumpyTablePlant(start)
    return DriveHarness(BallScrewTableFirmware("table", 9, plant, **kwargs), plant)


class Recorder:
    """Wraps the plant to record every (position, velocity) set-point the drive sends."""

    def __init__(self, h: DriveHarness):
        self.samples: list[tuple[float, float]] = []
        plant, original = h.plant, h.plant.command

        def command(position, velocity=0.0, acceleration=0.0):
            self.samples.append((position, velocity, acceleration))
            original(position, velocity, acceleration)

        plant.command = command

    def arrays(self):
        data = np.array(self.samples)
        return data[:, 0], data[:, 1]

    def accelerations(self):
        return np.array(self.samples)[:, 2]


def bit(word: int, b: int) -> bool:
    return bool(word >> b & 1)


def move(h: DriveHarness, target: int, extra: int = 0) -> None:
    """The set-point handshake: target, bit 4 up (acknowledged), bit 4 down."""
    h.write_ok(0x607A, 0, target)
    h.controlword(ENABLE | NEW_SET_POINT | extra)
    assert bit(h.statusword(), StatusBit.OP_SPECIFIC_12), "set-point not acknowledged"
    h.controlword(ENABLE | extra)
    assert not bit(h.statusword(), StatusBit.OP_SPECIFIC_12)


def run_until_reached(h: DriveHarness, dt: float = 1e-3, limit_s: float = 10.0) -> float:
    t = 0.0
    while not bit(h.statusword(), StatusBit.TARGET_REACHED):
        h.step(dt)
        t += dt
        assert t < limit_s, "target never reached"
    return t


def test_profile_position_trapezoid():
    h = table()
    h.enable(1)
    assert bit(h.statusword(), StatusBit.TARGET_REACHED)   # standing at its own position
    rec = Recorder(h)
    move(h, -20000)                                        # 50 mm down
    assert not bit(h.statusword(), StatusBit.TARGET_REACHED)
    duration = run_until_reached(h)
    # 40000 inc/s cruise, 100000 inc/s^2: 0.4 s up, 0.1 s cruise, 0.4 s down.
    assert duration == pytest.approx(0.9, abs=2e-3)
    assert h.read_value(0x6064) == -20000
    assert h.plant.position() == pytest.approx(-20000 * M_PER_INC)
    _, v = rec.arrays()
    assert np.min(v) == pytest.approx(-40000 * M_PER_INC)              # 0.1 m/s cruise
    accel = np.diff(v) / 1e-3
    assert np.max(np.abs(accel)) == pytest.approx(100000 * M_PER_INC, rel=1e-6)


def test_short_move_is_triangular():
    h = table()
    h.enable(1)
    rec = Recorder(h)
    move(h, 4000)
    duration = run_until_reached(h)
    _, v = rec.arrays()
    peak = math.sqrt(100000 * 4000)                       # sqrt(a*d) with a = d: 20000 < 40000
    assert np.max(v) == pytest.approx(peak * M_PER_INC, rel=2e-3)
    assert duration == pytest.approx(2 * peak / 100000, abs=2e-3)


@pytest.mark.parametrize("accel_si", [0.3, 2.0])
def test_move_down_accelerates_at_the_commanded_acceleration(accel_si):
    """First paper: the table moves down with a commanded acceleration (0.3 and 2.0 m/s^2).
    With the profile velocity above sqrt(2 a d) and a hard stop (max deceleration), every
    sample of the move accelerates at a: x(t) = x0 - a t^2 / 2 until the target."""
    h = table()
    distance = 0.05                                       # m
    a_inc = round(accel_si / M_PER_INC)
    h.write_ok(0x6083, 0, a_inc)
    h.write_ok(0x6084, 0, 0xFFFFFFFF)
    h.write_ok(0x6081, 0, round(1.05 * math.sqrt(2 * accel_si * distance) / M_PER_INC))
    h.enable(1)
    rec = Recorder(h)
    dt = 1e-3
    move(h, -round(distance / M_PER_INC))
    run_until_reached(h, dt)
    x, v = rec.arrays()
    moving = np.nonzero(v < 0)[0]
    t = (moving + 1) * dt
    np.testing.assert_allclose(x[moving], -0.5 * accel_si * t ** 2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(v[moving], -accel_si * t, rtol=1e-6)
    np.testing.assert_allclose(rec.accelerations()[moving], -accel_si, rtol=1e-6)  # feed-forward
    # It accelerated to the end: the last moving sample is within one step of the target
    # and at the speed sqrt(2 a d) the whole distance gives.
    assert x[moving[-1]] == pytest.approx(-distance, abs=accel_si * t[-1] * dt)
    assert -v[moving[-1]] == pytest.approx(math.sqrt(2 * accel_si * distance), abs=accel_si * dt)
    assert x[-1] == pytest.approx(-distance)


def test_change_set_immediately_and_the_set_point_buffer():
    h = table()
    h.enable(1)
    move(h, -20000)
    h.step(1e-3, 300)
    move(h, -5000, IMMEDIATE)                 # replaces the running move
    run_until_reached(h)
    assert h.read_value(0x6064) == -5000
    move(h, -10000)
    h.step(1e-3, 100)
    move(h, -12000)                           # buffered behind the running move
    h.write_ok(0x607A, 0, 0)
    h.controlword(ENABLE | NEW_SET_POINT)     # buffer full: not acknowledged
    assert not bit(h.statusword(), StatusBit.OP_SPECIFIC_12)
    h.controlword(ENABLE)
    positions = []
    while not bit(h.statusword(), StatusBit.TARGET_REACHED):
        h.step(1e-3)
        positions.append(h.read_value(0x6064))
    assert -10000 in positions                # the first move finished before the second
    assert positions[-1] == -12000 and min(positions) == -12000


def test_relative_moves_add_to_the_preceding_target():
    h = table()
    h.enable(1)
    move(h, -1000, RELATIVE)
    run_until_reached(h)
    move(h, -1500, RELATIVE)
    run_until_reached(h)
    assert h.read_value(0x6064) == -2500


def test_software_limits_clamp_the_target_and_set_internal_limit():
    h = table()
    h.enable(1)
    move(h, -100000)                          # below 0x607D:1 = -60000
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    run_until_reached(h)
    assert h.read_value(0x6064) == -60000
    move(h, 10000)                            # above 0x607D:2 = 4000
    run_until_reached(h)
    assert h.read_value(0x6064) == 4000 and bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    move(h, 0)
    assert not bit(h.statusword(), StatusBit.INTERNAL_LIMIT)


@pytest.mark.parametrize("method", [35, 37])
def test_homing_on_the_current_position(method):
    h = table(start=0.123)
    h.write_ok(0x6098, 0, method)
    h.write_ok(0x607C, 0, 1234)
    h.enable(6)
    sw = h.statusword()
    assert not bit(sw, StatusBit.OP_SPECIFIC_12) and not bit(sw, StatusBit.OP_SPECIFIC_13)
    h.controlword(ENABLE | NEW_SET_POINT)     # homing operation start
    sw = h.statusword()
    assert bit(sw, StatusBit.OP_SPECIFIC_12) and bit(sw, StatusBit.TARGET_REACHED)
    assert not bit(sw, StatusBit.OP_SPECIFIC_13)
    assert h.read_value(0x6064) == 1234
    assert h.plant.position() == pytest.approx(0.123)        # homing here does not move
    h.controlword(ENABLE)
    h.write_ok(0x6060, 0, 1)
    move(h, 0)
    run_until_reached(h)
    assert h.plant.position() == pytest.approx(0.123 - 1234 * M_PER_INC)


def test_unsupported_homing_method_sets_homing_error():
    h = table()
    h.write_ok(0x6098, 0, 1)                  # limit-switch homing: not on this table
    h.enable(6)
    h.controlword(ENABLE | NEW_SET_POINT)
    sw = h.statusword()
    assert bit(sw, StatusBit.OP_SPECIFIC_13) and not bit(sw, StatusBit.OP_SPECIFIC_12)


def test_quick_stop_during_a_move_then_hold():
    h = table()
    h.write_ok(0x6085, 0, 400000)             # 1 m/s^2
    h.enable(1)
    move(h, -40000)
    h.step(1e-3, 400)                         # cruising at 40000 inc/s
    rec = Recorder(h)
    h.controlword(0x02)
    assert h.node.psm.state == PowerState.QUICK_STOP_ACTIVE
    h.step(1e-3, 200)
    assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED
    _, v = rec.arrays()
    stop_steps = np.nonzero(v != 0)[0]
    assert len(stop_steps) == pytest.approx(40000 / 400000 / 1e-3, abs=1)   # 0.1 s
    held = h.plant.position()
    h.step(1e-3, 100)
    assert h.plant.position() == held
    h.enable(1)
    assert h.plant.position() == held         # enabling does not jump


def test_halt_stops_and_release_resumes():
    h = table()
    h.enable(1)
    move(h, -20000)
    h.step(1e-3, 300)
    h.controlword(ENABLE | HALT)
    h.step(1e-3, 500)
    halted_at = h.read_value(0x6064)
    assert -20000 < halted_at < 0 and bit(h.statusword(), StatusBit.TARGET_REACHED)
    h.controlword(ENABLE)
    run_until_reached(h)
    assert h.read_value(0x6064) == -20000


def test_profile_velocity_mode_stops_at_the_software_limit():
    h = table()
    h.write_ok(0x607D, 2, 8000)
    h.enable(3)
    h.write_ok(0x60FF, 0, 20000)
    h.step(1e-3, 200)
    assert h.read_value(0x606C) == 20000 and bit(h.statusword(), StatusBit.TARGET_REACHED)
    h.step(1e-3, 1000)
    assert h.read_value(0x6064) == 8000 and h.read_value(0x606C) == 0
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)


def test_tpdos_of_the_table_while_moving():
    h = table()
    h.nmt(NmtCommand.START)
    for word in (0x06, 0x07, 0x0F):
        h.rpdo1(word, 1, 0)
    h.rpdo2(-8000, 0)
    h.rpdo1(ENABLE | NEW_SET_POINT, 1, 0)
    h.step(1e-3, 200)
    t1, t2 = h.sync()
    tp1, tp2 = decode_tpdo1(t1[1]), decode_tpdo2(t2[1])
    assert tp1.mode_display == 1 and bit(tp1.statusword, StatusBit.OP_SPECIFIC_12)
    assert tp1.velocity_actual == -20000                   # 0.2 s at 100000 inc/s^2
    assert tp2.position_actual == -2000                    # a t^2 / 2
    assert (tp2.current_actual, tp2.torque_actual) == (0, 0)


def test_world_table_adapter():
    from handbus.firmware_sim.cia402 import WorldTable

    class FakeWorld:
        target = None

        def table_position(self):
            return 0.25

        def table_velocity(self):
            return -0.1

        def set_table_target(self, position, velocity=0.0, acceleration=0.0):
            self.target = (position, velocity, acceleration)

    world = FakeWorld()
    h = DriveHarness(BallScrewTableFirmware("table", 9, WorldTable(world)))
    assert world.target == (0.25, 0.0, 0.0)                # holds where it is
    assert h.read_value(0x6064) == 0                        # counts from power-on
    assert h.read_value(0x606C) == round(-0.1 / M_PER_INC)
