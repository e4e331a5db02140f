"""`wall-push` (third paper, Figs. 9-10): one finger pushes a wall in the three control modes.

On the emulated three-finger hand (rigs/three_finger.toml) the thumb runs the third paper's
integrated force and position controller (Fig. 1) over its four torque-mode servo amps:
eqs. 6-7 turn the joint angles, speeds and the fingertip F/T wrench into the contact frame
(CNT: world axes, x along the wall normal, into the wall; origin at the fingertip's start),
eqs. 8-12 give the force reference F_ref of each CNT component in its mode, with the
cross-faded switching of Fig. 5, eq. 5 maps it through the Jacobian transpose to joint
accelerations, and the disturbance observer with robust acceleration control (eqs. 1-4) turns
those into the joint torques the amps apply (cyclic synchronous torque; the gear friction,
gravity and the wall's reaction are all disturbance to it).

The paper's timeline (Sec. II-F, Fig. 9): the thumb rests beside the wall; P_cmd (x) starts to
approach at t = 0.6 s and passes 2 mm through the wall position by t = 3.6 s (the wall is 8 mm
away: contact at t = 3.0 s); position mode until t = 2, force-constrained position mode (F_max)
until t = 6, force mode until t = 10 with a force step at t = 7.6 s. The other components
(y, z and the rotation about the flexion axis) stay in position mode throughout. The
comparison (Fig. 10) is the same approach in position mode only, switched to force mode at
t = 5.5 s. Before t = 0 the finger is moved from its power-on posture (straight, q = 0) to
the start posture by a joint-space acceleration controller over the same observer.

The loop runs at the rig's SYNC period, 9 ms (111 Hz), what the 1 Mbit/s bus carries for this
rig (rig file [clock], docs/rig_model.md), not the paper's 0.25 ms. The paper's gains are kept
(g_dis = 140 rad/s in its 120-160, K_PP = 50, K_VP = 30, K_PF = 1500 with paper3_modes' unit);
the sampled loop is checked stable on this finger before anything moves (paper3_stability,
the fingertip's mass along the wall normal, the 2000 N/m fingertip layer). The force step is
slower than the paper's 30 ms, and not because of the period: the finger's sampled loop without
gear friction (finger_step_model) steps in 28 ms at 9 ms as at 0.25 ms; the Table I gear
friction on joints that must turn through the soft layer stalls it (TIME_CONSTANT_BAND).

A third run, the reference, is the paper's own setting: the proposed modes on the same thumb,
controller and gear friction with the amps commanded every 1 ms (``reference_period_ms``; the
paper wrote its amps' current references directly, with no shared bus, so no bus budget applies)
and the stiffer fingertip that loop can hold (``reference_pad_stiffness``, 10 kN/m against the
CAN hand's 2000). Its step is the paper's 30 ms (the figures are at REFERENCE_PERIOD_MS): what
the 1 Mbit/s bus costs is the soft fingertip its 9 ms loop needs, not the controller.

``--param presliding_mrad`` > 0 runs the hand with the gear friction's presliding (world option
gear_friction="presliding", handbus.firmware_sim.world.gear_friction: the same 0.08 N m Coulomb level
reached over a presliding displacement theta_p at the joint) instead of MuJoCo's Coulomb
frictionloss (0, the default); docs/rig_model.md, "What sets the force step", has the runs.

Where the parts are: this module has the checks (evaluate, evaluate_reference), the world options,
validate, run and EXPERIMENT; the timeline, Trace and run_trial are in wall_push_timeline; the
measures on a trace (fit_step, step_ringing, finger_step_model, ...) in wall_push_analysis; the
figure in wall_push_plot. All are importable from here as before.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from handbus.controllers.laws.paper3_disturbance_observer import (PAPER_G_DIS_RANGE_RAD_S, PAPER_PERIOD_S,
                                                                  stuck_ramp_rate)
from handbus.controllers.catalog.paper3_force_position import (COMPONENTS, DOB_DISCRETISATION, NORMAL,  # noqa: F401
                                                               POSTURE_MOVE_S, POSTURE_OMEGA, START_POSTURE,
                                                               FingerForcePosition, FingerSetup, Gains, JointPosture,
                                                               check_loop)
from handbus.controllers.laws.paper3_modes import PAPER_K_PF, PAPER_K_PF_UNIT, PAPER_K_PP, PAPER_K_VP, Mode  # noqa: F401
from handbus.controllers.laws.paper3_stability import check_force_position_modes, loop_poles  # noqa: F401
from handbus.controllers.runtime import BusBudgetError, ControlLoop, StepTicker  # noqa: F401
from handbus.experiments.base import (Check, Experiment, ExperimentContext, ExperimentError,  # noqa: F401
                                      ExperimentResult, Param)
from handbus.experiments.force_step import opened_rig
from handbus.rig_binding import finger_setup
from handbus.rig_budget import rig_bus_budget
from handbus.firmware_sim.world.gear_friction import DEFAULT_DAMPING_RATIO
from handbus.rig_catalog import packaged_rig
# The parts of this experiment, each its own module (re-exported here: callers and tests use
# wall_push.X): the timeline, Trace and the run (wall_push_timeline); what is measured on a trace,
# the force step's fit and the finger's loop model (wall_push_analysis); the figure (wall_push_plot).
from handbus.experiments.wall_push_timeline import (  # noqa: F401
    APPROACH_FROM_S, APPROACH_TO_S, COLLISION_S, COMPARISON_END_S, COMPARISON_FORCE_FROM_S, CONTACT_FORCE_N,
    CONTACT_TOLERANCE_S, END_S, FCP_FROM_S, FINGER, FORCE_FROM_S, POSTURE_HOLD_S, STEP_AT_S, Trace, _alive,
    _approach, _mode_at, _schedule, expected_contact_s, run_trial)
from handbus.experiments.wall_push_analysis import (  # noqa: F401
    MAX_FORCE_JUMP_N, MAX_POSITION_JUMP_M, MODEL_TIME_CONSTANT_BAND, PAPER_TIME_CONSTANT_S, RINGING_WINDOW_S,
    RISE_SHARE, STEP_FIT_S, SWITCH_WINDOW_S, TIME_CONSTANT_BAND, FingerStepModel, StepFit, _window,
    contact_lost_ticks, finger_step_model, first_contact, fit_step, max_tick_change, predicted_time_constants,
    step_ringing)
from handbus.experiments.wall_push_plot import plot  # noqa: F401

NAME = "wall-push"
#: The three-finger rig file of the repository.
RIG_PATH = packaged_rig("three_finger")

#: The reference run (the paper's direct bus, docs/rig_model.md "The force step on the paper's
#: direct bus"): the proposed modes once more on the same thumb, controller, gains, gear friction
#: and emulated firmware, with the servo amps commanded at a period CAN cannot carry for this
#: hand (the paper wrote its amps' current references directly, every 0.25 ms) and the stiffer
#: fingertip layer that period allows. At 9 ms the finger's loop is unstable on a layer above
#: about 4000 N/m, so the CAN hand has 2000 N/m, and there every newton of the step needs the
#: joints to turn 0.5 mm through Table I's 0.08 N m gear friction: the 45 ms of the CAN run. The
#: paper does not give its fingertip's stiffness. Measured, tau (fit) / time to 63 %:
#: - 1 ms, g_dis 140: 2000 N/m 44.9 / 56.6 ms (the CAN rig's step: the period is not the
#:   cause), 5000 N/m 37.0 / 43.8 ms, 10 000 N/m 31.3 / 34.9 ms, 30 000 N/m 24.0 / 41.1 ms;
#: - 10 000 N/m at the paper's 0.25 ms: 31.8 / 35.7 ms; at 1 ms with g_dis 120 / 160:
#:   35.3 / 44.9 ms and 28.2 / 30.9 ms.
#: The rise still pauses: flex 3 reverses 15-25 ms into it and flex 2 comes to rest against its
#: friction, and the force waits 15-35 ms at 1.0-1.2 N, near 63 % of the step (on the CAN rig
#: 60 ms at 1.23 N), so the time to 63 % moves with where that pause falls; the fitted tau is
#: the steadier figure and the one checked (30 ms +-30 %, as the CAN rig's check), with the
#: time to 63 % required to beat the CAN rig's.
REFERENCE_PERIOD_MS = 1.0
REFERENCE_PAD_STIFFNESS = 1e4
REFERENCE_BAND = (0.7, 1.3)
#: The layer's explicit spring on the pad carrier at the CAN rig's physics step (2000 N/m on 5 g
#: at 1 ms: omega h = 0.63): the reference run's physics step keeps it at or below this.
MAX_LAYER_STEP_PHASE = 0.65


# FingerSetup (the finger's constants: the rig file's [hand] and the drives', bound by
# handbus.rig_binding.finger_setup), Gains, check_loop and the
# controllers JointPosture and FingerForcePosition (eqs. 1-12): handbus.controllers.catalog.paper3_force_position.

def contact_check(contact: float, contact_cmp: float, params: dict) -> Check:
    """First contact of both runs at the time the commanded travel reaches the wall (the
    paper's t = 3.0 s at its parameters; a nearer wall or a longer travel makes it earlier)."""
    expected = expected_contact_s(params)
    name = (f"contact at the paper's collision time (t = {COLLISION_S:.1f} s)"
            if math.isclose(expected, COLLISION_S, abs_tol=1e-9) else
            f"contact when P_cmd reaches the wall (t = {expected:.3g} s for wall_gap_mm {params['wall_gap_mm']:g}, "
            f"travel_mm {params['travel_mm']:g})")
    return Check(name,
                 abs(contact - expected) <= CONTACT_TOLERANCE_S and abs(contact_cmp - expected) <= CONTACT_TOLERANCE_S,
                 f"{contact:.3f} s (proposed), {contact_cmp:.3f} s (position control)",
                 f"within {CONTACT_TOLERANCE_S:g} s of {expected:.3g} s (force > {CONTACT_FORCE_N:g} N)")


def _friction_note(params: dict) -> str:
    """Why the measured step is slower than the frictionless loop, for the check's criterion."""
    if params.get("presliding_mrad", 0.0) > 0.0:
        return (f"the 0.08 N m gear friction with {params['presliding_mrad']:g} mrad presliding still loads the joints "
                f"that turn 0.5 mm per N on the soft layer")
    return ("the 0.08 N m gear friction stalls the rise once (the joints must turn 0.5 mm per N on the soft layer; "
            "same at 1 ms)")


def evaluate(proposed: Trace, comparison: Trace, setup: FingerSetup, gains: Gains, params: dict,
             period_s: float) -> tuple[list[Check], dict]:
    f_max, f_step = params["f_max"], params["f_step"]
    impact = float(np.max(proposed.array("force")[_window(proposed, FCP_FROM_S, FORCE_FROM_S)]))
    impact_cmp = float(np.max(comparison.array("force")[_window(comparison, FCP_FROM_S, COMPARISON_FORCE_FROM_S)]))
    impact_true = float(np.max(proposed.array("force_true")[_window(proposed, FCP_FROM_S, FORCE_FROM_S)]))
    impact_cmp_true = float(np.max(comparison.array("force_true")[_window(comparison, FCP_FROM_S,
                                                                          COMPARISON_FORCE_FROM_S)]))
    contact, contact_cmp = first_contact(proposed), first_contact(comparison)
    held = proposed.array("force")[_window(proposed, 4.5, FORCE_FROM_S)]
    settled = proposed.array("force")[_window(proposed, STEP_AT_S + 1.0, END_S)]
    fit = fit_step(proposed, STEP_AT_S, f_max, f_step)
    predicted = predicted_time_constants(setup, gains, period_s)
    model = finger_step_model(setup, gains, period_s)
    model_paper_rate = finger_step_model(setup, gains, PAPER_PERIOD_S)
    lo, hi = (b * PAPER_TIME_CONSTANT_S for b in TIME_CONSTANT_BAND)
    model_lo, model_hi = (b * PAPER_TIME_CONSTANT_S for b in MODEL_TIME_CONSTANT_BAND)
    switch_times = [t for t, _ in proposed.switches]
    jumps = {f"{at:g} s": {"force_N": max_tick_change(proposed, "force", at),
                           "force_target_N": max_tick_change(proposed, "target", at),
                           "position_m": max_tick_change(proposed, "position", at)}
             for at in (FCP_FROM_S, FORCE_FROM_S)}
    worst_force_jump = max(max(j["force_N"], j["force_target_N"]) for j in jumps.values())
    worst_position_jump = max(j["position_m"] for j in jumps.values())
    checks = [
        contact_check(contact, contact_cmp, params),
        Check("small impact force against the position-control comparison",
              impact <= 1.5 * f_max and impact <= 0.5 * impact_cmp,
              f"peak {impact:.3f} N (proposed) vs {impact_cmp:.3f} N (position control)",
              f"<= 1.5 F_max = {1.5 * f_max:.2f} N and <= half the comparison's peak"),
        Check("force-constrained position holds F_max against the wall",
              abs(float(np.mean(held)) - f_max) <= 0.05 * f_max,
              f"{float(np.mean(held)):.4f} N (mean 4.5-6 s)", f"F_max = {f_max:g} N within 5 %"),
        Check("force mode follows the commanded step",
              abs(float(np.mean(settled)) - f_step) <= 0.05 * f_step,
              f"{float(np.mean(settled)):.4f} N (mean {STEP_AT_S + 1:g}-{END_S:g} s)", f"{f_step:g} N within 5 %"),
        Check("force step time constant on the 1 Mbit/s CAN rig (9 ms loop, soft fingertip)",
              lo <= fit.time_constant_s <= hi and model_lo <= model.fit.time_constant_s <= model_hi,
              f"tau = {1e3 * fit.time_constant_s:.1f} ms (fit), 63 % after {1e3 * fit.t63_s:.1f} ms; the finger's loop "
              f"without gear friction {1e3 * model.fit.time_constant_s:.1f} ms at {1e3 * period_s:g} ms "
              f"({1e3 * model_paper_rate.fit.time_constant_s:.1f} ms at the paper's {1e3 * PAPER_PERIOD_S:g} ms)",
              f"measured {1e3 * lo:.0f}-{1e3 * hi:.0f} ms: {_friction_note(params)}; loop model "
              f"{1e3 * model_lo:.0f}-{1e3 * model_hi:.0f} ms (30 ms +-30 %)"),
        Check("mode switches at the paper's times (t = 2 and 6 s)",
              len(switch_times) == 2 and all(abs(a - b) <= period_s for a, b in zip(switch_times,
                                                                                   (FCP_FROM_S, FORCE_FROM_S))),
              ", ".join(f"{t:.3f} s {m}" for t, m in proposed.switches), "2 s and 6 s, within one period"),
        Check("no jumps at the mode switches",
              worst_force_jump <= MAX_FORCE_JUMP_N and worst_position_jump <= MAX_POSITION_JUMP_M,
              f"largest per-tick change within +-{SWITCH_WINDOW_S:g} s: force {worst_force_jump:.4f} N, "
              f"position {1e3 * worst_position_jump:.4f} mm",
              f"force <= {MAX_FORCE_JUMP_N:g} N, position <= {1e3 * MAX_POSITION_JUMP_M:g} mm per tick"),
    ]
    metrics = {
        "impact_peak_N": {"proposed": impact, "position_control": impact_cmp,
                          "proposed_world_truth": impact_true, "position_control_world_truth": impact_cmp_true},
        "first_contact_s": {"proposed": contact, "position_control": contact_cmp,
                            "expected": expected_contact_s(params)},
        "force_constrained_mean_N": float(np.mean(held)),
        "force_mode_mean_N": float(np.mean(settled)),
        "force_step": {"at_s": STEP_AT_S, "from_N": f_max, "to_N": f_step,
                       "time_constant_s": fit.time_constant_s, "first_tick_jump_share": fit.jump,
                       "t63_s": fit.t63_s, "overshoot_share": fit.overshoot, "fit_rms_residual_N": fit.rms_residual_n,
                       "loop_model_time_constant_s": {"other_components_free": predicted[0],
                                                      "other_components_held": predicted[1]},
                       "finger_model_no_gear_friction": {
                           "time_constant_s": model.fit.time_constant_s, "t63_s": model.fit.t63_s,
                           "overshoot_share": model.fit.overshoot, "spectral_radius": model.spectral_radius,
                           "paper_period_time_constant_s": model_paper_rate.fit.time_constant_s,
                           "paper_period_t63_s": model_paper_rate.fit.t63_s},
                       "rigid_contact_formula_s": (1 + gains.k_pf * PAPER_K_PF_UNIT)
                                                  / (gains.k_pf * PAPER_K_PF_UNIT * gains.g_dis),
                       "ringing": step_ringing(proposed, STEP_AT_S, f_max, f_step)},
        "switches": [{"t_s": t, "to": m} for t, m in proposed.switches],
        "switch_jumps": jumps,
        "max_tangential_error_m": float(np.max(proposed.array("tangential_error")[_window(proposed, 0.0, END_S)])),
        "fingertip_mass_along_normal_kg": list(setup.checked_masses()),
        "k_vp_per_component": proposed.k_vp,
        "nominal_joint_inertia_kg_m2": dict(zip(setup.joints, setup.nominal_inertia.tolist())),
        "observer": {"discretisation": DOB_DISCRETISATION,
                     "stuck_joint_ramp_rate_per_s": float(stuck_ramp_rate(gains.g_dis, period_s, DOB_DISCRETISATION)),
                     "stuck_joint_ramp_rate_lowpass_per_s": float(stuck_ramp_rate(gains.g_dis, period_s, "lowpass"))},
        "gains": {"g_dis_rad_s": gains.g_dis, "paper_g_dis_range_rad_s": list(PAPER_G_DIS_RANGE_RAD_S),
                  "g_dis_times_period": gains.g_dis * period_s, "k_pp": gains.k_pp, "k_vp": gains.k_vp, "k_pf": gains.k_pf,
                  "kappa": gains.k_pf * PAPER_K_PF_UNIT, "crossfade_s": gains.crossfade_s},
        "wall_gap_m": proposed.wall_x, "travel_m": params["travel_mm"] * 1e-3,
    }
    return checks, metrics


# -- the reference run on the paper's direct bus ---------------------------------------------

def reference_world_options(params: dict) -> dict:
    """The hand's world for the reference run: the CAN run's options (gear friction, pads),
    the fingertip layer at ``reference_pad_stiffness`` and the physics step the stiffer layer
    needs at the reference period (reference_physics_dt)."""
    from handbus.firmware_sim.world import HandWorld

    stiffness = params["reference_pad_stiffness"]
    finger = HandWorld.packaged(pad_stiffness=stiffness).grasp_geometry().fingers[FINGER]
    return dict(world_options(params), pad_stiffness=stiffness,
                physics_dt=reference_physics_dt(params["reference_period_ms"] * 1e-3, finger))


def reference_physics_dt(period_s: float, finger) -> float:
    """The largest whole fraction of ``period_s`` at which ``finger``'s layer spring-mass steps
    at most MAX_LAYER_STEP_PHASE (omega h) per physics step, as the CAN rig's does."""
    return period_s / max(1, math.ceil(finger.layer_step_phase(period_s) / MAX_LAYER_STEP_PHASE - 1e-9))


def evaluate_reference(trace: Trace, can_step: dict, setup: FingerSetup, gains: Gains, params: dict,
                       spec, physics_dt: float) -> tuple[Check, dict]:
    """The reference run's force step against the paper's 30 ms (REFERENCE_BAND on the fitted
    tau, as the CAN rig's check; the time to 63 % is reported beside it, and must beat the CAN
    rig's), with what the same frames would need of a bus."""
    period = params["reference_period_ms"] * 1e-3
    f_max, f_step = params["f_max"], params["f_step"]
    fit = fit_step(trace, STEP_AT_S, f_max, f_step)
    settled = float(np.mean(trace.array("force")[_window(trace, STEP_AT_S + 1.0, END_S)]))
    lo, hi = (b * PAPER_TIME_CONSTANT_S for b in REFERENCE_BAND)
    report = rig_bus_budget(spec, torque_commands=True).report(period)
    model = finger_step_model(setup, gains, period)
    check = Check(
        "force step time constant near the paper's 30 ms, on its direct bus (reference run)",
        lo <= fit.time_constant_s <= hi and fit.t63_s < can_step["t63_s"] and abs(settled - f_step) <= 0.05 * f_step,
        f"tau = {1e3 * fit.time_constant_s:.1f} ms (fit), 63 % after {1e3 * fit.t63_s:.1f} ms, settles at "
        f"{settled:.3f} N; {1e3 * period:g} ms loop, {setup.pad_stiffness:g} N/m fingertip (the CAN rig: "
        f"{1e3 * can_step['time_constant_s']:.1f} ms, 63 % after {1e3 * can_step['t63_s']:.1f} ms)",
        f"tau {1e3 * lo:.0f}-{1e3 * hi:.0f} ms (30 ms +-30 %), 63 % sooner than on the CAN rig, "
        f"{f_step:g} N within 5 %")
    metrics = {
        "period_s": period, "pad_stiffness_N_per_m": setup.pad_stiffness, "pad_damping_N_s_per_m": setup.pad_damping,
        "physics_dt_s": physics_dt,
        "time_constant_s": fit.time_constant_s, "t63_s": fit.t63_s, "first_tick_jump_share": fit.jump,
        "overshoot_share": fit.overshoot, "fit_rms_residual_N": fit.rms_residual_n,
        "force_mode_mean_N": settled,
        "force_constrained_mean_N": float(np.mean(trace.array("force")[_window(trace, 4.5, FORCE_FROM_S)])),
        "impact_peak_N": float(np.max(trace.array("force")[_window(trace, FCP_FROM_S, FORCE_FROM_S)])),
        "finger_model_no_gear_friction_time_constant_s": model.fit.time_constant_s,
        "finger_model_no_gear_friction_t63_s": model.fit.t63_s,
        "bits_per_period": report.total_bits, "bit_rate_needed": report.total_bits / period,
        "can_utilisation": report.utilisation, "measured_bus_bits_per_period": trace.bits_per_period,
        "ringing": step_ringing(trace, STEP_AT_S, f_max, f_step),
    }
    return check, metrics


def bus_budget_metrics(spec, period_s: float) -> dict:
    """The rig's frames at its period and at the paper's 0.25 ms (which must be refused)."""
    budget = rig_bus_budget(spec, torque_commands=True)
    rep = budget.report(period_s)
    paper = budget.report(0.25e-3)
    try:
        budget.check(0.25e-3)
        refusal = None
    except BusBudgetError as exc:
        refusal = str(exc)
    return {"period_s": period_s, "bits_per_period": rep.total_bits, "capacity_bits": rep.capacity_bits,
            "utilisation": rep.utilisation, "max_rate_hz": rep.max_rate_hz, "describe": rep.describe(),
            "paper_0.25ms_bits_per_period": paper.total_bits, "paper_0.25ms_utilisation": paper.utilisation,
            "paper_0.25ms_bit_rate_needed": paper.total_bits / 0.25e-3, "paper_0.25ms_refused": refusal}

# -- the experiment -------------------------------------------------------------------------

def _period(params: dict) -> float:
    return params["period_ms"] * 1e-3


def world_options(params: dict) -> dict:
    """The hand's world options from the params: presliding_mrad 0 keeps the model's Coulomb
    frictionloss, > 0 the presliding model with that theta_p; dome_pads 1 the domed pad face
    (one contact point: a flat pad touches the wall at its edges and rocks between them)."""
    options = {"pad_face": "dome"} if params.get("dome_pads", 0.0) else {}
    theta_mrad = params.get("presliding_mrad", 0.0)
    if theta_mrad:
        options.update(gear_friction="presliding", presliding_rad=theta_mrad * 1e-3,
                       presliding_damping_ratio=params.get("presliding_damping_ratio", DEFAULT_DAMPING_RATIO))
    return options


def gear_friction_metrics(world, params: dict) -> dict:
    """Which gear friction the run had (the hand's finger joints)."""
    model = getattr(world, "gear_friction", None)
    if model is None:
        return {"model": "coulomb (MuJoCo frictionloss)", "presliding_mrad": params.get("presliding_mrad", 0.0)}
    return {"model": "presliding (LuGre bristle, no Stribeck)", "presliding_mrad": 1e3 * model.presliding_rad,
            "damping_ratio": model.damping_ratio, "coulomb_N_m": sorted(set(model.coulomb.tolist())),
            "stiffness_N_m_per_rad": dict(zip(model.joints, model.stiffness.tolist())),
            "bristle_damping_N_m_s_per_rad": dict(zip(model.joints, model.damping.tolist()))}


def validate(params: dict[str, float]) -> None:
    """Before anything moves: the forces in order, the period on the bus, the gains stable."""
    from handbus.errors import ConfigError
    from handbus.rig_file import load_rig
    from handbus.firmware_sim.world import HandWorld

    if not params["f_step"] > params["f_max"]:
        raise ValueError(f"--param f_step ({params['f_step']:g} N) must be above f_max ({params['f_max']:g} N): "
                         f"the force step goes up from F_max")
    if not params["travel_mm"] > params["wall_gap_mm"]:
        raise ValueError(f"--param travel_mm ({params['travel_mm']:g}) must exceed wall_gap_mm "
                         f"({params['wall_gap_mm']:g}): P_cmd goes through the wall")
    contact = expected_contact_s(params)
    if contact < FCP_FROM_S + params["crossfade_s"]:
        raise ValueError(f"--param wall_gap_mm {params['wall_gap_mm']:g}, travel_mm {params['travel_mm']:g}: P_cmd "
                         f"reaches the wall at t = {contact:.3g} s, before the force-constrained position mode has "
                         f"taken over ({FCP_FROM_S:g} s + the {params['crossfade_s']:g} s cross-fade): the impact "
                         f"against position control is measured in that mode; raise wall_gap_mm or lower travel_mm")
    period = _period(params)
    spec = load_rig(RIG_PATH)
    try:
        rig_bus_budget(spec, torque_commands=True).check(period)
    except BusBudgetError as exc:
        raise ValueError(f"--param period_ms {params['period_ms']:g}: {exc}") from None
    steps = period / spec.sim.physics_dt
    if abs(steps - round(steps)) > 1e-6:
        raise ValueError(f"--param period_ms {params['period_ms']:g} is not a whole number of the "
                         f"{spec.sim.physics_dt * 1e3:g} ms physics steps")
    # the finger from the rig file's [hand]; no drive train yet (the loop check needs none)
    setup = finger_setup(spec, FINGER)
    if params.get("presliding_mrad", 0.0) > 0.0:
        try:            # the presliding model refuses a theta_p its explicit update cannot take
            HandWorld.packaged(physics_dt=spec.sim.physics_dt, **world_options(params))
        except ConfigError as exc:
            raise ValueError(f"--param presliding_mrad {params['presliding_mrad']:g}, presliding_damping_ratio "
                             f"{params['presliding_damping_ratio']:g}: {exc}") from None
    reference = finger_setup(spec, FINGER, pad_stiffness=params["reference_pad_stiffness"])
    for where, finger, ms in (("", setup, params["period_ms"]),
                              (f" (reference run, {params['reference_pad_stiffness']:g} N/m fingertip)", reference,
                               params["reference_period_ms"])):
        try:
            check_loop(finger, Gains.of(params), ms * 1e-3)
        except ValueError as exc:
            raise ValueError(f"gains g_dis {params['g_dis']:g}, k_pp {params['k_pp']:g}, k_vp {params['k_vp']:g}, "
                             f"k_pf {params['k_pf']:g} at {ms:g} ms{where}: {exc}") from None


async def run(ctx: ExperimentContext, params: dict[str, float]) -> ExperimentResult:
    from handbus.protocol.cia402 import Mode as DriveMode

    period = _period(params)
    gains = Gains.of(params)
    traces: list[Trace] = []
    simulated = 0.0
    reference_options = reference_world_options(params)
    # (label, comparison, on the CAN rig, period, world options, share of the wall time at the
    # start and end: the reference run's short ticks take most of it)
    trials = (("proposed modes", False, True, period, world_options(params), 0.0, 0.15),
              ("position control (comparison)", True, True, period, world_options(params), 0.15, 0.25),
              ("paper's direct bus (reference)", False, False, params["reference_period_ms"] * 1e-3,
               reference_options, 0.25, 1.0))
    for label, comparison, on_can, trial_period, options, start, end in trials:
        ctx.progress(f"{label}: bringing the rig up", start)
        async with opened_rig(ctx, rig_path=RIG_PATH, period_s=trial_period, world_options=options) as opened:
            rig, world = opened.rig, opened.world
            # the finger from the rig file's [hand] and the drives' gear ratios and torque limits;
            # the reference run's fingertip layer is its world option's
            servos = {n.name: rig.servo(n.name) for n in rig.spec.nodes_of("servo_amp")}
            trial_setup = finger_setup(rig.spec, FINGER, servos, pad_stiffness=options.get("pad_stiffness"))
            if on_can:
                setup, friction, can_spec = trial_setup, gear_friction_metrics(world, params), rig.spec
            else:
                reference_setup = trial_setup          # the stiffer fingertip's finger
            await _prepare(rig, trial_setup, DriveMode.CYCLIC_SYNC_TORQUE)
            traces.append(await run_trial(
                rig, world, trial_setup, gains, params, comparison=comparison, bus_budget=on_can,
                progress=lambda f, label=label, a=start, b=end: ctx.progress(label, a + (b - a) * f)))
            simulated += world.time
    ctx.progress("evaluating", 0.99)
    proposed, comparison, reference = traces
    checks, metrics = evaluate(proposed, comparison, setup, gains, params, period)
    reference_check, metrics["reference_direct_bus"] = evaluate_reference(
        reference, metrics["force_step"], reference_setup, gains, params, can_spec, reference_options["physics_dt"])
    checks.insert(next(i for i, c in enumerate(checks) if c.name.startswith("force step")) + 1, reference_check)
    budget = bus_budget_metrics(can_spec, period)
    checks.insert(0, Check("bus budget: the rig's period fits 1 Mbit/s, the paper's 0.25 ms does not",
                           budget["utilisation"] <= 0.9 and budget["paper_0.25ms_refused"] is not None,
                           f"{budget['bits_per_period']:.0f} of {budget['capacity_bits']:.0f} bits per "
                           f"{1e3 * period:g} ms ({100 * budget['utilisation']:.1f} %); 0.25 ms needs "
                           f"{budget['paper_0.25ms_bit_rate_needed'] / 1e6:.1f} Mbit/s",
                           "<= 90 % of the bit rate (BusBudget); 0.25 ms refused"))
    metrics["bus_budget"] = budget
    metrics["gear_friction"] = friction
    metrics["measured_bus_bits_per_period"] = proposed.bits_per_period
    fit, ref = metrics["force_step"], metrics["reference_direct_bus"]
    imp = metrics["impact_peak_N"]
    summary = "\n".join([
        f"loop period      {1e3 * period:g} ms ({1 / period:.0f} Hz); bus {100 * budget['utilisation']:.1f} %",
        f"                 of 1 Mbit/s (paper's 0.25 ms: {budget['paper_0.25ms_bit_rate_needed'] / 1e6:.1f} Mbit/s)",
        f"g_dis            {gains.g_dis:g} rad/s, K_PP {gains.k_pp:g}, K_VP {gains.k_vp:g}, K_PF {gains.k_pf:g}",
        f"impact peak      {imp['proposed']:.2f} N proposed / {imp['position_control']:.2f} N position",
        f"first contact    {metrics['first_contact_s']['proposed']:.3f} s / "
        f"{metrics['first_contact_s']['position_control']:.3f} s",
        f"force step       {params['f_max']:g} -> {params['f_step']:g} N: tau {1e3 * fit['time_constant_s']:.1f} ms "
        f"(fit)",
        f"                 63 % at {1e3 * fit['t63_s']:.1f} ms; no gear friction (model) "
        f"{1e3 * fit['finger_model_no_gear_friction']['time_constant_s']:.1f} ms",
        f"direct bus       {1e3 * ref['period_s']:g} ms loop, {ref['pad_stiffness_N_per_m']:g} N/m fingertip: "
        f"tau {1e3 * ref['time_constant_s']:.1f} ms,",
        f"  (reference)    63 % at {1e3 * ref['t63_s']:.1f} ms; CAN would need {ref['bit_rate_needed'] / 1e6:.1f} Mbit/s",
        f"fingertip mass   {metrics['fingertip_mass_along_normal_kg'][0]:.2f}-"
        f"{metrics['fingertip_mass_along_normal_kg'][1]:.2f} kg along the pad normal",
        "gear friction    0.08 N m, " + ("Coulomb (MuJoCo frictionloss)" if "damping_ratio" not in friction else
                                          f"presliding {friction['presliding_mrad']:g} mrad, "
                                          f"zeta {friction['damping_ratio']:g}"),
    ])
    finger_model = finger_step_model(setup, gains, period)
    figure = plot(proposed, comparison, fit, dict(params, summary=summary, finger_model=finger_model,
                                                  reference=reference, reference_fit=metrics["reference_direct_bus"]),
                  period, Path(ctx.out_dir) / f"{NAME}.png")
    ctx.progress("done", 1.0)
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=float(simulated))


