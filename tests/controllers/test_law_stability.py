"""Stability checks: the sampled loops' poles against hand derivations and simulations, and
the rejection of gains that are not stable."""

import math

import numpy as np
import pytest

from handbus.controllers.laws.force_servo import REFERENCE_RIG_PLANT, ForceServoPlant, critically_damped_gains
from handbus.controllers.laws.grasp_force_pid import PAPER_KGD, PAPER_KGI, PAPER_KGP, PAPER_KGP_FAST
from handbus.controllers.laws.stability import (GraspAxisPlant, UnstableGainsError, check_force_servo,
                                        check_grasp_force_pid, force_servo_poles, grasp_pid_poles)

# The test finger of test_law_grasp_force_pid: J_eff 0.025, B_eff 0.524, 1e4 N/m, 0.05 m/rad, 5 ms lag.
FINGER = GraspAxisPlant(contact_stiffness=1.0e4, lever=0.05, velocity_lag=0.005)
J_EFF, B_EFF = 0.025, 0.524


def test_p_only_poles_match_the_hand_derived_characteristic_polynomial():
    # ZOH of G/(s (tau s + 1)): (b1 z + b0) / ((z - 1)(z - a)), b1 = G(T - tau(1-a)),
    # b0 = G(tau(1-a) - a T); with no delay the loop is (z-1)(z-a) + kp (b1 z + b0).
    plant, kp, T = REFERENCE_RIG_PLANT, 0.25, 0.002
    G, tau = plant.loop_gain, plant.tau
    a = math.exp(-T / tau)
    b1, b0 = G * (T - tau * (1 - a)), G * (tau * (1 - a) - a * T)
    expected = np.roots([1.0, -(1 + a) + kp * b1, a + kp * b0])
    got = force_servo_poles(kp, 0.0, T, plant, delay_samples=0).poles
    assert sorted(got, key=lambda z: (z.real, z.imag)) == pytest.approx(sorted(expected, key=lambda z: (z.real, z.imag)))
    # One period of delay multiplies the loop by 1/z: z (z-1)(z-a) + kp (b1 z + b0).
    delayed = np.roots([1.0, -(1 + a), a + kp * b1, kp * b0])
    got = force_servo_poles(kp, 0.0, T, plant, delay_samples=1).poles
    assert sorted(got, key=lambda z: (z.real, z.imag)) == pytest.approx(sorted(delayed, key=lambda z: (z.real, z.imag)))


def test_poles_predict_how_fast_a_simulated_loop_decays():
    # Simulate the delayed P loop from an offset and compare the late decay per sample with
    # the largest pole's magnitude.
    plant, kp, T = REFERENCE_RIG_PLANT, 0.25, 0.002
    a = math.exp(-T / plant.tau)
    speed, angle, pending, forces = 0.0, 1.0 / plant.loop_gain, 0.0, []
    for _ in range(400):
        command = kp * (0.0 - plant.loop_gain * angle)
        applied, pending = pending, command
        angle += plant.tau * (1 - a) * speed + (T - plant.tau * (1 - a)) * applied
        speed = a * speed + (1 - a) * applied
        forces.append(plant.loop_gain * angle)
    ratio = (abs(forces[399]) / abs(forces[299])) ** (1 / 100)
    assert ratio == pytest.approx(force_servo_poles(kp, 0.0, T, plant).spectral_radius, rel=1e-6)


@pytest.mark.parametrize("period", [0.001, 0.002, 0.004, 0.010])
def test_critically_damped_gains_pass_with_near_real_dominant_poles(period):
    gains = critically_damped_gains(REFERENCE_RIG_PLANT, period=period)
    poles = check_force_servo(gains.kp, gains.ki, period, REFERENCE_RIG_PLANT)
    dominant = poles.poles[np.abs(poles.poles) > 0.5]
    assert np.all(np.abs(dominant.imag) < 0.02 * np.abs(dominant))


