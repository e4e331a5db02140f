"""Third paper, eqs. 1-4: the disturbance observer on a numpy joint J q'' = tau + d."""

import math

import numpy as np
import pytest

from handbus.controllers.laws.paper3_disturbance_observer import (PseudoDifferentiator,
                                                          RobustAccelerationController,
                                                          stuck_ramp_rate)

J = 1e-3          # kg m^2
PERIOD = 0.25e-3  # the paper's 0.25 ms


def run_joint(law, *, inertia=J, disturbance, steps, acceleration_ref=lambda k, q, w: 0.0,
              delay=0):
    """Exact ZOH integration of J q'' = tau + d(k); the torque acts `delay` ticks late."""
    q = w = 0.0
    pending = [0.0] * delay
    log = []
    for k in range(steps):
        tau = float(law.update(w, acceleration_ref(k, q, w), PERIOD)[0])
        pending.append(tau)
        applied = pending.pop(0)
        acc = (applied + disturbance(k)) / inertia
        log.append((q, w, acc, tau))
        q += w * PERIOD + 0.5 * acc * PERIOD ** 2
        w += acc * PERIOD
    return np.array(log)


@pytest.mark.parametrize("g_dis", [120.0, 140.0, 160.0])
def test_step_disturbance_decays_with_time_constant_one_over_g_dis(g_dis):
    law = RobustAccelerationController([J], g_dis)
    law.reset([0.0])
    d = 0.05  # N m, a step at tick 40 (gravity of a loaded link, say)
    log = run_joint(law, disturbance=lambda k: d if k >= 40 else 0.0, steps=600)
    acc = log[40:, 2]
    t = np.arange(acc.size) * PERIOD
    window = (acc < 0.8 * acc[0]) & (acc > 0.05 * acc[0])
    slope = np.polyfit(t[window], np.log(acc[window]), 1)[0]
    assert -1.0 / slope == pytest.approx(1.0 / g_dis, rel=0.01)
    # the residual acceleration integrates to d / (J g_dis): the velocity the step leaves
    assert log[-1, 1] == pytest.approx(d / (J * g_dis), rel=0.03)
    # and the estimate has converged on the disturbance (eq. 1's sign: load opposes)
    assert law.disturbance_estimate[0] == pytest.approx(-d, rel=1e-3)


def test_rejects_disturbance_with_wrong_nominal_inertia_and_a_command_delay():
    # J = 1.5 J_n and the lock-step one-tick delay: the estimate pairs the velocity change
    # with the torque that really acted, so the step is still rejected completely.
    law = RobustAccelerationController([J / 1.5], 140.0, command_delay=1)
    law.reset([0.0])
    d = -0.03
    log = run_joint(law, disturbance=lambda k: d, steps=2000, delay=1)
    assert abs(log[-1, 2]) < 1e-6 * abs(d / J)
    assert law.disturbance_estimate[0] == pytest.approx(-d, rel=1e-4)


def test_follows_acceleration_reference_as_a_nominal_inertia():
    # With Coulomb friction and gravity on the joint, a PD outer loop on a_ref converges on
    # its target: what the DOB does for the modes above it.
    law = RobustAccelerationController([J], 140.0)
    law.reset([0.0])
    target = 0.2
    q = w = 0.0
    for _ in range(8000):
        tau = float(law.update(w, 400.0 * (target - q) - 40.0 * w, PERIOD)[0])
        friction = -0.02 * np.sign(w)
        acc = (tau + friction - 0.04) / J      # Coulomb friction + a constant gravity torque
        q += w * PERIOD + 0.5 * acc * PERIOD ** 2
        w += acc * PERIOD
    assert q == pytest.approx(target, abs=1e-4)


def test_reset_starts_from_the_applied_torque():
    law = RobustAccelerationController([J, 2 * J], 140.0)
    law.reset([0.0, 0.0], torque=[0.2, -0.1])
    assert law.update([0.0, 0.0], [0.0, 0.0], PERIOD) == pytest.approx([0.2, -0.1])


def test_torque_limit_does_not_wind_the_estimate_up():
    law = RobustAccelerationController([J], 140.0, torque_limit=0.05)
    law.reset([0.0])
    d = 0.1   # twice what the drive may give
    log = run_joint(law, disturbance=lambda k: d, steps=400)
    assert np.max(np.abs(log[:, 3])) <= 0.05 + 1e-12
    assert law.disturbance_estimate[0] == pytest.approx(-d, rel=1e-3)


def test_update_period_enters_the_filter_pole():
    # One tick from rest with a torque already applied and no motion: the estimate moves
    # by (1 - exp(-g dt)) of the way to it, dt as passed.
    for dt in (0.25e-3, 1e-3):
        law = RobustAccelerationController([J], 140.0)
        law.reset([0.0], torque=0.0)
        law._issued[0][:] = 0.1   # noqa: SLF001 - the torque applied over the last period
        law.update([0.0], [0.0], dt)
        assert law.disturbance_estimate[0] == pytest.approx(0.1 * (1 - math.exp(-140.0 * dt)))


