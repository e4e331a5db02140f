"""force-step (fourth paper, Fig. 6): both gain sets on the emulated rig through handctl, and
the mapping, the step metrics, the controller and the bad input on their own (no bus)."""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest

from handbus.handctl import main as handctl
from handbus.experiments import force_step as fs
from handbus.experiments.base import ExperimentError
from handbus.controllers.catalog.roles import TwoFingerGripper

REFERENCE_HAND = TwoFingerGripper("gripper", ("ft_left", "ft_right"))

PAPER = fs.EXPERIMENT.resolve({})
REFERENCE = fs.gripper_constants(fs.reference_spec())   # the reference rig file's [gripper]


# -- the experiment, end to end -----------------------------------------------------------
@pytest.mark.timeout(120)
def test_both_gain_sets_reproduce_fig6_on_the_emulated_rig(tmp_path, capsys):
    segment = 1.3   # the shortest the parameter allows: 4.1 x 1.3 s of steps per gain set
    status = handctl.main(["run", "force-step", "--param", "segment_s", str(segment), "--out", str(tmp_path)])
    out = capsys.readouterr().out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    failed = [c for c in metrics["checks"] if not c["passed"]]
    assert status == 0, f"failed checks: {failed}\n{out}"
    assert len(metrics["checks"]) == 8
    png = tmp_path / "force-step.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    assert metrics["simulated_s"] > 2 * sum(fs.HOLDS) * segment

    slow, fast = metrics["metrics"]["k_gp=0.1"], metrics["metrics"]["k_gp=0.3"]
    assert [r["step_N"] for r in slow] == [4.0, -4.0, 4.0]          # 0.5 -> 4.5 -> 0.5 -> 4.5 N
    for up_or_down in slow:
        assert up_or_down["reach_time_s"] < 1.0 and up_or_down["overshoot_pct"] < 2.0
    for up_or_down in fast:
        # the tripled gain: about three times faster, with a clear overshoot (Fig. 6c)
        assert 5.0 < up_or_down["overshoot_pct"] < 25.0
    assert np.mean([r["rise_time_s"] for r in fast]) < 0.5 * np.mean([r["rise_time_s"] for r in slow])
    mapping = metrics["metrics"]["mapping"]
    assert mapping["predicted"]["k_gp=0.1"]["least_damping_ratio"] >= 0.99
    assert mapping["predicted"]["k_gp=0.3"]["least_damping_ratio"] < 0.7
    assert mapping["control_period_s"] == 0.004 and mapping["rig_sync_period_s"] == 0.002


# -- the mapping onto our gripper -----------------------------------------------------------
def test_the_squeezed_amp_follows_at_ki_over_ki_plus_the_finger_springs():
    dc_gain, lag = REFERENCE.squeezed_velocity_servo()
    ki = 11919.6 * REFERENCE.motor_inertia              # eq. 7: Ki / J_m
    springs = 2 * REFERENCE.k2 * REFERENCE.kx           # 0.032 N m per motor radian
    assert dc_gain == pytest.approx(ki / (ki + springs), rel=1e-9)
    assert 0.78 < dc_gain < 0.80 and 0.005 < lag < 0.007


def test_the_transformer_makes_set_1_critical_and_the_motors_own_constants_could_not_overshoot():
    design = fs.design_transformer(REFERENCE, k_gp=0.1, period_s=fs.CONTROL_PERIOD_S)
    gains = dict(k_gi=1e-5, k_gd=0.25, period_s=fs.CONTROL_PERIOD_S)
    set1 = fs.predicted_loop(REFERENCE, design.effective_inertia, design.effective_damping, k_gp=0.1, **gains)
    set2 = fs.predicted_loop(REFERENCE, design.effective_inertia, design.effective_damping, k_gp=0.3, **gains)
    assert set1["least_damping_ratio"] >= 0.99 and set1["stable_with_k_gi"]
    # designed as a double pole p = 4.74 / 0.8 s; the sampled loop with the amp's full dynamics
    # splits it a little (real poles, the slower one up to 30 % slower)
    assert fs.DESIGN_SETTLING_S / 4.74 <= set1["slowest_time_constant_s"] <= 1.3 * fs.DESIGN_SETTLING_S / 4.74
    assert 0.45 < set2["least_damping_ratio"] < 0.7 and set2["stable_with_k_gi"]
    # the transformer is slower than the motor: a virtual inertia above J_m, damping below B_m
    assert design.effective_inertia > 3 * REFERENCE.motor_inertia
    assert design.effective_damping < REFERENCE.motor_damping
    motor = fs.predicted_loop(REFERENCE, REFERENCE.motor_inertia, REFERENCE.motor_damping, k_gp=0.3, **gains)
    assert motor["least_damping_ratio"] >= 0.99         # why J_eff cannot be the motor's own


# -- the step metrics -----------------------------------------------------------------------
def _trace(plan, response) -> fs.Trace:
    trace = fs.Trace(k_gp=0.1)
    t = np.arange(0.0, plan[-1][1], fs.CONTROL_PERIOD_S)
    force = np.full_like(t, plan[0][2])
    for (a, b, target), (_, _, before) in zip(plan[1:], plan[:-1]):
        seg = t >= a
        force[seg] = before + (target - before) * response(t[seg] - a)
    trace.t, trace.measured = list(t), list(force)
    trace.desired = [next(d for a, b, d in plan if x < b) for x in t]
    trace.command_force = [0.0] * len(t)
    return trace


