"""Set-point generators of the drive firmware: velocity ramp and trapezoidal position profile."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.firmware_sim.cia402.motion_profiles import plan_move, plan_stop, ramp_toward

positions = st.floats(-1e5, 1e5)
velocities = st.floats(-5e4, 5e4)
rates = st.floats(1e3, 1e6)
speeds = st.floats(1e2, 5e4)


def sampled(profile, n=400):
    t = np.linspace(0.0, profile.duration * 1.05 + 1e-3, n)
    pv = np.array([profile.sample(x) for x in t])
    return t, pv[:, 0], pv[:, 1]


@settings(max_examples=200, deadline=None)
@given(p0=positions, v0=velocities, target=positions, vmax=speeds, accel=rates, decel=rates)
def test_plan_move_ends_at_target_within_the_limits(p0, v0, target, vmax, accel, decel):
    profile = plan_move(p0, v0, target, vmax, accel, decel)
    assert profile.sample(0.0) == pytest.approx((p0, v0), abs=1e-6)
    assert profile.sample(profile.duration + 1.0) == (target, 0.0)
    t, p, v = sampled(profile)
    assert np.all(np.abs(v) <= max(vmax, abs(v0)) * (1 + 1e-9) + 1e-9)
    # Closed-form segments: continuous position, and the just-before-the-end sample is close.
    assert profile.sample(profile.duration * (1 - 1e-12))[0] == pytest.approx(target, abs=1e-3 * max(1.0, abs(target - p0)))
    dv = np.diff(v) / np.diff(t)
    assert np.all(np.abs(dv) <= max(accel, decel) * (1 + 1e-6) + 1e-6)


@settings(max_examples=200, deadline=None)
@given(distance=st.floats(1.0, 1e5), vmax=speeds, accel=rates, decel=rates)
def test_plan_move_from_rest_has_the_trapezoid_duration_and_no_overshoot(distance, vmax, accel, decel):
    profile = plan_move(0.0, 0.0, distance, vmax, accel, decel)
    needed = vmax ** 2 / (2 * accel) + vmax ** 2 / (2 * decel)
    if distance >= needed:
        expected = distance / vmax + vmax / (2 * accel) + vmax / (2 * decel)
    else:
        expected = math.sqrt(2 * distance * (accel + decel) / (accel * decel))
    assert profile.duration == pytest.approx(expected, rel=1e-9)
    _, p, v = sampled(profile)
    assert np.all(np.diff(p) >= -1e-9) and np.all(p <= distance + 1e-9) and np.all(v >= -1e-12)


def test_plan_move_brakes_first_when_moving_away_or_too_fast():
    away = plan_move(0.0, -1000.0, 500.0, 2000.0, 1e4, 1e4)
    assert away.segments[0].accel == 1e4 and away.segments[0].duration == pytest.approx(0.1)
    overshoot = plan_move(0.0, 2000.0, 10.0, 2000.0, 1e4, 1e4)   # needs 200 to stop
    _, p, _ = sampled(overshoot)
    assert p.max() == pytest.approx(200.0, rel=1e-3) and overshoot.sample(10.0) == (10.0, 0.0)


def test_plan_stop():
    stop = plan_stop(100.0, -300.0, 600.0)
    assert stop.duration == pytest.approx(0.5) and stop.end == pytest.approx(25.0)


@settings(max_examples=200, deadline=None)
@given(v=velocities, target=velocities, accel=rates, decel=rates, dt=st.floats(1e-5, 1e-2))
def test_ramp_steps_are_bounded_and_never_overshoot(v, target, accel, decel, dt):
    new = ramp_toward(v, target, accel, decel, dt)
    assert abs(new - v) <= max(accel, decel) * dt * (1 + 1e-9)
    assert min(v, target) - 1e-9 <= new <= max(v, target) + 1e-9


def test_ramp_uses_accel_away_from_zero_and_decel_toward_it():
    assert ramp_toward(10.0, 100.0, 50.0, 200.0, 0.1) == pytest.approx(15.0)
    assert ramp_toward(100.0, 10.0, 50.0, 200.0, 0.1) == pytest.approx(80.0)
    # Through zero: 0.05 s of deceleration to 0, then 0.05 s of acceleration the other way.
    assert ramp_toward(10.0, -100.0, 50.0, 200.0, 0.1) == pytest.approx(-2.5)
    assert ramp_toward(-10.0, 100.0, 50.0, 200.0, 0.1) == pytest.approx(2.5)
