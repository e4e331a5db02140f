"""Servo amplifier firmware on the numpy motor plant: eq. 7 velocity loop, pv/csv/cst, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handbus.firmware_sim.cia402 import NumpyMotorPlant, ServoAmpFirmware
from handbus.firmware_sim.cia402.harness import DriveHarness
from handbus.firmware_sim.cia402.velocity_loop import DAMPING_PER_INERTIA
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
    """The current loop overcomes the back-EMF: a free motor accelerates as J*w' = tau."""
    h = amp()
    h.enable(10)
    h.write_ok(0x6071, 0, 400)        # 40 % of 50 mN*m
    dt, n = 1e-4, 500
    h.step(dt, n)
    accel = 0.020 / J                 # 1000 rad/s^2, no B*w drag
    # Zero-order hold: the drive cancels B*w at the speed of the step's start, the plant
    # damps at the present speed, which costs B*dt/(2*J) = 0.6 % of the torque.
    assert h.plant.omega == pytest.approx(accel * n * dt, rel=0.01)
    assert h.plant.theta == pytest.approx(0.5 * accel * (n * dt) ** 2, rel=0.01)
    # The drive output is the torque plus the back-EMF, the reports are the torque only.
    assert h.plant.torque == pytest.approx(0.020 + B * h.plant.omega, abs=B * accel * dt)
    assert h.read_value(0x6077) == 400
    # current = 0.020 N*m / (50 mN*m / 2000 mA) = 0.8 A = 400 per mille of 2 A, at any speed
    assert h.read_value(0x6078) == 400
    sw = h.statusword()
    assert bit(sw, StatusBit.OP_SPECIFIC_12) and not bit(sw, StatusBit.INTERNAL_LIMIT)
    h.write_ok(0x6071, 0, -250)
    omega0 = h.plant.omega
    h.step(dt, 200)
    assert (h.plant.omega - omega0) / (200 * dt) == pytest.approx(-0.0125 / J, rel=0.01)
    assert h.read_value(0x6077) == -250 and h.read_value(0x6078) == -250


def test_cst_torque_limited_by_max_torque_and_by_max_current():
    """The limits bound the winding current (u - B*w)/kt, not the drive output u: a fast
    motor gets its full limited torque on top of the back-EMF."""
    h = amp(torque_constant=0.02)     # N*m/A: weaker than rated torque / rated current
    h.plant.omega = 50.0              # B*w = 0.12 N*m, well above every limit below
    h.enable(10)
    dt, n = 1e-4, 100

    def acceleration() -> float:
        omega0 = h.plant.omega
        h.step(dt, n)
        return (h.plant.omega - omega0) / (n * dt)

    h.write_ok(0x6072, 0, 600)        # 30 mN*m
    h.write_ok(0x6071, 0, 900)
    assert acceleration() == pytest.approx(0.030 / J, rel=0.01)
    assert h.read_value(0x6077) == 600
    assert h.plant.torque > 0.030 + 0.9 * B * h.plant.omega
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    h.write_ok(0x6073, 0, 500)        # 1 A * 0.02 N*m/A = 20 mN*m < 30 mN*m
    assert acceleration() == pytest.approx(0.020 / J, rel=0.01)
    assert h.read_value(0x6077) == 400
    assert h.read_value(0x6078) == 500                     # at the current limit
    h.write_ok(0x6071, 0, -900)
    assert acceleration() == pytest.approx(-0.020 / J, rel=0.01)
    assert h.read_value(0x6077) == -400 and h.read_value(0x6078) == -500
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)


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
    h.plant.external_torque = -0.005  # a load of 10 % of the rated torque
    h.rpdo1(0x0F, 3, 8000)
    h.step(1e-4, 5000)
    t1, t2 = h.sync()
    tp1, tp2 = decode_tpdo1(t1[1]), decode_tpdo2(t2[1])
    assert tp1.mode_display == 3 and tp1.velocity_actual == pytest.approx(8000, abs=3)
    assert bit(tp1.statusword, StatusBit.TARGET_REACHED)
    # Steady state: the current carries the load only; the back-EMF B*w costs none.
    assert tp2.torque_actual == pytest.approx(100, abs=1)
    assert tp2.current_actual == pytest.approx(100, abs=1)


class BlockableMotor(NumpyMotorPlant):
    """The numpy motor whose shaft a test can lock (a finger blocked by an object)."""

    blocked = False

    def step(self, dt: float) -> None:
        if self.blocked:
            self.omega = 0.0
            self.time += dt
        else:
            super().step(dt)


