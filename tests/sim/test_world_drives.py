"""Drives of the reference rig: the ball-screw table follows commanded trajectories, and a PI
velocity loop in a pre-step hook over the motor reproduces the measured plant (second
paper, eq. 7: Theta_m/Omega_r = (99.16 s + 11919.6) / (s (s^2 + 218.36 s + 11919.6)))."""

from __future__ import annotations

import numpy as np
import pytest

from handbus.firmware_sim.world import World

# eq. 7 as Omega_m/Omega_r = (b1 s + b0) / (s^2 + a1 s + a0)
B1, B0, A1, A0 = 99.16, 11919.6, 218.36, 11919.6


def eq7_step(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact unit-step response of eq. 7: motor velocity and motor angle (partial fractions;
    the poles are real and distinct, -109.18 +- 0.81 1/s)."""
    p = np.roots([1.0, A1, A0])
    assert np.all(np.isreal(p)) and abs(p[0] - p[1]) > 1.0
    p = p.real
    w = np.full_like(t, B0 / A0)
    th = (B0 / A0) * t
    for i in (0, 1):
        r = (B1 * p[i] + B0) / (p[i] * (p[i] - p[1 - i]))  # residue of Omega/s at p_i
        w = w + r * np.exp(p[i] * t)
        th = th + r * (np.exp(p[i] * t) - 1.0) / p[i]
    return w, th


@pytest.mark.parametrize("accel", [0.3, 2.0])
@pytest.mark.parametrize("feedforward", [False, True])
def test_table_follows_constant_acceleration_down(accel, feedforward):
    w = World.reference()
    depth = 0.03
    T = np.sqrt(2 * depth / accel)

    def trajectory(world, dt):
        t = min(world.time + dt, T)
        moving = t < T
        world.set_table_target(-0.5 * accel * t * t, -accel * t if moving else 0.0,
                               -accel if (moving and feedforward) else 0.0)

    w.add_pre_step(trajectory)
    errors = []
    for _ in range(round(T / w.physics_dt)):
        w.step(1)
        t = min(w.time, T)
        errors.append(w.table_position() - (-0.5 * accel * t * t))
    err = np.max(np.abs(errors))
    # kp = 1e6 N/m: the 0.2 kg object sags the table by 2 um; the dynamic part of the error
    # is m a / kp (1.4 um at 2 m/s^2, 0.6 um with the table's acceleration fed forward)
    assert err < (3e-6 if feedforward else 4e-6)
    assert w.table_velocity() == pytest.approx(-accel * T, rel=0.01)
    # the object rode down on the table (fingers open)
    assert w.object_position()[2] == pytest.approx(0.04 - depth, abs=0.2e-3)


def test_table_position_servo_settles_on_target():
    w = World.reference()
    w.set_table_target(0.01)
    w.advance(0.05)
    assert w.table_position() == pytest.approx(0.01, abs=5e-6)  # includes the 0.2 kg object's 2 um sag
    assert abs(w.table_velocity()) < 1e-4


@pytest.mark.parametrize("step", [20.0, -5.0])
def test_pi_velocity_loop_reproduces_eq7(step):
    w = World.reference()
    g = w.grasp_geometry()
    kp, ki = 99.16 * g.J, 11919.6 * g.J  # eq. 7: Kp/J, Ki/J
    state = {"i": 0.0}

    def amplifier(world, dt):  # the servo amplifier's PI velocity loop, at the physics rate
        e = step - world.joint_velocity("motor")
        state["i"] += e * dt
        world.set_joint_torque("motor", kp * e + ki * state["i"])

    w.add_pre_step(amplifier)
    T = 0.1
    t, vel, ang = [0.0], [0.0], [0.0]
    for _ in range(round(T / w.physics_dt)):
        w.step(1)
        t.append(w.time)
        vel.append(w.joint_velocity("motor"))
        ang.append(w.joint_position("motor"))
    t = np.asarray(t)
    w_ref, th_ref = eq7_step(t)
    vel_err = np.max(np.abs(np.asarray(vel) - step * w_ref)) / abs(step)
    ang_err = np.max(np.abs(np.asarray(ang) - step * th_ref)) / abs(step * th_ref[-1])
    assert vel_err < 0.03  # measured 0.94 % at physics_dt = 0.5 ms (first order in dt)
    assert ang_err < 0.03  # measured 0.56 %
    # the fingers (free, not yet at the object) follow through the rack-and-pinion
    assert w.joint_position("finger_left") == pytest.approx(g.k2 * w.joint_position("motor"), abs=1e-9)


def test_motor_with_constant_torque_reaches_tau_over_B():
    w = World.reference()
    g = w.grasp_geometry()
    tau = 0.02
    w.set_joint_torque("motor", tau)
    w.advance(0.1)  # 12 time constants J/B
    assert w.joint_velocity("motor") == pytest.approx(tau / g.B, rel=1e-3)