def run_stuck_joint(law, *, friction, acceleration_ref, steps, dt):
    """A joint held by ideal Coulomb stiction (|applied| <= friction: no motion at all) fed a
    constant a_ref: the commands the law issues while it stays stuck, and the tick it breaks away."""
    law.reset([0.0])
    commands = []
    for k in range(steps):
        tau = float(law.update([0.0], [acceleration_ref], dt)[0])
        commands.append(tau)
        if abs(tau) > friction:
            return np.array(commands), k
    return np.array(commands), None


@pytest.mark.parametrize("dt", [0.25e-3, 9e-3])
def test_on_a_stuck_joint_the_command_ramps_at_the_integral_gain(dt):
    # The continuous eqs. 2-4 in the loop: tau_dis_hat' = g_dis J_n (a_ref - omega'); with the
    # joint stuck (omega' = 0) the command ramps at g_dis J_n a_ref. "integral" keeps that at
    # any period; "lowpass" (exact pole map) ramps at (1 - exp(-g dt))/dt, 79.6 1/s at 9 ms.
    g, a_ref = 140.0, 10.0           # J_n a_ref = 0.01 N m: far below the 0.08 N m friction
    for form, rate in (("integral", g), ("lowpass", (1.0 - math.exp(-g * dt)) / dt)):
        law = RobustAccelerationController([J], g, discretisation=form)
        commands, _ = run_stuck_joint(law, friction=1.0, acceleration_ref=a_ref, steps=50, dt=dt)
        assert np.diff(commands) / dt == pytest.approx(rate * J * a_ref, rel=1e-9)
        assert stuck_ramp_rate(g, dt, form) == pytest.approx(rate)
    assert stuck_ramp_rate(g, 0.25e-3, "lowpass") == pytest.approx(137.6, abs=0.1)   # the paper's rate
    assert stuck_ramp_rate(g, 9e-3, "lowpass") == pytest.approx(79.6, abs=0.1)        # 43 % slower


def test_breakaway_from_gear_friction_takes_the_papers_time_only_with_the_integral_form():
    # 0.08 N m of stiction (Table I) and J_n a_ref = 0.02 N m: the command must grow by 0.06 N m.
    # At the paper's 0.25 ms both forms take 0.06/(0.02 g) = 21 ms; at 9 ms only "integral" does.
    g, friction, a_ref = 140.0, 0.08, 20.0
    expected = (friction - J * a_ref) / (J * a_ref * g)
    times = {}
    for dt in (0.25e-3, 9e-3):
        for form in ("integral", "lowpass"):
            law = RobustAccelerationController([J], g, discretisation=form)
            _, k = run_stuck_joint(law, friction=friction, acceleration_ref=a_ref, steps=4000, dt=dt)
            times[dt, form] = k * dt
    assert times[0.25e-3, "integral"] == pytest.approx(expected, abs=0.25e-3)
    assert times[0.25e-3, "lowpass"] == pytest.approx(expected, abs=1e-3)    # 137.6 1/s: 2 % slower
    assert times[9e-3, "integral"] == pytest.approx(expected, abs=9e-3)
    assert times[9e-3, "lowpass"] >= 1.6 * expected            # the exact pole map stalls longer


def test_integral_form_rejects_a_step_disturbance_and_refuses_g_dis_dt_of_2():
    dt = 9e-3
    law = RobustAccelerationController([J], 140.0, discretisation="integral")
    law.reset([0.0])
    d = 0.05
    w = 0.0
    for _ in range(60):
        tau = float(law.update([w], [0.0], dt)[0])
        w += (tau + d) / J * dt
    assert law.disturbance_estimate[0] == pytest.approx(-d, rel=1e-9)
    with pytest.raises(ValueError, match="g_dis \\* dt < 2"):
        RobustAccelerationController([J], 230.0, discretisation="integral").update([0.0], [0.0], dt)
    with pytest.raises(ValueError, match="discretisation"):
        RobustAccelerationController([J], 140.0, discretisation="tustin")


def test_pseudo_differentiator_converges_on_a_ramp():
    diff = PseudoDifferentiator(g_pd=2000.0)
    diff.reset([0.0])
    for k in range(1, 400):
        w = diff.update([0.5 * k * PERIOD], PERIOD)
    assert w[0] == pytest.approx(0.5, rel=1e-6)


@pytest.mark.parametrize("kwargs, name", [
    (dict(nominal_inertia=[J], g_dis=0.0), "g_dis"),
    (dict(nominal_inertia=[J], g_dis=-140.0), "g_dis"),
    (dict(nominal_inertia=[J], g_dis=float("nan")), "g_dis"),
    (dict(nominal_inertia=[-J], g_dis=140.0), "nominal_inertia"),
    (dict(nominal_inertia=[float("nan")], g_dis=140.0), "nominal_inertia"),
    (dict(nominal_inertia=[J], g_dis=140.0, torque_limit=-1.0), "torque_limit"),
    (dict(nominal_inertia=[J], g_dis=140.0, command_delay=-1), "command_delay"),
])
def test_bad_parameters_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        RobustAccelerationController(**kwargs)


def test_bad_update_inputs_are_named():
    law = RobustAccelerationController([J], 140.0)
    with pytest.raises(ValueError, match="dt"):
        law.update([0.0], [0.0], 0.0)
    with pytest.raises(ValueError, match="acceleration_ref"):
        law.update([0.0], [float("nan")], PERIOD)
    with pytest.raises(ValueError, match="g_pd"):
        PseudoDifferentiator(g_pd=0.0)
