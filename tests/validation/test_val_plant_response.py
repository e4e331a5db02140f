"""Section 5, experiment 1: the gripper drive's velocity step through the drivers vs eq. 7."""

from __future__ import annotations

import numpy as np

from handbus.rig_validation import eq7, plant_response


def test_eq7_closed_form_solves_the_papers_differential_equation():
    # eq. 7 as an ODE, w'' + 218.36 w' + 11919.6 w = 99.16 r' + 11919.6 r, integrated by RK4
    # for a step r = W at t = 0 (r' is an impulse: w(0+) = 0, w'(0+) = 99.16 W).
    W, dt, n = 5.0, 1e-5, 20_000  # 0.2 s

    def f(x):
        w, dw, _ = x
        return np.array([dw, eq7.B0 * W - eq7.A1 * dw - eq7.A0 * w, w])

    x = np.array([0.0, eq7.B1 * W, 0.0])
    numeric = [x]
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        numeric.append(x)
    numeric = np.asarray(numeric)[::1000]
    omega, theta = eq7.step_response(np.arange(len(numeric)) * 1000 * dt, W)
    assert np.max(np.abs(omega - numeric[:, 0])) < 1e-9
    assert np.max(np.abs(theta - numeric[:, 2])) < 1e-9
    assert abs(omega[-1] - W) < 1e-6 and eq7.dc_gain() == 1.0


def test_velocity_step_follows_eq7(tmp_path):
    result = plant_response.run(tmp_path)
    failed = [c.describe() for c in result.checks if not c.passed]
    assert not failed, "\n".join(failed)
    assert len(result.checks) == 4
    assert result.figures == [tmp_path / "plant_response.png"]
    assert result.figures[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the alignment the checks rely on is the right one: a model one period late is worse
    n = result.numbers
    assert n["max_velocity_error_one_period_late_model_rad_s"] > 5 * n["max_velocity_error_rad_s"]
