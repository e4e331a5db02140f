"""Fourth paper, eq. 1: q_dot = tau / (J_eff s + B_eff), J_eff = J_m N^2, B_eff = B_m N^2, exact ZOH."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.controllers.laws.velocity_torque import VelocityTorqueTransformer


def test_effective_parameters():
    vt = VelocityTorqueTransformer(motor_inertia=2e-6, motor_damping=5e-5, gear_ratio=100)
    assert vt.effective_inertia == pytest.approx(0.02)
    assert vt.effective_damping == pytest.approx(0.5)


def test_step_by_hand():
    vt = VelocityTorqueTransformer(2e-6, 5e-5, 100)
    vt.reset(0.0)
    # a = exp(-B dt / J) = exp(-0.5 * 0.004 / 0.02) = exp(-0.1); q_dot = (1 - a)/B * tau
    first = vt.update(0.1, 0.004)
    assert first == pytest.approx(0.2 * (1 - math.exp(-0.1)))        # 0.019033 rad/s
    for _ in range(2000):
        last = vt.update(0.1, 0.004)
    assert last == pytest.approx(0.1 / 0.5)                            # tau / B_eff


def test_pure_inertia_integrates():
    vt = VelocityTorqueTransformer(1e-6, 0.0, 10)
    vt.reset(0.0)
    assert vt.update(2e-4, 0.01) == pytest.approx(2e-4 * 0.01 / 1e-4)
    assert vt.update(2e-4, 0.01) == pytest.approx(2 * 2e-4 * 0.01 / 1e-4)


def test_agrees_across_loop_rates():
    # A torque that changes every 4 ms: 250 Hz and 1 kHz give the same velocity every 4 ms.
    torques = np.sin(np.arange(50))
    slow, fast = VelocityTorqueTransformer(2e-6, 5e-5, 100), VelocityTorqueTransformer(2e-6, 5e-5, 100)
    for tau in torques:
        v_slow = slow.update(tau, 0.004)
        for _ in range(4):
            v_fast = fast.update(tau, 0.001)
        assert v_fast == pytest.approx(v_slow, rel=1e-12, abs=1e-15)


@settings(max_examples=50, deadline=None)
@given(velocity=st.floats(-20.0, 20.0), dt=st.floats(1e-4, 0.05))
def test_reset_is_bumpless(velocity, dt):
    vt = VelocityTorqueTransformer(2e-6, 5e-5, 100)
    vt.reset(velocity)
    # The torque that holds this velocity keeps it exactly.
    assert vt.update(vt.effective_damping * velocity, dt) == pytest.approx(velocity, abs=1e-12)


def test_one_state_per_joint():
    vt = VelocityTorqueTransformer([1e-6, 2e-6, 4e-6], 1e-5, [100, 50, 25])
    assert vt.shape == (3,)
    vt.reset([0.0, 1.0, 2.0])
    out = vt.update([0.0, 0.0, 0.0], 0.004)
    b_over_j = 1e-5 / np.array([1e-6, 2e-6, 4e-6])
    assert out == pytest.approx(np.array([0.0, 1.0, 2.0]) * np.exp(-b_over_j * 0.004))
    with pytest.raises(ValueError, match="torque"):
        vt.update([1.0, 2.0], 0.004)


@pytest.mark.parametrize("args,name", [((0.0, 1e-5, 100), "motor_inertia"), ((1e-6, -1e-5, 100), "motor_damping"),
                                       ((1e-6, 1e-5, 0), "gear_ratio"), ((float("nan"), 1e-5, 100), "motor_inertia"),
                                       (([1e-6, 1e-6], 1e-5, [1, 2, 3]), "broadcast")])
def test_rejects_bad_parameters(args, name):
    with pytest.raises(ValueError, match=name):
        VelocityTorqueTransformer(*args)


def test_rejects_bad_inputs():
    vt = VelocityTorqueTransformer(1e-6, 1e-5, 100)
    with pytest.raises(ValueError, match="torque"):
        vt.update(float("nan"), 0.004)
    with pytest.raises(ValueError, match="dt"):
        vt.update(0.1, 0.0)
