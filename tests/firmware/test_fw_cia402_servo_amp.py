"""Servo amplifier firmware on the numpy motor plant: eq. 7 velocity loop, pv/csv/cst, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.cia402 import NumpyMotorPlant, ServoAmpFirmware
from firmware_sim.cia402.harness import DriveHarness
from firmware_sim.cia402.velocity_loop import DAMPING_PER_INERTIA
from handbus.protocol.cia402 import PowerState, StatusBit
from handbus.protocol.nmt import NmtCommand
from handbus.protocol.pdo import decode_tpdo1, decode_tpdo2

J = 2e-5                      # motor-side inertia, kg*m^2
B = 119.2 * J                 # the damping that completes the second paper's eq. 7
INC_PER_REV = 16000           # servo_amp.eds 0x608F:1
INC_PER_RAD = INC_PER_REV / (2 * math.pi)

# Second paper, eq. 7: Theta_m/Omega_r = (99.16 s + 11919.6) / (s (s^2 + 218.36 s + 11919.6)).
B1, B0, A1, A0 = 99.16, 11919.6, 218.36, 11919.6
POLES = np.roots([1.0, A1, A0])


def eq7_velocity_step(t):
    """Omega_m(t) / Omega_r for a unit step of the velocity command (partial fractions)."""
    p1, p2 = POLES
    return 1.0 + sum((B1 * p + B0) / (p * (p - q)) * np.exp(p * t) for p, q in ((p1, p2), (p2, p1)))


def eq7_position_step(t):
    """Theta_m(t) / Omega_r (s): the ramp t, the lag H'(0) = (B1*A0 - B0*A1)/A0^2, transients."""
    p1, p2 = POLES
    lag = (B1 * A0 - B0 * A1) / A0 ** 2
    return t + lag + sum((B1 * p + B0) / (p * p * (p - q)) * np.exp(p * t) for p, q in ((p1, p2), (p2, p1)))


def amp(**kwargs) -> DriveHarness:
    motor = NumpyMotorPlant(J, B, gear_ratio=kwargs.pop("gear_ratio", 100))
    return DriveHarness(ServoAmpFirmware("amp", 1, motor, **kwargs), motor)


def bit(word: int, b: int) -> bool:
    return bool(word >> b & 1)


def test_plant_damping_constant_matches_eq7():
    assert DAMPING_PER_INERTIA == pytest.approx(119.2)
    assert eq7_velocity_step(0.0) == pytest.approx(0.0, abs=1e-12)
    assert eq7_position_step(0.0) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("dt, velocity_tol, position_tol", [
    (1e-4, 0.003, 1e-4),      # 10 kHz substeps: within 0.3 % of the step, 0.1 ms of travel
    (1e-3, 0.025, 1e-3),      # 1 kHz: the zero-order hold costs ~ dt * 15 1/s of the step
])
def test_csv_velocity_step_matches_eq7(dt, velocity_tol, position_tol):
    h = amp()
    h.enable(9)
    w0_inc = 2 * INC_PER_REV                           # 2 rev/s step
    w0 = w0_inc / INC_PER_RAD
    h.write_ok(0x60FF, 0, w0_inc)
    n = round(0.15 / dt)
    t = np.arange(1, n + 1) * dt
    omega, theta, limited = np.empty(n), np.empty(n), False
    for k in range(n):
        h.step(dt)
        omega[k], theta[k] = h.plant.omega, h.plant.theta
        limited |= bit(h.node.statusword(), StatusBit.INTERNAL_LIMIT)
    assert not limited                                 # linear range: eq. 7 applies
    assert np.max(np.abs(omega / w0 - eq7_velocity_step(t))) < velocity_tol
    assert np.max(np.abs(theta / w0 - eq7_position_step(t))) < position_tol
    assert omega[-1] / w0 == pytest.approx(1.0, abs=1e-3)


def test_eq7_step_response_seen_on_the_wire():
    """The same step through TPDO1/TPDO2 at 1 kHz SYNC, in increments."""
    h = amp()
    h.nmt(NmtCommand.START)
    for word in (0x06, 0x07, 0x0F):
        h.rpdo1(word, 9, 0)
    w0_inc = 2 * INC_PER_REV
    h.rpdo1(0x0F, 9, w0_inc)
    dt, substeps = 1e-4, 10
    for cycle in range(1, 101):
        h.step(dt, substeps)
        t1, t2 = h.sync()
        t = cycle * substeps * dt
        velocity, position = decode_tpdo1(t1[1]).velocity_actual, decode_tpdo2(t2[1]).position_actual
        assert abs(velocity - w0_inc * eq7_velocity_step(t)) <= 0.003 * w0_inc + 1
        assert abs(position - w0_inc * eq7_position_step(t)) <= 1e-4 * w0_inc + 1


