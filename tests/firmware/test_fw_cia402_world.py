"""The drive firmware on the MuJoCo reference rig (through WorldMotor / WorldTable)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handbus.firmware_sim.cia402 import BallScrewTableFirmware, ServoAmpFirmware, WorldMotor, WorldTable
from handbus.firmware_sim.cia402.harness import DriveHarness

world_module = pytest.importorskip("handbus.firmware_sim.world")

# Second paper, eq. 7: Theta_m/Omega_r = (99.16 s + 11919.6) / (s (s^2 + 218.36 s + 11919.6)).
B1, B0, A1, A0 = 99.16, 11919.6, 218.36, 11919.6
P1, P2 = np.roots([1.0, A1, A0])


def eq7_velocity_step(t):
    return 1.0 + sum((B1 * p + B0) / (p * (p - q)) * np.exp(p * t) for p, q in ((P1, P2), (P2, P1)))


def eq7_position_step(t):
    lag = (B1 * A0 - B0 * A1) / A0 ** 2
    return t + lag + sum((B1 * p + B0) / (p * p * (p - q)) * np.exp(p * t) for p, q in ((P1, P2), (P2, P1)))


def test_servo_amp_on_the_rig_motor_closes_eq7():
    world = world_module.World.reference()
    motor = WorldMotor(world, "motor")
    node = ServoAmpFirmware("amp", 1, motor)
    world.add_pre_step(node.pre_step)
    h = DriveHarness(node)
    h.enable(9)
    inc_per_rad = 16000 / (2 * math.pi)
    w0_inc = round(2.0 * inc_per_rad)             # 2 rad/s: far from finger contact in 0.15 s
    w0 = w0_inc / inc_per_rad
    h.write_ok(0x60FF, 0, w0_inc)
    dt = world.physics_dt
    n = round(0.15 / dt)
    t = np.arange(1, n + 1) * dt
    omega, theta = np.empty(n), np.empty(n)
    for k in range(n):
        world.step(1)
        omega[k], theta[k] = motor.velocity(), motor.position()
    # 0.5 ms substeps: the zero-order hold costs ~0.9 % of the step at the fastest rise.
    assert np.max(np.abs(omega / w0 - eq7_velocity_step(t))) < 0.015
    assert np.max(np.abs(theta / w0 - eq7_position_step(t))) < 1e-3
    assert not node.statusword() >> 11 & 1


@pytest.mark.parametrize("accel", [0.3, 2.0])
def test_table_moves_down_at_the_commanded_acceleration_on_the_rig(accel):
    world = world_module.World.reference()
    node = BallScrewTableFirmware("table", 2, WorldTable(world))
    world.add_pre_step(node.pre_step)
    h = DriveHarness(node)
    m_per_inc, distance = 10e-3 / 4000, 0.05
    h.write_ok(0x6083, 0, round(accel / m_per_inc))
    h.write_ok(0x6084, 0, 0xFFFFFFFF)
    h.write_ok(0x6081, 0, round(1.05 * math.sqrt(2 * accel * distance) / m_per_inc))
    h.enable(1)
    z0 = world.table_position()
    h.write_ok(0x607A, 0, -round(distance / m_per_inc))
    h.controlword(0x1F)
    h.controlword(0x0F)
    dt = world.physics_dt
    n = int(math.sqrt(2 * distance / accel) / dt) - 1
    error = []
    for k in range(n):
        world.step(1)
        error.append(world.table_position() - z0 + 0.5 * accel * ((k + 1) * dt) ** 2)
    assert np.max(np.abs(error)) < 5e-6           # the rig's table servo with feed-forward
    world.step(200)
    assert world.table_position() == pytest.approx(z0 - distance, abs=5e-6)
    assert node.statusword() >> 10 & 1