async def _prepare(rig, setup: FingerSetup, mode) -> None:
    """Tare every F/T board and baseline the tactile arrays with the fingers open, enable the
    finger's servos in cyclic synchronous torque (the others stay disabled)."""
    import asyncio

    async with rig.ticking():
        await asyncio.gather(*(rig.ft(n.name).tare(50, progress=False) for n in rig.spec.nodes_of("ft_board")))
        for joint in setup.joints:
            await rig.servo(joint).enable(mode)


EXPERIMENT = Experiment(
    name=NAME,
    paper="third paper, Figs. 9-10",
    summary="thumb pushes a wall: position, force-constrained position and force modes with cross-faded "
            "switching (eqs. 8-12) over the DOB in torque mode (eqs. 1-7); impact vs position control, "
            "force step time constant",
    params=(
        Param("f_max", 0.5, "N", "F_max of the force-constrained position mode (and the force command until the "
              "step)", exclusive_minimum=0.0, maximum=4.0),
        Param("f_step", 1.5, "N", "force command after the step at t = 7.6 s", exclusive_minimum=0.0, maximum=4.0),
        Param("g_dis", 140.0, "rad/s", "disturbance observer cutoff (paper: 120-160)", exclusive_minimum=0.0,
              maximum=1000.0),
        Param("k_pp", PAPER_K_PP, "1/s", "position gain K_PP (eqs. 10, 12)", minimum=0.0),
        Param("k_vp", PAPER_K_VP, "N s/m", "velocity gain K_VP (eqs. 10, 12)", minimum=0.0),
        Param("k_pf", PAPER_K_PF, "paper units", "force gain K_PF (eqs. 8-11; x 1/4800 in SI, paper3_modes)",
              exclusive_minimum=0.0),
        Param("crossfade_s", 0.1, "s", "cross-fade time of a mode switch (Fig. 5 SW1/SW2)", exclusive_minimum=0.0,
              maximum=1.0),
        Param("wall_gap_mm", 8.0, "mm", "wall surface ahead of the fingertip at t = 0 (P_cmd reaches it at 0.6 + 3.0 gap / "
              "travel s: the paper's 3.0 s with the defaults)", exclusive_minimum=0.0, maximum=30.0),
        Param("travel_mm", 10.0, "mm", "P_cmd travel from t = 0.6 to 3.6 s (through the wall)",
              exclusive_minimum=0.0, maximum=40.0),
        Param("period_ms", 9.0, "ms", "control period = SYNC period (the rig's bus allows >= 8.87 ms)",
              minimum=0.25, maximum=20.0),
        Param("reference_period_ms", REFERENCE_PERIOD_MS, "ms", "control period of the reference run on the "
              "paper's direct bus (no bus budget: the paper's 0.25 ms takes about 4 times the wall time of 1 ms)",
              minimum=0.25, maximum=9.0),
        Param("reference_pad_stiffness", REFERENCE_PAD_STIFFNESS, "N/m", "fingertip layer of the reference run "
              "(the CAN rig's is 2000 N/m, what its 9 ms loop is stable on)", exclusive_minimum=0.0, maximum=1e6),
        Param("presliding_mrad", 0.0, "mrad", "gear friction's presliding displacement at the joint: 0 = MuJoCo's "
              "Coulomb frictionloss (Table I's 0.08 N m), > 0 = the presliding (LuGre) model with that theta_p",
              minimum=0.0, maximum=20.0),
        Param("presliding_damping_ratio", DEFAULT_DAMPING_RATIO, "", "bristle damping of the presliding model "
              "(damping ratio against the joint's armature; with presliding_mrad > 0 only)", minimum=0.0,
              maximum=2.0),
        Param("dome_pads", 0.0, "", "1 = domed pad faces (world option pad_face='dome'), 0 = the flat pads",
              minimum=0.0, maximum=1.0),
    ),
    run=run,
    validate=validate,
)

__all__ = ["EXPERIMENT", "FingerForcePosition", "JointPosture", "FingerSetup", "Gains", "fit_step"]