def test_pv_ramps_on_profile_acceleration_and_deceleration():
    h = amp()
    h.write_ok(0x6083, 0, 160000)     # 10 rev/s^2
    h.write_ok(0x6084, 0, 320000)     # 20 rev/s^2
    h.enable(3)
    h.write_ok(0x60FF, 0, 32000)      # 2 rev/s: 0.2 s of ramp
    dt = 1e-4
    refs = []
    for _ in range(1000):
        h.step(dt)
        refs.append(h.node.reference * INC_PER_RAD)
    assert (refs[500] - refs[400]) / (100 * dt) == pytest.approx(160000, rel=1e-6)
    assert not bit(h.statusword(), StatusBit.TARGET_REACHED)
    h.step(dt, 3000)
    sw = h.statusword()
    assert bit(sw, StatusBit.TARGET_REACHED) and not bit(sw, StatusBit.OP_SPECIFIC_12)
    assert h.read_value(0x606C) == pytest.approx(32000, abs=5)
    h.write_ok(0x60FF, 0, 0)
    h.step(dt, 300)
    assert h.node.reference * INC_PER_RAD == pytest.approx(32000 - 320000 * 0.03, abs=1)
    h.step(dt, 2000)
    assert bit(h.statusword(), StatusBit.OP_SPECIFIC_12)   # pv: speed = 0


def test_pv_halt_stops_and_reports_target_reached():
    h = amp()
    h.enable(3)
    h.write_ok(0x60FF, 0, 16000)
    h.step(1e-4, 3000)
    h.controlword(0x010F)             # enable + halt
    h.step(1e-4, 3000)
    assert abs(h.plant.omega) < 0.05
    assert bit(h.statusword(), StatusBit.TARGET_REACHED)
    h.controlword(0x000F)
    h.step(1e-4, 3000)
    assert h.read_value(0x606C) == pytest.approx(16000, abs=5)


def test_target_above_max_motor_speed_is_clamped_with_internal_limit():
    h = amp()
    h.write_ok(0x6080, 0, 120)        # 120 rpm = 2 rev/s
    h.enable(9)
    h.write_ok(0x60FF, 0, 5 * INC_PER_REV)
    h.step(1e-4, 2000)
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    assert h.node.reference == pytest.approx(4 * math.pi)
    assert h.read_value(0x606C) == pytest.approx(2 * INC_PER_REV, abs=5)
    h.write_ok(0x60FF, 0, INC_PER_REV)
    h.step(1e-4, 2000)
    assert not bit(h.statusword(), StatusBit.INTERNAL_LIMIT)


def test_cst_applies_target_torque_and_reports_torque_and_current():
    h = amp()
    h.enable(10)
    h.write_ok(0x6071, 0, 400)        # 40 % of 50 mN*m
    h.step(1e-4, 10)
    assert h.plant.torque == pytest.approx(0.020)
    assert h.read_value(0x6077) == 400
    # current = 0.020 N*m / (50 mN*m / 2000 mA) = 0.8 A = 400 per mille of 2 A
    assert h.read_value(0x6078) == 400
    sw = h.statusword()
    assert bit(sw, StatusBit.OP_SPECIFIC_12) and not bit(sw, StatusBit.INTERNAL_LIMIT)
    h.write_ok(0x6071, 0, -250)
    h.step(1e-4)
    assert h.plant.torque == pytest.approx(-0.0125)
    assert h.read_value(0x6077) == -250


def test_cst_torque_limited_by_max_torque_and_by_max_current():
    h = amp(torque_constant=0.02)     # N*m/A: weaker than rated torque / rated current
    h.enable(10)
    h.write_ok(0x6072, 0, 600)        # 30 mN*m
    h.write_ok(0x6071, 0, 900)
    h.step(1e-4)
    assert h.plant.torque == pytest.approx(0.030)
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    h.write_ok(0x6073, 0, 500)        # 1 A * 0.02 N*m/A = 20 mN*m < 30 mN*m
    h.step(1e-4)
    assert h.plant.torque == pytest.approx(0.020)
    assert h.read_value(0x6077) == 400
    assert h.read_value(0x6078) == 500                     # at the current limit
    h.write_ok(0x6071, 0, -900)
    h.step(1e-4)
    assert h.plant.torque == pytest.approx(-0.020)


