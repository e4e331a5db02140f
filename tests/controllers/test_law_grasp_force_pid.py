"""Fourth paper, eqs. 8-12: grasp force along the thumb-to-index direction, PI-D law (eq. 10),
through the velocity-torque transformer (eq. 1) on a velocity-mode finger."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.controllers.laws.grasp_force_pid import (PAPER_KGD, PAPER_KGI, PAPER_KGP, PAPER_KGP_FAST, PAPER_RATE_HZ,
                                              GraspForceController, GraspForcePID, grasp_direction,
                                              grasp_force_along, grasp_torque, tangential_compliance_torque)
from handbus.controllers.laws.velocity_torque import VelocityTorqueTransformer


def test_eq10_by_hand():
    pid = GraspForcePID()
    assert (pid.k_gp, pid.k_gi, pid.k_gd) == (0.1, 1e-5, 0.25)
    pid.reset()
    # dLambda = 4 N, closing at 0.01 m/s, dt 4 ms: 0.1*4 + 1e-5*4*0.004 - 0.25*0.01
    assert pid.update(4.5, 0.5, 0.01, 0.004) == pytest.approx(0.4 + 1.6e-7 - 0.0025)
    assert pid.integral_term == pytest.approx(1.6e-7)


def test_eq9_eq11_eq12_by_hand():
    index, thumb = np.array([0.03, 0.04, 0.0]), np.zeros(3)
    u = grasp_direction(index, thumb)
    assert u == pytest.approx([0.6, 0.8, 0.0])                         # thumb to index
    assert grasp_force_along(u, [3.0, 4.0, 1.0]) == pytest.approx(5.0)
    jacobian = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
    assert grasp_torque(jacobian, u, 2.0) == pytest.approx([-1.2, -3.2])  # -J^T (2 u)
    # Tangential part of f_ext: f - u (u.f), u.f = 0.6 * 1.0.
    f = np.array([1.0, 0.0, 0.5])
    tangential = f - u * 0.6
    assert tangential_compliance_torque(jacobian, u, f, 2.0) == pytest.approx(2.0 * jacobian.T @ tangential)


def test_controller_signs_pressing_and_closing():
    controller = GraspForceController()
    controller.reset()
    jacobian = np.array([[-0.05], [0.0], [0.0]])          # joint closes the index toward the thumb
    out = controller.update(4.5, [0.06, 0, 0], [0, 0, 0], [0.5, 0, 0], [0, 0, 0], jacobian, 0.004)
    assert out.grasp_force == pytest.approx(0.5)          # the object pushes the index back: pressing
    assert out.command_force > 0                          # more force wanted: close
    assert out.torque[0] > 0                              # the closing joint direction
    # Moving toward the thumb is closing: the damping term brakes it.
    closing = controller.update(4.5, [0.06, 0, 0], [0, 0, 0], [0.5, 0, 0], [-0.1, 0, 0], jacobian, 0.004)
    assert closing.command_force == pytest.approx(out.command_force - 0.25 * 0.1, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(error=st.floats(-5, 5), speed=st.floats(-0.1, 0.1), more=st.floats(1e-3, 1.0))
def test_command_rises_with_error_and_falls_with_closing_speed(error, speed, more):
    def command(e, v):
        pid = GraspForcePID()
        pid.reset()
        return pid.update(1.0 + e, 1.0, v, 0.004)
    assert command(error + more, speed) > command(error, speed)
    assert command(error, speed + more) < command(error, speed)


def test_command_limit_without_windup():
    pid = GraspForcePID(k_gp=0.1, k_gi=1.0, k_gd=0.0, command_limit=0.2)
    pid.reset()
    for _ in range(1000):
        assert pid.update(10.0, 0.0, 0.0, 0.004) == 0.2
    assert pid.integral_term <= 0.2
    assert pid.update(0.0, 1.0, 0.0, 0.004) < 0.2


class VelocityModeIndex:
    """A one-joint index finger in numpy: fingertip at x = 0.06 - lever*q m on the line from
    the thumb (the origin), a rigid object behind an F/T sensor at x = 0.05 m (stiffness
    1e4 N/m in series), the joint velocity servo a 5 ms first-order lag, commands applied one
    250 Hz period after they are computed."""

    LEVER, STIFFNESS, SURFACE, LAG = 0.05, 1.0e4, 0.05, 0.005

    def __init__(self, force: float, period: float):
        self.period = period
        self.q = (0.06 - (self.SURFACE - force / self.STIFFNESS)) / self.LEVER
        self.speed = 0.0
        self.pending = 0.0

    @property
    def fingertip(self):
        return np.array([0.06 - self.LEVER * self.q, 0.0, 0.0])

    @property
    def jacobian(self):
        return np.array([[-self.LEVER], [0.0], [0.0]])

    @property
    def external_force(self):
        return np.array([self.STIFFNESS * max(self.SURFACE - self.fingertip[0], 0.0), 0.0, 0.0])

    @property
    def fingertip_velocity(self):
        return self.jacobian[:, 0] * self.speed

    def step(self, velocity_command: float) -> None:
        applied, self.pending = self.pending, velocity_command
        a = math.exp(-self.period / self.LAG)
        self.q += self.period * applied + (self.speed - applied) * self.LAG * (1 - a)
        self.speed = a * self.speed + (1 - a) * applied


#: The transformer of eq. 1 for this finger (ours; the paper gives no J_m, B_m): J_m 2.5e-6
#: kg m^2, B_m 5.24e-5 N m s/rad, N = 100, so J_eff = 0.025 and B_eff = 0.524.
MOTOR_INERTIA, MOTOR_DAMPING, GEAR_RATIO = 2.5e-6, 5.24e-5, 100
#: Desired grasp forces given aperiodically, as in the paper's Fig. 6: (time s, force N).
SCHEDULE = [(0.0, 0.5), (0.5, 4.5), (2.7, 0.5), (4.3, 4.5)]
DURATION = 6.0


def run_schedule(k_gp: float):
    period = 1.0 / PAPER_RATE_HZ
    finger = VelocityModeIndex(0.5, period)
    controller = GraspForceController(GraspForcePID(k_gp, PAPER_KGI, PAPER_KGD))
    transformer = VelocityTorqueTransformer(MOTOR_INERTIA, MOTOR_DAMPING, GEAR_RATIO)
    controller.reset()
    transformer.reset(0.0)
    times, forces = [], []
    for i in range(round(DURATION / period)):
        t = i * period
        desired = [force for start, force in SCHEDULE if start <= t][-1]
        out = controller.update(desired, finger.fingertip, np.zeros(3), finger.external_force,
                                finger.fingertip_velocity, finger.jacobian, period)
        finger.step(transformer.update(out.torque[0], period))
        times.append(t)
        forces.append(out.grasp_force)
    return np.array(times), np.array(forces)


def step_metrics(times, forces, start, end, before, target):
    """Overshoot past the target (N, in the step's direction), time to 90 % of the step and
    time after which the force stays within 2 % of the step from the target (s)."""
    segment = (times >= start) & (times < end)
    t, f = times[segment] - start, forces[segment]
    sign = math.copysign(1.0, target - before)
    overshoot = max(0.0, float(np.max(sign * (f - target))))
    rise = float(t[np.argmax(sign * (f - before) >= 0.9 * abs(target - before))])
    outside = np.nonzero(np.abs(f - target) > 0.02 * abs(target - before))[0]
    settle = float(t[outside[-1] + 1]) if len(outside) else 0.0
    return overshoot, rise, settle


STEPS = [(0.5, 2.7, 0.5, 4.5), (2.7, 4.3, 4.5, 0.5), (4.3, DURATION, 0.5, 4.5)]


def test_kgp_01_reaches_each_step_within_1_s_without_overshoot():
    times, forces = run_schedule(PAPER_KGP)
    for start, end, before, target in STEPS:
        overshoot, _, settle = step_metrics(times, forces, start, end, before, target)
        assert overshoot < 0.0061                # below one F/T count
        assert settle < 1.0


def test_kgp_03_is_faster_with_overshoot():
    slow_times, slow = run_schedule(PAPER_KGP)
    fast_times, fast = run_schedule(PAPER_KGP_FAST)
    for start, end, before, target in STEPS:
        slow_overshoot, slow_rise, _ = step_metrics(slow_times, slow, start, end, before, target)
        fast_overshoot, fast_rise, _ = step_metrics(fast_times, fast, start, end, before, target)
        assert fast_rise < 0.6 * slow_rise
        assert fast_overshoot > 0.05 * abs(target - before)


@pytest.mark.parametrize("kwargs,name", [({"k_gp": -0.1}, "k_gp"), ({"k_gi": -1e-5}, "k_gi"),
                                         ({"k_gd": float("nan")}, "k_gd"), ({"command_limit": 0.0}, "command_limit")])
def test_rejects_bad_gains(kwargs, name):
    with pytest.raises(ValueError, match=name):
        GraspForcePID(**kwargs)


def test_rejects_bad_geometry_and_inputs():
    with pytest.raises(ValueError, match="coincide"):
        grasp_direction([0.01, 0, 0], [0.01, 0, 0])
    with pytest.raises(ValueError, match="jacobian"):
        grasp_torque(np.ones((2, 3)), np.array([1.0, 0, 0]), 1.0)
    with pytest.raises(ValueError, match="external_force"):
        GraspForceController().update(1.0, [0.06, 0, 0], [0, 0, 0], [np.nan, 0, 0], [0, 0, 0], np.ones((3, 1)), 0.004)
    with pytest.raises(ValueError, match="tangential_compliance"):
        GraspForceController(tangential_compliance=-1.0)
