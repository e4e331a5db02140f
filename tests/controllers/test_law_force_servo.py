"""First paper, Fig. 7: the PI force servo over a velocity-mode amp, and its critically damped gains."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.controllers.laws.force_servo import (EQ7_LAG_TAU, PAPER_KP, REFERENCE_RIG_PLANT, ForceServoPI,
                                          ForceServoPlant, critical_proportional_gain,
                                          critically_damped_gains)


class VelocityModeGripper:
    """Fig. 7's plant in numpy: commanded speed -> k1/(tau s + 1) -> shaft speed -> integral ->
    x = k2 theta -> F = kx x, integrated exactly for a command held over each period, the
    command applied one period after it was computed (the lock-step SYNC cycle).
    ``speed_offset`` (rad/s) stands for friction in the amp: a constant velocity error."""

    def __init__(self, plant: ForceServoPlant, period: float, force: float, speed_offset: float = 0.0):
        self.plant, self.period, self.offset = plant, period, speed_offset
        self.speed = 0.0
        self.angle = force / (plant.k2 * plant.kx)
        self.pending = 0.0

    @property
    def force(self) -> float:
        return self.plant.k2 * self.plant.kx * self.angle

    def step(self, command: float) -> None:
        applied, self.pending = self.pending + self.offset, command
        tau, k1, T = self.plant.tau, self.plant.k1, self.period
        a = math.exp(-T / tau)
        self.angle += tau * (1 - a) * self.speed + k1 * (T - tau * (1 - a)) * applied
        self.speed = a * self.speed + k1 * (1 - a) * applied


def run_step(servo: ForceServoPI, period: float, start: float, target: float, seconds: float,
             speed_offset: float = 0.0) -> np.ndarray:
    rig = VelocityModeGripper(REFERENCE_RIG_PLANT, period, start, speed_offset)
    servo.reset(rig.force)
    forces = []
    for _ in range(round(seconds / period)):
        rig.step(servo.update(target, rig.force, period))
        forces.append(rig.force)
    return np.array(forces)


def test_eq7_equivalent_lag_and_reference_rig_plant():
    assert EQ7_LAG_TAU == pytest.approx(0.0100, abs=1e-5)
    assert REFERENCE_RIG_PLANT.loop_gain == pytest.approx(80.0)          # second paper's Kx
    # Same mean delay as eq. 7's velocity loop: its impulse response's first moment,
    # d/ds of -ln H(s) at 0 = a1/a0 - b1/b0 for H = (b1 s + b0)/(s^2 + a1 s + a0).
    assert 218.36 / 11919.6 - 99.16 / 11919.6 == pytest.approx(EQ7_LAG_TAU)


def test_critical_proportional_gain_gives_a_double_root():
    kp = critical_proportional_gain(REFERENCE_RIG_PLANT)
    assert kp == pytest.approx(1 / (4 * 0.0100003 * 80), rel=1e-4)           # 0.3125
    roots = np.roots([REFERENCE_RIG_PLANT.tau, 1.0, REFERENCE_RIG_PLANT.loop_gain * kp])
    assert roots[0] == pytest.approx(roots[1], abs=1e-3)
    assert roots.real == pytest.approx([-50.0, -50.0], rel=1e-3)
    assert PAPER_KP < kp                      # the second paper's 0.25: a little overdamped


def test_critically_damped_gains_give_a_triple_root():
    plant = ForceServoPlant(tau=0.02, k1=2.0, k2=1e-4, kx=2e5)       # G = 40 N/rad
    gains = critically_damped_gains(plant)
    assert gains.kp == pytest.approx(1 / (3 * 0.02 * 40))
    assert gains.ki == pytest.approx(1 / (27 * 0.02 ** 2 * 40))
    assert gains.setpoint_weight == pytest.approx(1 / 3)
    roots = np.roots([plant.tau, 1.0, 40 * gains.kp, 40 * gains.ki])
    assert np.abs(roots - (-1 / (3 * 0.02))).max() < 0.05       # a triple root splits as eps^(1/3)


def test_sampled_design_adds_hold_and_delay_to_the_lag():
    at_2ms = critically_damped_gains(REFERENCE_RIG_PLANT, period=0.002)
    stretched = ForceServoPlant(EQ7_LAG_TAU + 1.5 * 0.002, 1.0, 2.0e-4, 4.0e5)
    assert at_2ms == pytest.approx(tuple(critically_damped_gains(stretched)))


def test_pi_update_by_hand():
    servo = ForceServoPI(kp=0.5, ki=2.0)
    servo.reset(1.0)
    # e = 1 N: P = 0.5 * 1, I = 2 * 1 * 0.01 = 0.02
    assert servo.update(2.0, 1.0, 0.01) == pytest.approx(0.52)
    assert servo.update(2.0, 1.5, 0.01) == pytest.approx(0.25 + 0.02 + 0.01)
    weighted = ForceServoPI(kp=0.5, ki=2.0, setpoint_weight=0.0)
    weighted.reset(1.0)          # integral placed at kp * F = 0.5 so the command starts at 0
    assert weighted.update(2.0, 1.0, 0.01) == pytest.approx(0.5 * (0.0 - 1.0) + 0.5 + 0.02)


@settings(max_examples=60, deadline=None)
@given(force=st.floats(0.0, 20.0), command=st.floats(-50.0, 50.0), b=st.floats(0.0, 1.0))
def test_reset_is_bumpless(force, command, b):
    servo = ForceServoPI(kp=0.4, ki=3.0, setpoint_weight=b)
    servo.reset(force, command)
    assert servo.update(force, force, 0.002) == pytest.approx(command, abs=1e-9)


def test_output_limit_without_windup():
    servo = ForceServoPI(kp=1.0, ki=10.0, output_limit=2.0)
    servo.reset(0.0)
    for _ in range(500):                                   # long saturation at +2 rad/s
        assert servo.update(10.0, 0.0, 0.01) == 2.0
    assert servo.integral_term <= 2.0 + 1e-12              # held near the limit, not wound up
    # The error reverses: the command leaves the limit at once.
    assert servo.update(0.0, 1.0, 0.01) < 2.0


@pytest.mark.parametrize("period", [0.002, 0.010])
def test_step_without_overshoot_near_critical_damping(period):
    servo = ForceServoPI.critically_damped(REFERENCE_RIG_PLANT, period=period)
    forces = run_step(servo, period, start=1.0, target=3.0, seconds=1.0)
    assert forces.max() <= 3.0 + 0.01                     # no overshoot beyond 0.5 % of the step
    # p^2/(s+p)^2 reaches 98 % at p t = 5.83, p = 1/(3 tau'), tau' = tau + 1.5 T.
    expected = 5.83 * 3 * (EQ7_LAG_TAU + 1.5 * period)
    settled = np.argmax(np.abs(forces - 3.0) < 0.02 * 2.0) * period
    assert 0.8 * expected < settled < 1.2 * expected
    assert abs(forces[-1] - 3.0) < 1e-3


def test_textbook_pi_with_the_same_gains_overshoots():
    gains = critically_damped_gains(REFERENCE_RIG_PLANT, period=0.002)
    servo = ForceServoPI(gains.kp, gains.ki, setpoint_weight=1.0)
    forces = run_step(servo, 0.002, start=1.0, target=3.0, seconds=1.0)
    assert forces.max() > 3.0 + 0.1 * 2.0                 # the PI zero at -p/3 overshoots


def test_integral_removes_the_friction_error_that_p_alone_leaves():
    offset = -0.5                                           # rad/s lost in the amp
    p_only = run_step(ForceServoPI(PAPER_KP, 0.0), 0.002, 1.0, 3.0, 2.0, offset)
    pi = run_step(ForceServoPI.critically_damped(REFERENCE_RIG_PLANT, 0.002), 0.002, 1.0, 3.0, 2.0, offset)
    assert p_only[-1] == pytest.approx(3.0 + offset / PAPER_KP, abs=1e-3)   # 1.0 N short
    assert abs(pi[-1] - 3.0) < 1e-3


@pytest.mark.parametrize("kwargs,name", [
    ({"kp": -0.1, "ki": 1.0}, "kp"), ({"kp": 0.1, "ki": -1.0}, "ki"),
    ({"kp": float("nan"), "ki": 1.0}, "kp"), ({"kp": 0.1, "ki": 1.0, "setpoint_weight": 1.5}, "setpoint_weight"),
    ({"kp": 0.1, "ki": 1.0, "output_limit": 0.0}, "output_limit"),
    ({"kp": 0.1, "ki": 1.0, "output_limit": float("nan")}, "output_limit"),
])
def test_rejects_bad_gains(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ForceServoPI(**kwargs)


@pytest.mark.parametrize("field", ["tau", "k1", "k2", "kx"])
def test_rejects_bad_plant(field):
    values = {"tau": 0.01, "k1": 1.0, "k2": 2e-4, "kx": 4e5, field: 0.0}
    with pytest.raises(ValueError, match=field):
        ForceServoPlant(**values)


def test_rejects_bad_inputs():
    servo = ForceServoPI(0.3, 2.0)
    with pytest.raises(ValueError, match="measured_force"):
        servo.update(1.0, float("nan"), 0.002)
    with pytest.raises(ValueError, match="dt"):
        servo.update(1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="output_limit"):
        ForceServoPI(0.3, 2.0, output_limit=1.0).reset(0.0, command=5.0)