def test_tpdo_contents_in_pv_and_cst():
    h = amp()
    h.nmt(NmtCommand.START)
    for word in (0x06, 0x07, 0x0F):
        h.rpdo1(word, 10, 0)
    h.rpdo2(0, 300)
    h.step(1e-4, 5)
    t1, t2 = h.sync()
    assert decode_tpdo1(t1[1]).mode_display == 10
    assert decode_tpdo2(t2[1]).torque_actual == 300 and decode_tpdo2(t2[1]).current_actual == 300
    h.rpdo1(0x0F, 3, 8000)
    h.step(1e-4, 20000)
    t1, t2 = h.sync()
    tp1 = decode_tpdo1(t1[1])
    assert tp1.mode_display == 3 and tp1.velocity_actual == pytest.approx(8000, abs=3)
    assert bit(tp1.statusword, StatusBit.TARGET_REACHED)
    # Steady state: the loop supplies the damping torque B*w.
    expected = B * 8000 / INC_PER_RAD / 0.050 * 1000
    assert decode_tpdo2(t2[1]).torque_actual == pytest.approx(expected, abs=1)


def test_anti_windup_after_an_unreachable_target():
    """A target beyond what the current limit can hold for 0.3 s, then a reachable one: the
    loop must settle quickly instead of unwinding a huge integral (a plain PI stays near
    the top speed for the whole 0.5 s window)."""
    h = amp()
    h.enable(9)
    dt = 1e-4
    h.write_ok(0x60FF, 0, round(40.0 * INC_PER_RAD))   # needs 0.095 N*m, the limit is 0.05
    h.step(dt, 3000)
    top = 0.050 / B
    assert h.plant.omega == pytest.approx(top, rel=1e-3)
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    target = 10.0
    h.write_ok(0x60FF, 0, round(target * INC_PER_RAD))
    omega = []
    for _ in range(5000):
        h.step(dt)
        omega.append(h.plant.omega)
    outside = np.nonzero(np.abs(np.array(omega) - target) > 0.02 * target)[0]
    assert (outside[-1] + 1) * dt < 0.1
    assert omega[-1] == pytest.approx(target, rel=1e-3)


def test_no_torque_unless_operation_enabled():
    h = amp()
    h.write_ok(0x6060, 0, 10)
    h.write_ok(0x6071, 0, 500)
    for word in (None, 0x06, 0x07):
        if word is not None:
            h.controlword(word)
        h.step(1e-4, 10)
        assert h.plant.torque == 0.0 and h.read_value(0x6077) == 0
    h.controlword(0x0F)
    h.step(1e-4)
    assert h.plant.torque == pytest.approx(0.025)
    h.controlword(0x07)               # disable operation
    h.step(1e-4)
    assert h.plant.torque == 0.0 and h.node.psm.state == PowerState.SWITCHED_ON


def test_position_and_velocity_from_the_plant_through_0x608f():
    h = amp(od_overrides={(0x608F, 1): 4096})
    h.plant.theta = 2 * math.pi * 1.5     # the encoder counts from power-on (theta was 0)
    h.plant.omega = -math.pi
    assert h.read_value(0x6064) == 6144
    assert h.read_value(0x606C) == -2048
    assert (h.read_value(0x6091, 1), h.read_value(0x6091, 2)) == (100, 1)   # from the plant


def test_world_adapter_maps_joint_to_motor_side():
    from firmware_sim.cia402 import WorldMotor

    class FakeWorld:
        def __init__(self):
            self.q, self.qd, self.tau = 0.01, 0.2, None

        def joint_position(self, name):
            return self.q

        def joint_velocity(self, name):
            return self.qd

        def set_joint_torque(self, name, tau):
            self.tau = tau

        def grasp_geometry(self):
            return (0.1, 100.0, 0.005, 3e-5, 119.2 * 3e-5, 80.0)

    world = FakeWorld()
    motor = WorldMotor(world, "finger_drive", reduction=100.0)
    assert (motor.inertia, motor.gear_ratio) == (3e-5, 100.0)
    assert motor.position() == pytest.approx(1.0) and motor.velocity() == pytest.approx(20.0)
    motor.apply_torque(0.01)
    assert world.tau == pytest.approx(1.0)
