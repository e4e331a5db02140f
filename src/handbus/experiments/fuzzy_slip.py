"""`fuzzy-slip` (fifth paper, Fig. 4): FLC2 closes the grasp while the object slips.

The fingers hold the object lightly, 2 N per finger (FLC2's "sp" set, 0.82 of the minimum
m g / (2 mu) = 2.45 N: too little to carry it). Then the table starts down at a = 0.3 m/s^2 and
at the same moment FLC2 (Table III: applied force and slip rate -> motor voltage, centre of
gravity) takes over the gripper: the load moves onto the fingertips, the object starts to
slip, FLC2 squeezes until friction carries it and settles at its no-slip force. The paper's
Fig. 4 is the law's own curve, applied torque against slip rate; here is the law in the loop
on the emulated rig, and the same static curve.

Choices (the paper gives none of these; its figures with the membership functions are lost):
- Inputs. "Applied force" is the measured grasp force, the mean F/T Fz of both fingertips.
  "Slip rate" comes from the F/T too: the rate of change of the friction force f (Fx of both
  boards: the load the fingers carry) over the fingertip pads' shear stiffness,
  v = max(0, df/dt) / (2 k_t), k_t = 2e4 N/m per pad (the rubber's 50 um per N; the model's
  value when the emulator exposes it, docs/rig_model.md otherwise), df/dt over 10 ms. While
  the contact sticks the pads' shear is the object's motion relative to the fingertip, so
  this is the incipient slip as the load moves onto the fingers (what human FA-I afferents
  feel); once the contact slides, friction sits at mu N at any speed and the F/T cannot tell
  how fast: the estimate then sees only mu dN, and here reads about half the true peak slip
  rate (the figure shows both). Only slip downward counts: a falling friction force is the
  load leaving the fingers. The world's ground-truth slip is used for the checks only.
- Membership ranges: fuzzy.py's force sets (0/2/4/6 N peaks) and voltage sets (-2..12 V); the
  slip-rate sets span 0..10 mm/s (AN at 2.5 mm/s), the incipient slip rates this estimate
  reaches: sqrt(2 a x) with x the pads' shear under the load, 5 mm/s at 0.3 m/s^2 for the
  full weight. With no slip FLC2 gives 0 V only at the "pos" peak, 4 N: that is the force
  this controller holds at (it is not adaptive, as the paper says), 1.63 times the minimum.
  Below the "sp" set Table III's "zero force" column lowers the effort as slip grows
  (VVL, VL, L, ...): no contact yet means close fast anyway; hence the 2 N start.
- Voltage to the velocity-mode amp: the motor voltage is "directly proportional to the motor
  torque" (the paper), and in velocity mode torque means speed (fourth paper: zero command
  holds the grasp where it is), so speed = `speed_per_volt` * V at the motor shaft, 0.05 rad/s
  per V by default: 12 V closes at 0.6 rad/s (0.12 mm/s at each fingertip, 38 N/s against the
  object). Near the hold force FLC2 falls 3 V per N, so the no-slip force loop has a time
  constant of 1 / (3 * 0.05 * 63 N/rad) = 0.1 s, well clear of the amp's 6 ms lag (63 N/rad:
  Kx as the squeezed velocity servo delivers it, see force_step). A DC motor's own no-load
  speed, V / Kt = 43 rad/s per V, would slam the fingers into the object.
- The loop runs at the rig's SYNC period, 2 ms.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.controllers.catalog.paper5_fuzzy_grasp import (PAD_SHEAR_STIFFNESS, SLIP_WINDOW,  # noqa: F401
                                                            FrictionSlipRate, FuzzySlipGrasp)
from handbus.controllers.catalog.roles import TwoFingerGripper
from handbus.controllers.laws.fuzzy import FLC2
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.experiments.rig_constants import gripper_constants
from handbus.experiments.base import (Check, Experiment, ExperimentContext, ExperimentError, ExperimentResult,
                                          Param)
from handbus.experiments.force_step import (gripper_devices, opened_rig, prepare_gripper,
                                                touch_object)

NAME = "fuzzy-slip"
GRAVITY = 9.81
#: The reference gripper's rated grasp force per finger (N; second paper: 20 N at the fingers).
RATED_GRASP_FORCE = 20.0
# PAD_SHEAR_STIFFNESS (one pad's k_t when the rig does not say) and SLIP_WINDOW (the friction
# derivative over 5 SYNC periods, 10 ms: one F/T count, 0.0061 N, reads 0.015 mm/s, far under
# FLC2's first slip set) are the catalog's (paper5_fuzzy_grasp).
#: Zero slip, for the checks: below this (m/s) the estimate is F/T noise (20 counts/s).
SLIP_NOISE_FLOOR = 3e-4
#: Table III's min/max inference dips against the slip trend between force sets at low slip,
#: by up to 0.50 V between sp and pos (measured on a fine grid, handbus/controllers/laws/fuzzy.py).
TABLE_III_DIP_V = 0.5
#: The table drop (m) and how long to keep recording after the table stopped (s).
TABLE_DROP_M = 0.02
#: Ground-truth slip rate (m/s) below which the object rests on the fingertips.
AT_REST = 1e-3


# FrictionSlipRate and FuzzySlipGrasp (FLC2 on the gripper): handbus.controllers.catalog.paper5_fuzzy_grasp.


@dataclass
class Trace:
    t: list[float] = field(default_factory=list)
    force: list[float] = field(default_factory=list)
    friction: list[float] = field(default_factory=list)
    slip_rate: list[float] = field(default_factory=list)
    voltage: list[float] = field(default_factory=list)
    command: list[float] = field(default_factory=list)
    true_slip: list[float] = field(default_factory=list)     # m down the fingertips (world)
    table: list[float] = field(default_factory=list)         # m, table driver position

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=float)


def _true_slip(world) -> float:
    if world is None:
        return math.nan
    return -0.5 * float(world.object_slip("left")[1] + world.object_slip("right")[1])


async def record_run(opened, params: dict[str, float], progress=lambda f: None) -> tuple[Trace, FuzzySlipGrasp, dict]:
    rig, world = opened.rig, opened.world
    constants = gripper_constants(rig.spec, world)
    k_t = world.pad_friction_gains.k_t if world is not None else PAD_SHEAR_STIFFNESS
    await prepare_gripper(rig)
    await touch_object(rig, constants, params["touch_force"])
    flc = FLC2(force_range=params["force_range"], slip_rate_range=params["slip_rate_range"])
    ctl = FuzzySlipGrasp(flc, FrictionSlipRate(2.0 * k_t, rig.period_s), params["speed_per_volt"],
                         TwoFingerGripper.of_rig(rig.spec))
    loop = ControlLoop(gripper_devices(rig), StepTicker(rig.step, rig.period_s), rig.period_s)
    if world is not None:
        world.mark_slip_reference()
    loop.activate(ctl)
    trace = Trace()
    table = rig.table()
    move = asyncio.create_task(table.move_down(params["table_acceleration"], TABLE_DROP_M))
    expected_move_s = 2.0 * math.sqrt(2.0 * TABLE_DROP_M / params["table_acceleration"])
    after = round(params["hold_s"] / rig.period_s)
    k, remaining = 0, None
    try:
        while remaining is None or remaining > 0:
            await loop.cycle()
            if not loop.active:
                raise ExperimentError(f"FLC2 was stopped: {loop.events[-1].detail}")
            trace.t.append(k * rig.period_s)
            trace.force.append(ctl.force)
            trace.friction.append(ctl.friction)
            trace.slip_rate.append(ctl.slip_rate)
            trace.voltage.append(ctl.voltage)
            trace.command.append(ctl.command)
            trace.true_slip.append(_true_slip(world))
            trace.table.append(table.position)
            k += 1
            if remaining is None and move.done():
                await move           # raises if the move failed
                remaining = after
                move_s = k * rig.period_s
            elif remaining is not None:
                remaining -= 1
            if k % 50 == 0:
                progress(min(1.0, k * rig.period_s / (expected_move_s + params["hold_s"])))
    finally:
        if not move.done():
            move.cancel()
        loop.close()
    info = {"table_move_s": move_s, "pad_shear_stiffness_N_per_m": k_t,
            "min_grasp_force_N": world.min_grasp_force() if world is not None else
            params["object_mass"] * GRAVITY / (2.0 * params["object_friction"])}
    return trace, ctl, info


def static_sweep(flc: FLC2, forces: dict[str, float], top: float,
                 n: int = 81) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """FLC2's voltage over slip rates 0..top at each of ``forces`` (the paper's Fig. 4)."""
    rates = np.linspace(0.0, top, n)
    return {label: (rates, np.array([flc.infer(f, r).output for r in rates])) for label, f in forces.items()}


def evaluate(trace: Trace, flc: FLC2, info: dict, params: dict[str, float]) -> tuple[list[Check], dict, dict]:
    t, force, slip, volts = (trace.array(n) for n in ("t", "force", "slip_rate", "voltage"))
    true_slip, friction = trace.array("true_slip"), trace.array("friction")
    hold = flc.hold_force
    top = flc.slip_rate.peaks[-1]
    sweep = static_sweep(flc, {"sp": flc.applied_force.peaks[1], "pos (hold)": hold, "lp": flc.applied_force.peaks[3]},
                         1.25 * top)
    rates, at_hold = sweep["pos (hold)"]
    rises = np.diff(at_hold)

    # the law on the recorded data: the voltage the recorded slip rate adds over no slip
    no_slip = np.array([flc.infer(f, 0.0).output for f in force])
    added = volts - no_slip
    slipping = slip > SLIP_NOISE_FLOOR
    corr = float(np.corrcoef(slip[slipping], added[slipping])[0, 1]) if slipping.sum() > 2 else math.nan
    tail = t >= t[-1] - 0.2
    rest = np.abs(np.gradient(true_slip, t))[tail] if np.all(np.isfinite(true_slip)) else np.array([math.nan])
    f_min = info["min_grasp_force_N"]
    final_force = float(np.mean(force[tail]))
    ratio = final_force / f_min
    weight = params["object_mass"] * GRAVITY
    carried = float(np.mean(friction[tail]))
    checks = [
        Check("static sweep at the hold force: zero effort at zero slip", abs(at_hold[0]) < 1e-9,
              f"{at_hold[0]:.2e} V at {hold:g} N, 0 m/s", "0 V"),
        Check("static sweep at the hold force: effort rises with slip rate",
              bool(np.all(rises >= -1e-9)) and at_hold[-1] > 1.0,
              f"0 -> {at_hold[-1]:.2f} V over 0..{1000 * rates[-1]:.0f} mm/s, smallest step {rises.min():+.3f} V",
              "never falls, rises by > 1 V"),
        Check("recorded data: the most slip got the most effort from the slip input",
              bool(slipping.any()) and int(np.argmax(added)) == int(np.argmax(slip)) and float(np.max(added)) > 0.5,
              f"+{np.max(added):.2f} V added at the peak slip rate {1000 * np.max(slip):.2f} mm/s "
              f"(correlation {corr:.2f} over {int(slipping.sum())} slipping samples)",
              "the largest added effort, > 0.5 V, at the largest slip rate"),
        Check("recorded data: the slip input never takes effort away beyond Table III's dip",
              bool(slipping.any()) and float(np.min(added[slipping])) >= -TABLE_III_DIP_V,
              f"smallest added {np.min(added[slipping]):+.2f} V", f">= -{TABLE_III_DIP_V:g} V"),
        Check("recorded data: zero effort once the slip stopped", abs(float(np.mean(volts[tail]))) < 0.1 and
              float(np.max(slip[tail])) <= SLIP_NOISE_FLOOR,
              f"{np.mean(volts[tail]):+.3f} V, slip rate <= {1000 * np.max(slip[tail]):.3f} mm/s (last 0.2 s)",
              "|V| < 0.1 V with slip rate below the F/T noise"),
        Check("grasp holds: object at rest on the fingertips (world)", bool(np.all(rest < AT_REST)),
              f"{1000 * float(np.max(rest)):.3f} mm/s (last 0.2 s)", f"< {1000 * AT_REST:g} mm/s"),
        Check("grasp holds: slip distance bounded (world)", float(np.nanmax(true_slip)) < 0.5 * TABLE_DROP_M,
              f"{1000 * float(np.nanmax(true_slip)):.2f} mm of {1000 * TABLE_DROP_M:g} mm table travel",
              f"< {500 * TABLE_DROP_M:g} mm: the object left the table"),
        Check("grasp holds: the fingers carry the weight (F/T friction)", abs(carried - weight) < 0.05 * weight,
              f"{carried:.3f} N vs m g = {weight:.3f} N", "within 5 %"),
        Check("final grasp force close to the minimum m g / (2 mu)", 1.0 <= ratio <= 2.0,
              f"{final_force:.3f} N = {ratio:.3f} x {f_min:.3f} N (humans 1.1-1.4)",
              "1.0-2.0: >= 1 or friction cannot carry it; <= 2 as FLC2 holds at its fixed 'pos' set"),
    ]
    metrics = {
        "final_grasp_force_N": round(final_force, 4), "min_grasp_force_N": round(f_min, 4),
        "force_over_minimum": round(ratio, 4), "peak_grasp_force_N": round(float(np.max(force)), 4),
        "peak_force_over_minimum": round(float(np.max(force)) / f_min, 4),
        "flc2_hold_force_N": hold, "max_slip_mm": round(1000 * float(np.nanmax(true_slip)), 3),
        "final_slip_mm": round(1000 * float(true_slip[-1]), 3),
        "peak_slip_rate_estimate_mm_s": round(1000 * float(np.max(slip)), 3),
        "peak_true_slip_rate_mm_s": round(1000 * float(np.nanmax(np.gradient(true_slip, t))), 2),
        "peak_effort_V": round(float(np.max(volts)), 3), "final_effort_V": round(float(np.mean(volts[tail])), 4),
        "slip_effort_correlation": round(corr, 4), "weight_carried_N": round(carried, 4),
        "table_move_s": info["table_move_s"], "pad_shear_stiffness_N_per_m": info["pad_shear_stiffness_N_per_m"],
        "static_sweep_at_hold_V": [round(float(v), 4) for v in at_hold[:: max(1, len(at_hold) // 20)]],
    }
    return checks, metrics, sweep


def plot(trace: Trace, sweep, info: dict, flc: FLC2, speed_per_volt: float, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handbus.experiments.figure_layout import save_figure

    t = trace.array("t")
    force, volts, slip = trace.array("force"), trace.array("voltage"), trace.array("slip_rate")
    no_slip = np.array([flc.infer(f, 0.0).output for f in force])
    true_rate = np.gradient(trace.array("true_slip"), t)
    zoom = (0.0, min(float(t[-1]), 0.1))
    fig, axes = plt.subplots(4, 1, figsize=(9.0, 12.0))
    ax = axes[0]
    ax.plot(t, force, "b-", lw=1.2, label="grasp force (F/T Fz, mean of both): FLC2 input")
    ax.plot(t, trace.friction, "g-", lw=1.0, label="friction force f (F/T Fx, both): the load carried")
    ax.axhline(info["min_grasp_force_N"], color="r", ls="--", lw=0.9, label="minimum m g / (2 mu)")
    ax.axhline(flc.hold_force, color="0.4", ls=":", lw=0.9, label="FLC2 'pos' set (0 V at no slip)")
    ax.set_ylabel("force [N]")
    ax.set_title("(a) applied force")
    ax.legend(loc="lower right", fontsize=8)

    def slip_panel(ax, legend: bool):
        ax.plot(t, 1000 * slip, "b-", lw=1.2, label="slip rate from the F/T, max(0, df/dt) / 2 k_t: FLC2 input")
        ax.plot(t, 1000 * true_rate, "k:", lw=1.0, label="true slip rate (emulator; checks only)")
        if legend:
            ax.set_ylabel("slip rate [mm/s]")
            ax.legend(loc="upper right", fontsize=8)

    def effort_panel(ax, legend: bool):
        ax.plot(t, volts, "b-", lw=1.2, label="FLC2 motor voltage (effort)")
        ax.plot(t, no_slip, "c--", lw=1.0, label="FLC2 at the same force without the slip input")
        if legend:
            ax.set_ylabel("effort [V]")
            ax.legend(loc="upper right", fontsize=8)

    slip_panel(axes[1], True)
    axes[1].set_title("(b) slip rate")
    effort_panel(axes[2], True)
    axes[2].set_title("(c) motor effort")
    axes[2].set_xlabel("time from FLC2 start = table start [s]")
    twin = axes[2].twinx()   # the same curve read as the amp's command
    lo, hi = axes[2].get_ylim()
    twin.set_ylim(lo * speed_per_volt, hi * speed_per_volt)
    twin.set_ylabel("velocity command [rad/s]")
    for ax, draw in ((axes[1], slip_panel), (axes[2], effort_panel)):
        inset = ax.inset_axes([0.13, 0.3, 0.3, 0.58])
        draw(inset, False)
        inset.set_xlim(*zoom)
        inset.set_title(f"first {1000 * zoom[1]:.0f} ms", fontsize=8)
        inset.tick_params(labelsize=7)
        inset.grid(True, alpha=0.3)
    for ax in axes[:3]:
        ax.axvspan(0.0, info["table_move_s"], color="0.92")
    ax = axes[3]
    labels = {"sp": 1, "pos (hold)": 2, "lp": 3}
    for label, (rates, curve) in sweep.items():
        ax.plot(1000 * rates, curve, lw=1.5, label=f"FLC2 at {label} = {flc.applied_force.peaks[labels[label]]:g} N")
    dots = ax.scatter(1000 * slip, volts, s=6, c=force, cmap="viridis", label="recorded (slip rate, effort)")
    fig.colorbar(dots, ax=ax, label="recorded grasp force [N]", pad=0.01)
    ax.set_xlabel("slip rate [mm/s]")
    ax.set_ylabel("effort [V]")
    ax.set_title("(d) effort for a given slip rate (the paper's Fig. 4): the law, and the run")
    ax.legend(loc="lower right", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle("fuzzy-slip (fifth paper, Fig. 4): FLC2 closes the grasp as the table drops (shaded: table moving)")
    return save_figure(fig, path, dpi=110)      # titles and labels inside the figure


def validate(params: dict[str, float]) -> None:
    """Before anything moves: an object the gripper can hold at all, and a light start."""
    need = params["object_mass"] * GRAVITY / (2.0 * params["object_friction"])
    if need > RATED_GRASP_FORCE:
        raise ValueError(f"object_mass {params['object_mass']:g} kg with object_friction {params['object_friction']:g} "
                         f"needs {need:.2f} N per finger, more than the gripper's rated {RATED_GRASP_FORCE:g} N: "
                         f"lower the mass or raise the friction")
    hold = params["force_range"] / 2.0
    if params["touch_force"] >= hold:
        raise ValueError(f"touch_force {params['touch_force']:g} N must be below FLC2's hold force "
                         f"force_range / 2 = {hold:g} N, or FLC2 has nothing to close")


async def run(ctx: ExperimentContext, params: dict[str, float]) -> ExperimentResult:
    ctx.progress("preparing the rig", 0.0)
    async with opened_rig(ctx, object_mass=params["object_mass"], object_friction=params["object_friction"]) as opened:
        if opened.world is None:
            raise ExperimentError("fuzzy-slip checks the grasp against the emulator's ground truth (object slip): "
                               "it needs the emulated rig's world, which this rig does not expose")
        trace, ctl, info = await record_run(opened, params, lambda f: ctx.progress("table moving, FLC2 on", f))
        simulated = opened.world.time
    ctx.progress("done", 1.0)
    checks, metrics, sweep = evaluate(trace, ctl.flc, info, params)
    metrics["mapping"] = {
        "applied_force": "mean F/T Fz of both fingertips (N)",
        "slip_rate": "max(0, d(Fx_left + Fx_right)/dt over 10 ms) / (2 k_t), k_t per pad",
        "effort_to_amp": f"velocity command = {params['speed_per_volt']:g} rad/s per V at the motor shaft",
        "loop_period_s": opened.rig.period_s,
    }
    figure = plot(trace, sweep, info, ctl.flc, params["speed_per_volt"], Path(ctx.out_dir) / f"{NAME}.png")
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=float(simulated))


EXPERIMENT = Experiment(
    name=NAME,
    paper="fifth paper, Fig. 4",
    summary="FLC2 (force, slip rate -> motor voltage) closes the grasp while the table drops: effort rises with "
            "slip rate, zero at no slip; the grasp holds near the minimum force",
    params=(
        Param("table_acceleration", 0.3, "m/s^2", "table acceleration downward", exclusive_minimum=0.0, maximum=5.0),
        Param("object_mass", 0.2, "kg", "object mass", exclusive_minimum=0.0, maximum=1.0),
        Param("object_friction", 0.4, "", "pad-object friction coefficient mu", exclusive_minimum=0.0, maximum=2.0),
        Param("touch_force", 2.0, "N", "grasp force per finger before FLC2 takes over (default: FLC2's 'sp' set, "
              "0.82 of the minimum)", exclusive_minimum=0.1, maximum=20.0),
        Param("force_range", 8.0, "N", "FLC2 applied-force universe (sets at 0, 1/4, 1/2, 3/4 of it; holds at 1/2)",
              exclusive_minimum=0.0, maximum=40.0),
        Param("slip_rate_range", 0.010, "m/s", "FLC2 slip-rate universe (the 'large' set's peak)",
              exclusive_minimum=0.0,
              maximum=1.0),
        Param("speed_per_volt", 0.05, "rad/s/V", "velocity command per volt of FLC2 output", exclusive_minimum=0.0,
              maximum=2.0),
        Param("hold_s", 1.0, "s", "recording after the table stopped", minimum=0.3, maximum=30.0),
    ),
    run=run,
    validate=validate,
)