def test_step_metrics_of_a_first_order_response():
    tau = 0.2
    plan = fs.schedule(2.0, 0.5, 4.5)
    responses = fs.step_responses(_trace(plan, lambda s: 1 - np.exp(-s / tau)), plan)
    assert len(responses) == 3
    for r in responses:
        assert r.rise_s == pytest.approx(tau * math.log(9), abs=2 * fs.CONTROL_PERIOD_S)
        assert r.reach_s == pytest.approx(tau * math.log(1 / fs.REACHED_BAND), abs=fs.CONTROL_PERIOD_S)
        assert r.overshoot == 0.0 and r.ripple_n < 1e-3


def test_step_metrics_of_an_underdamped_response():
    zeta, wn = 0.5, 20.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    phase = math.acos(zeta)
    plan = fs.schedule(2.0, 0.5, 4.5)
    step = lambda s: 1 - np.exp(-zeta * wn * s) * np.sin(wd * s + phase) / math.sqrt(1 - zeta ** 2)   # noqa: E731
    responses = fs.step_responses(_trace(plan, step), plan)
    expected = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))      # 16.3 %
    for r in responses:
        assert r.overshoot == pytest.approx(expected, rel=0.02)
    checks, _ = fs.evaluate({0.1: responses, 0.3: responses}, 0.1, 0.3)
    no_overshoot = next(c for c in checks if c.name == "k_gp = 0.1: no overshoot")
    assert not no_overshoot.passed and "16.3" in no_overshoot.measured


# -- the controller, without a bus ----------------------------------------------------------
def _inputs(fz: float, speed: float) -> dict:
    wrench = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])
    return {"ft_left": {"wrench": wrench}, "ft_right": {"wrench": wrench}, "gripper": {"velocity": speed}}


def _controller(desired=4.5, k_gp=0.1) -> fs.GraspForceStep:
    design = fs.design_transformer(REFERENCE, k_gp=0.1, period_s=fs.CONTROL_PERIOD_S)
    return fs.GraspForceStep(REFERENCE, design, k_gp=k_gp, k_gi=1e-5, k_gd=0.25, desired=desired,
                             hand=REFERENCE_HAND)


def test_the_controller_closes_when_short_of_the_desired_force_through_eq9_and_eq1():
    ctl = _controller(desired=4.5)
    ctl.on_activate(_inputs(0.5, 0.0), {})
    command = ctl.update(_inputs(0.5, 0.0), fs.CONTROL_PERIOD_S)["gripper"]
    assert ctl.command_force == pytest.approx(0.1 * 4.0 + 1e-5 * 4.0 * fs.CONTROL_PERIOD_S)
    assert ctl.torque == pytest.approx(2 * REFERENCE.k2 * ctl.command_force)      # eq. 9, both fingertips
    j, b = ctl.design.effective_inertia, ctl.design.effective_damping
    assert command == pytest.approx(-math.expm1(-b * fs.CONTROL_PERIOD_S / j) / b * ctl.torque)   # eq. 1, ZOH
    assert command > 0      # closing
    ctl.desired = 0.5
    for _ in range(200):
        command = ctl.update(_inputs(4.5, 0.0), fs.CONTROL_PERIOD_S)["gripper"]
    assert command < 0      # opening toward the lower force


def test_the_controller_starts_from_the_measured_speed():
    ctl = _controller(desired=2.0)
    ctl.on_activate(_inputs(2.0, 0.3), {})
    command = ctl.update(_inputs(2.0, 0.3), fs.CONTROL_PERIOD_S)["gripper"]
    decay = math.exp(-ctl.design.effective_damping * fs.CONTROL_PERIOD_S / ctl.design.effective_inertia)
    # on target: only the damping term acts; the command continues from 0.3 rad/s, no jump to 0
    assert command == pytest.approx(0.3 * decay, rel=0.01)


def test_the_decimated_ticker_steps_the_rig_every_sync_of_the_control_period():
    class FakeRig:
        period_s = 0.002
        steps = 0

        async def step(self):
            FakeRig.steps += 1

    ticker = fs.decimated_ticker(FakeRig(), 0.004)
    assert ticker.period_s == pytest.approx(0.004)
    asyncio.run(ticker.tick())
    assert FakeRig.steps == 2
    with pytest.raises(ExperimentError, match="whole number"):
        fs.decimated_ticker(FakeRig(), 0.003)


# -- bad input, refused before anything moves -------------------------------------------------
@pytest.mark.parametrize("given, words", [
    ({"force_low": "5"}, ["force_low", "force_high"]),
    ({"k_gp": "0.4"}, ["k_gp", "k_gp_fast"]),
    ({"k_gp_fast": "40"}, ["k_gp_fast 40", "unstable"]),
    ({"segment_s": "0.5"}, ["segment_s", ">= 1.3"]),
    ({"k_gi": "-1"}, ["k_gi", ">= 0"]),
])
def test_bad_parameters_are_refused_with_the_reason(given, words):
    with pytest.raises(ValueError) as exc:
        fs.EXPERIMENT.resolve(given)
    for word in words:
        assert word in str(exc.value)


def test_the_papers_gains_are_the_defaults():
    assert (PAPER["k_gp"], PAPER["k_gp_fast"], PAPER["k_gi"], PAPER["k_gd"]) == (0.1, 0.3, 1e-5, 0.25)
    assert (PAPER["force_low"], PAPER["force_high"]) == (0.5, 4.5)