def test_anti_windup_after_an_unreachable_target():
    """A locked rotor makes the target unreachable for 0.3 s, then the shaft is free and a
    reachable target follows: the loop must settle quickly instead of unwinding a huge
    integral (a plain PI would have integrated 40 rad/s * 0.3 s, i.e. 2.9 N*m of output,
    and keep pushing at the current limit for ~0.1 s beyond the new target)."""
    motor = BlockableMotor(J, B, gear_ratio=100)
    h = DriveHarness(ServoAmpFirmware("amp", 1, motor), motor)
    motor.blocked = True
    h.enable(9)
    dt = 1e-4
    h.write_ok(0x60FF, 0, round(40.0 * INC_PER_RAD))
    h.step(dt, 3000)
    # Stall: the current sits at the limit (50 mN*m = 2 A), none of it is back-EMF.
    assert h.read_value(0x6077) == 1000 and h.read_value(0x6078) == 1000
    assert motor.torque == pytest.approx(0.050)
    assert bit(h.statusword(), StatusBit.INTERNAL_LIMIT)
    motor.blocked = False
    target = 10.0
    h.write_ok(0x60FF, 0, round(target * INC_PER_RAD))
    omega = []
    for _ in range(3000):
        h.step(dt)
        omega.append(motor.omega)
    outside = np.nonzero(np.abs(np.array(omega) - target) > 0.02 * target)[0]
    assert (outside[-1] + 1) * dt < 0.05
    assert max(omega) < 1.02 * target
    assert omega[-1] == pytest.approx(target, rel=1e-3)
    assert abs(h.read_value(0x6078)) <= 1                   # no load: no current at speed


def test_rated_torque_motor_reaches_a_fast_target_at_almost_no_current():
    """The gripper motor's rated 8 mN*m (kt 0.023 N*m/A) as the current limit: 100 rad/s
    needs B*w = 0.24 N*m of drive output, 30 times the limit, yet it is all back-EMF, so
    the motor gets there (friction-like damping would stall it at 3.4 rad/s)."""
    rated_torque, kt = 0.008, 0.023
    rated_current_ma = round(rated_torque / kt * 1000)     # 348 mA
    h = amp(torque_constant=kt, od_overrides={(0x6076, 0): 8, (0x6075, 0): rated_current_ma})
    assert h.node.torque_limit() == pytest.approx(rated_torque)
    h.enable(9)
    target = 100.0
    h.write_ok(0x60FF, 0, round(target * INC_PER_RAD))
    dt = 1e-4
    omega, limited = [], []
    for _ in range(4000):
        h.step(dt)
        omega.append(h.plant.omega)
        limited.append(bit(h.node.statusword(), StatusBit.INTERNAL_LIMIT))
    # Current-limited start: J*w' = 8 mN*m (less the zero-order hold's 0.6 %).
    assert omega[999] == pytest.approx(rated_torque / J * 0.1, rel=0.01)
    assert limited[999]
    assert omega[-1] == pytest.approx(target, rel=0.02)
    assert max(omega) < 1.02 * target                       # no wind-up overshoot
    assert not limited[-1]
    assert abs(h.read_value(0x6078)) < 50                   # < 5 % of the limit current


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
    assert h.read_value(0x6077) == 500
    h.controlword(0x07)               # disable operation
    h.step(1e-4)
    assert h.node.psm.state == PowerState.SWITCHED_ON
    # Zero current: the drive output only balances the back-EMF, the motor is free.
    assert h.read_value(0x6077) == 0 and h.read_value(0x6078) == 0
    assert h.plant.torque == pytest.approx(B * h.plant.omega, rel=0.01)


def test_disabled_motor_coasts_and_enabling_takes_it_over_without_a_jolt():
    h = amp()
    h.plant.omega = 30.0              # spun by the load, the power stage off
    h.step(1e-4, 500)
    assert h.plant.omega == pytest.approx(30.0, rel=1e-3)  # open winding: no back-EMF brake
    assert h.read_value(0x6078) == 0
    h.write_ok(0x60FF, 0, round(30.0 * INC_PER_RAD))
    h.enable(9)
    h.step(1e-4)
    # The loop starts with the back-EMF in its integral: zero current, not a -B*w brake.
    assert abs(h.read_value(0x6078)) <= 1
    h.step(1e-4, 500)
    assert h.plant.omega == pytest.approx(30.0, rel=1e-3)


def test_position_and_velocity_from_the_plant_through_0x608f():
    h = amp(od_overrides={(0x608F, 1): 4096})
    h.plant.theta = 2 * math.pi * 1.5     # the encoder counts from power-on (theta was 0)
    h.plant.omega = -math.pi
    assert h.read_value(0x6064) == 6144
    assert h.read_value(0x606C) == -2048
    assert (h.read_value(0x6091, 1), h.read_value(0x6091, 2)) == (100, 1)   # from the plant


def test_world_adapter_maps_joint_to_motor_side():
    from handbus.firmware_sim.cia402 import WorldMotor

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