def test_high_gain_is_rejected_with_the_numbers():
    with pytest.raises(UnstableGainsError, match=r"kp=5.*\|z\| = 1\.01.*Critically damped gains for this plant and period: kp=0\.3205"):
        check_force_servo(5.0, 0.0, 0.002, REFERENCE_RIG_PLANT)
    with pytest.raises(ValueError):          # an UnstableGainsError is a ValueError too
        check_force_servo(5.0, 0.0, 0.002, REFERENCE_RIG_PLANT)


def test_margin_and_damping_requirements():
    gains = critically_damped_gains(REFERENCE_RIG_PLANT)            # designed without the delay
    poles = check_force_servo(gains.kp, gains.ki, 0.010, REFERENCE_RIG_PLANT)
    assert poles.stable
    assert min(poles.damping_ratios) < 0.4                           # underdamped at 10 ms
    with pytest.raises(UnstableGainsError, match="zeta"):
        check_force_servo(gains.kp, gains.ki, 0.010, REFERENCE_RIG_PLANT, min_damping=0.5)
    with pytest.raises(UnstableGainsError, match="must be <"):
        check_force_servo(gains.kp, gains.ki, 0.010, REFERENCE_RIG_PLANT, margin=0.2)


def test_unused_integrator_is_not_a_pole():
    poles = force_servo_poles(0.25, 0.0, 0.002, REFERENCE_RIG_PLANT)
    assert len(poles.poles) == 3 and poles.stable


def test_grasp_pid_paper_gains_stable_and_high_gain_rejected():
    slow = check_grasp_force_pid(PAPER_KGP, PAPER_KGI, PAPER_KGD, 0.004, J_EFF, B_EFF, FINGER)
    fast = check_grasp_force_pid(PAPER_KGP_FAST, PAPER_KGI, PAPER_KGD, 0.004, J_EFF, B_EFF, FINGER)
    # k_gp = 0.1 is overdamped, 0.3 oscillates (the overshoot of the paper's Fig. 6c).
    assert np.all(np.abs(slow.poles.imag) < 1e-9)
    assert np.max(np.abs(fast.poles.imag)) > 0.01
    with pytest.raises(UnstableGainsError, match="k_gp=3"):
        check_grasp_force_pid(3.0, PAPER_KGI, PAPER_KGD, 0.004, J_EFF, B_EFF, FINGER)


def test_grasp_pid_poles_match_the_continuous_loop_at_a_fast_rate():
    # Ideal velocity servo, no delay, k_gi = 0: J q'' + (B + k_gd l^2) q' + k_gp k l^2 q = 0.
    plant = GraspAxisPlant(1.0e4, 0.05, 0.0)
    T = 1e-5
    poles = grasp_pid_poles(0.1, 0.0, 0.25, T, J_EFF, B_EFF, plant, delay_samples=0).poles
    s = np.log(poles[np.abs(poles) > 0.5].astype(complex)) / T
    expected = np.roots([J_EFF, B_EFF + 0.25 * 0.05 ** 2, 0.1 * 1.0e4 * 0.05 ** 2])
    assert sorted(s.real) == pytest.approx(sorted(expected.real), rel=1e-3)


@pytest.mark.parametrize("call,name", [
    (lambda: force_servo_poles(-0.1, 0.0, 0.002, REFERENCE_RIG_PLANT), "kp"),
    (lambda: force_servo_poles(0.1, 0.0, 0.0, REFERENCE_RIG_PLANT), "period"),
    (lambda: force_servo_poles(0.1, 0.0, 0.002, REFERENCE_RIG_PLANT, delay_samples=-1), "delay_samples"),
    (lambda: grasp_pid_poles(0.1, 0.0, 0.25, 0.004, 0.0, 0.5, FINGER), "effective_inertia"),
    (lambda: GraspAxisPlant(contact_stiffness=0.0, lever=0.05), "contact_stiffness"),
    (lambda: check_force_servo(0.1, 0.0, 0.002, REFERENCE_RIG_PLANT, margin=2.0), "margin"),
    (lambda: ForceServoPlant(tau=float("nan"), k1=1, k2=1, kx=1), "tau"),
])
def test_rejects_bad_arguments(call, name):
    with pytest.raises(ValueError, match=name):
        call()
