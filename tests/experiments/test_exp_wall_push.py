"""wall-push (third paper, Figs. 9-10): the thumb of the emulated three-finger hand through
handctl, once (both runs: the proposed modes and the position-control comparison), and the
parts that need no bus: the step fit, the schedule, the bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from handbus.handctl import main as handctl
from handbus.experiments import wall_push as wp
from handbus.firmware_sim.world import HandWorld

PAPER = wp.EXPERIMENT.resolve({})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("wall-push")
    status = handctl.main(["run", "wall-push", "--out", str(out)])
    return status, out, json.loads((out / "metrics.json").read_text())


# -- the experiment, end to end -----------------------------------------------------------
@pytest.mark.timeout(600)
def test_every_check_passes_and_the_figure_is_written(run):
    status, out, metrics = run
    failed = [c for c in metrics["checks"] if not c["passed"]]
    assert status == 0, f"failed checks: {failed}"
    assert len(metrics["checks"]) == 9
    tau_check = next(c for c in metrics["checks"] if c["name"].startswith("force step time constant on the 1 Mbit/s"))
    assert "without gear friction" in tau_check["measured"] and "21-39 ms" in tau_check["expected"]
    reference_check = next(c for c in metrics["checks"] if "direct bus" in c["name"])
    assert "30 ms +-30 %" in reference_check["expected"] and "10000 N/m fingertip" in reference_check["measured"]
    png = out / "wall-push.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 60_000
    assert metrics["figure"] == "wall-push.png"
    # the proposed run and the reference are the paper's 10 s, the comparison to past its 5.5 s switch
    assert metrics["simulated_s"] > 2 * wp.END_S + wp.COMPARISON_END_S


@pytest.mark.timeout(600)
def test_impact_is_small_against_position_control_and_contact_is_at_3_s(run):
    m = run[2]["metrics"]
    impact = m["impact_peak_N"]
    assert impact["proposed"] <= 1.5 * PAPER["f_max"]
    assert impact["position_control"] > 2.0 * impact["proposed"]
    # the F/T board through CAN and the world's contact force agree on both peaks
    assert impact["proposed"] == pytest.approx(impact["proposed_world_truth"], abs=0.05)
    assert impact["position_control"] == pytest.approx(impact["position_control_world_truth"], abs=0.05)
    for which in ("proposed", "position_control"):
        assert abs(m["first_contact_s"][which] - wp.COLLISION_S) < 0.15


@pytest.mark.timeout(600)
def test_force_tracking_and_the_step_time_constant(run):
    m = run[2]["metrics"]
    assert m["force_constrained_mean_N"] == pytest.approx(PAPER["f_max"], rel=0.05)
    assert m["force_mode_mean_N"] == pytest.approx(PAPER["f_step"], rel=0.05)
    step = m["force_step"]
    lo, hi = (b * wp.PAPER_TIME_CONSTANT_S for b in wp.TIME_CONSTANT_BAND)
    assert (lo, hi) == (pytest.approx(0.020), pytest.approx(0.050))
    assert lo <= step["time_constant_s"] <= hi
    assert 0.0 < step["t63_s"] < 0.06
    # the finger's own loop without gear friction steps near the paper's 30 ms, at 9 ms as at the
    # paper's 0.25 ms (the period is not what slows the step); the emulated gear friction makes
    # the measured step slower than that model
    model = step["finger_model_no_gear_friction"]
    assert 0.021 <= model["time_constant_s"] <= 0.039 and model["spectral_radius"] < 0.97
    assert model["paper_period_time_constant_s"] == pytest.approx(model["time_constant_s"], rel=0.1)
    assert step["time_constant_s"] > model["time_constant_s"] + 0.005
    # the one-axis loop model brackets the measured step: the normal's mass with the other
    # components free (light, fast) and held (heavy, a slower ringing pair)
    one_axis = step["loop_model_time_constant_s"]
    assert 0.01 < one_axis["other_components_free"] < step["time_constant_s"] < one_axis["other_components_held"] < 0.1
    # the observer keeps the loop's integral gain g_dis at 9 ms (the exact pole map: 79.6 1/s)
    observer = m["observer"]
    assert observer["discretisation"] == "integral"
    assert observer["stuck_joint_ramp_rate_per_s"] == pytest.approx(PAPER["g_dis"])
    assert observer["stuck_joint_ramp_rate_lowpass_per_s"] == pytest.approx(79.6, abs=0.1)
    assert step["rigid_contact_formula_s"] == pytest.approx(0.030, rel=1e-6)   # paper3_modes' calibration


@pytest.mark.timeout(600)
def test_on_the_papers_direct_bus_with_a_stiffer_fingertip_the_step_is_the_papers_30_ms(run):
    m = run[2]["metrics"]
    ref, can = m["reference_direct_bus"], m["force_step"]
    assert ref["period_s"] == pytest.approx(1e-3) and ref["pad_stiffness_N_per_m"] == pytest.approx(1e4)
    # the layer keeps the model's damping ratio, and its spring is resolved as on the CAN rig
    assert ref["pad_damping_N_s_per_m"] == pytest.approx(5.0 * math.sqrt(5.0))
    assert ref["physics_dt_s"] == pytest.approx(1e-3 / 3)
    # the paper's figure, within 30 %, on the fitted tau and on the time to 63 %
    assert 0.021 <= ref["time_constant_s"] <= 0.039 and 0.021 <= ref["t63_s"] <= 0.039
    # faster than the CAN rig's step, with the same controller, gains and gear friction
    assert ref["t63_s"] < can["t63_s"] - 0.01 and ref["time_constant_s"] < can["time_constant_s"] - 0.005
    assert ref["force_mode_mean_N"] == pytest.approx(PAPER["f_step"], rel=0.05)
    assert ref["force_constrained_mean_N"] == pytest.approx(PAPER["f_max"], rel=0.05)
    # the joints no longer stick and slip: no stick-slip ripple in the settled force
    assert ref["ringing"]["settled_peak_to_peak_N"] < 0.5 * can["ringing"]["settled_peak_to_peak_N"]
    # the same frames every 1 ms would need more than 5 times what CAN carries
    assert ref["bit_rate_needed"] > 5e6 and ref["can_utilisation"] > 5.0
    assert 0.5 * ref["bits_per_period"] < ref["measured_bus_bits_per_period"] < ref["bits_per_period"]


def test_the_reference_runs_physics_step_resolves_the_stiffer_layer():
    finger = HandWorld.packaged(physics_dt=0.001, pad_stiffness=1e4).grasp_geometry().fingers["thumb"]
    assert wp.reference_physics_dt(1e-3, finger) == pytest.approx(1e-3 / 3)
    assert finger.layer_step_phase(1e-3 / 3) <= wp.MAX_LAYER_STEP_PHASE < finger.layer_step_phase(0.5e-3)
    soft = HandWorld.packaged(physics_dt=0.001).grasp_geometry().fingers["thumb"]
    assert wp.reference_physics_dt(1e-3, soft) == pytest.approx(1e-3)      # the CAN rig's own step
    options = wp.reference_world_options(PAPER)
    assert options["pad_stiffness"] == 1e4 and options["physics_dt"] == pytest.approx(1e-3 / 3)


@pytest.mark.timeout(600)
def test_modes_switch_at_the_papers_times_without_jumps(run):
    m = run[2]["metrics"]
    assert [s["to"] for s in m["switches"]] == ["FORCE_CONSTRAINED_POSITION", "FORCE"]
    assert [round(s["t_s"], 2) for s in m["switches"]] == [2.01, 6.0]          # the 9 ms tick at/after 2 s, 6 s
    for jumps in m["switch_jumps"].values():
        assert jumps["force_N"] <= wp.MAX_FORCE_JUMP_N and jumps["force_target_N"] <= wp.MAX_FORCE_JUMP_N
        assert jumps["position_m"] <= wp.MAX_POSITION_JUMP_M
    assert m["max_tangential_error_m"] < 1e-3


@pytest.mark.timeout(600)
def test_bus_budget_numbers_are_in_the_metrics(run):
    budget = run[2]["metrics"]["bus_budget"]
    assert budget["period_s"] == pytest.approx(0.009)
    assert budget["utilisation"] < 0.9 and budget["paper_0.25ms_utilisation"] > 20
    assert "does not fit the bus" in budget["paper_0.25ms_refused"]
    # measured on the wire (exact stuffing) during the run: below the worst-case bound
    assert 0.5 * budget["bits_per_period"] < run[2]["metrics"]["measured_bus_bits_per_period"] < budget["bits_per_period"]


# -- no bus ---------------------------------------------------------------------------------
def test_the_step_fit_recovers_a_known_time_constant():
    trace = wp.Trace("synthetic")
    t = np.arange(0.0, 0.6, 0.009) + 7.3
    force = np.where(t <= wp.STEP_AT_S, 0.5, 1.5 - 1.0 * 0.8 * np.exp(-(t - wp.STEP_AT_S) / 0.04))
    trace.t, trace.force = t.tolist(), force.tolist()
    fit = wp.fit_step(trace, wp.STEP_AT_S, 0.5, 1.5)
    assert fit.time_constant_s == pytest.approx(0.04, rel=1e-3)
    assert fit.jump == pytest.approx(0.2, abs=1e-3)
    assert fit.overshoot == 0.0


def test_the_finger_loop_model_reproduces_the_rigid_contact_limit_and_the_bus_rate_step():
    setup = wp.FingerSetup.of(HandWorld.packaged(physics_dt=0.001))
    # on a (nearly) rigid fingertip at the paper's 0.25 ms the model is paper3_modes' calibration:
    # the first-order step (1 + kappa)/(kappa g_dis) = 30 ms after a jump of kappa/(1 + kappa)
    rigid = wp.finger_step_model(setup, wp.Gains(), 0.25e-3, pad_stiffness=1e5)
    assert rigid.spectral_radius < 1.0
    assert rigid.fit.time_constant_s == pytest.approx(0.030, rel=0.05)
    assert rigid.fit.jump == pytest.approx(0.3125 / 1.3125, abs=0.05)
    # on the 2000 N/m layer at 9 ms: near 30 ms, and a faster observer steps faster
    fits = [wp.finger_step_model(setup, wp.Gains(g_dis=g), 0.009).fit.time_constant_s
            for g in (120.0, 140.0, 160.0)]
    assert all(0.021 <= tau <= 0.039 for tau in fits) and fits[0] > fits[1] > fits[2]
    # a stiffer layer than about 4000 N/m is unstable at 9 ms: why the finger's layer is soft
    assert wp.finger_step_model(setup, wp.Gains(), 0.009, pad_stiffness=3000.0).spectral_radius < 1.0
    assert wp.finger_step_model(setup, wp.Gains(), 0.009, pad_stiffness=5000.0).spectral_radius > 1.0
    # the response is the model's own: starts at 0, settles at the unit step
    model = wp.finger_step_model(setup, wp.Gains(), 0.009)
    assert model.response[0] == 0.0 and model.response[-1] == pytest.approx(1.0, abs=0.1)


def test_the_schedule_is_the_papers():
    proposed, comparison = wp._schedule(False), wp._schedule(True)
    assert [wp._mode_at(proposed, t).name for t in (0.0, 1.99, 2.0, 5.99, 6.0, 9.9)] == [
        "POSITION", "POSITION", "FORCE_CONSTRAINED_POSITION", "FORCE_CONSTRAINED_POSITION", "FORCE", "FORCE"]
    assert [wp._mode_at(comparison, t).name for t in (3.0, 5.49, 5.5)] == ["POSITION", "POSITION", "FORCE"]
    assert wp._approach(0.6, 0.01) == 0.0 and wp._approach(3.6, 0.01) == pytest.approx(0.01)
    # the wall is met where the paper's finger met it: 8 of the 10 mm, at t = 3.0 s
    assert wp._approach(wp.COLLISION_S, PAPER["travel_mm"] * 1e-3) == pytest.approx(PAPER["wall_gap_mm"] * 1e-3)


def test_the_start_posture_is_regular_and_the_gains_are_stable_at_the_bus_rate():
    setup = wp.FingerSetup.of(HandWorld.packaged(physics_dt=0.001))
    free, held = setup.checked_masses()
    assert 0.05 < free < held < 2.0
    assert np.all(np.isfinite(setup.task_inertia()))
    cases = wp.check_loop(setup, wp.Gains(), 0.009)
    assert max(c.spectral_radius for c in cases) < 0.97
    k_vp = wp.Gains().k_vp_axes(setup.task_inertia())
    assert k_vp[wp.NORMAL] == 30.0 and all(math.isfinite(k) and k > 0 for k in k_vp)


@pytest.mark.parametrize("given, word", [
    ({"period_ms": "0.25"}, "does not fit the bus"),           # the paper's 4 kHz
    ({"period_ms": "8.5"}, "does not fit the bus"),
    ({"period_ms": "9.2"}, "whole number"),
    ({"f_step": "0.4"}, "f_step"),
    ({"travel_mm": "5"}, "wall_gap_mm"),
    ({"g_dis": "-1"}, "g_dis"),
    ({"g_dis": "300"}, "g_dis \\* dt < 2"),                  # the integral observer at 9 ms: 2.7
    ({"k_pf": "20000"}, "unstable"),
    ({"reference_period_ms": "0.1"}, "reference_period_ms: must be >= 0.25"),
    ({"reference_pad_stiffness": "0"}, "reference_pad_stiffness: must be > 0"),
    # the stiffer fingertip at the CAN rig's 9 ms: why the CAN hand's is soft
    ({"reference_period_ms": "9"}, "at 9 ms \\(reference run, 10000 N/m fingertip\\).*unstable"),
])
def test_bad_input_is_refused_before_anything_moves(given, word):
    with pytest.raises(ValueError, match=word):
        wp.EXPERIMENT.resolve(given)


# -- the gear friction's presliding (--param presliding_mrad), no bus -----------------------
def test_presliding_mrad_picks_the_hands_gear_friction():
    assert wp.world_options(PAPER) == {}                      # 0: MuJoCo's Coulomb frictionloss, as before
    options = wp.world_options(wp.EXPERIMENT.resolve({"presliding_mrad": "2", "presliding_damping_ratio": "0.5"}))
    assert options == {"gear_friction": "presliding", "presliding_rad": pytest.approx(2e-3),
                       "presliding_damping_ratio": 0.5}
    hand = HandWorld.packaged(physics_dt=0.001, **options)
    assert hand.gear_friction.presliding_rad == pytest.approx(2e-3)
    assert np.all(hand.model.dof_frictionloss[hand.gear_friction.dofs] == 0.0)
    assert wp.world_options(wp.EXPERIMENT.resolve({"dome_pads": "1"})) == {"pad_face": "dome"}


@pytest.mark.parametrize("given, word", [
    ({"presliding_mrad": "-1"}, "presliding_mrad: must be >= 0"),
    ({"presliding_mrad": "nan"}, "presliding_mrad: must be finite"),
    ({"presliding_mrad": "0.02"}, "too small for physics_dt 0.001 s"),     # the explicit update's bound
    ({"presliding_mrad": "1", "presliding_damping_ratio": "-0.1"}, "presliding_damping_ratio: must be >= 0"),
    ({"dome_pads": "2"}, "dome_pads: must be <= 1"),
])
def test_bad_gear_friction_params_are_refused_before_anything_moves(given, word):
    with pytest.raises(ValueError, match=word):
        wp.EXPERIMENT.resolve(given)


def test_the_ringing_after_the_step_is_measured_from_the_rise_on():
    trace = wp.Trace("synthetic")
    t = np.arange(6.0, 10.0, 0.009)
    after = np.clip(t - wp.STEP_AT_S, 0.0, None)
    # a step that rises in 20 ms, then rings +-0.2 N at 20 Hz, decaying over 50 ms
    ring = 0.2 * np.sin(2 * np.pi * 20 * after) * np.exp(-after / 0.05)
    force = np.where(t <= wp.STEP_AT_S, 0.5, 1.5 - np.exp(-after / 0.02) + ring)
    trace.t, trace.force = t.tolist(), force.tolist()
    trace.force_true = np.where((t > 8.0) & (t < 8.03), 0.0, force).tolist()     # the pad left the wall once
    r = wp.step_ringing(trace, wp.STEP_AT_S, 0.5, 1.5)
    # the rise itself (below 90 % of the step) is not ringing: the spread starts at the first
    # tick at 1.4 N or more and runs to 0.3 s after the step
    window = (t > wp.STEP_AT_S) & (t <= wp.STEP_AT_S + wp.STEP_FIT_S + 1e-9)
    first = np.flatnonzero(window & (force >= 1.4))[0]
    spread = force[first:np.flatnonzero(window)[-1] + 1]
    assert r["min_after_rise_N"] == pytest.approx(spread.min()) and r["max_after_rise_N"] == pytest.approx(spread.max())
    assert 1.4 <= r["min_after_rise_N"] < 1.5 < r["max_after_rise_N"] < 1.6
    assert r["rms_about_command_N"] < 0.03                    # decayed by 0.1 s
    assert r["settled_peak_to_peak_N"] < 1e-3
    assert r["contact_lost_ticks"] == 3                       # the ticks at 8.007, 8.016, 8.025 s
    trace.force_true = trace.force
    assert wp.contact_lost_ticks(trace) == 0
