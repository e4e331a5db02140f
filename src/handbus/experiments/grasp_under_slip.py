"""grasp-under-slip: the first paper's robot experiment (Figs. 8-9) on the emulated reference rig.

The object (m = 0.2 kg, mu = 0.4) stands on the ball-screw table. The fingers close on it
and the first paper's controller holds it: eq. 12 gives the reference grasp force
F_r = (f + k df)/mu + Fi from the friction force f the fingers feel, and the Fig. 7 PI force
servo tracks F_r over the velocity-mode amp, both run by the ControlLoop at the rig period.
Then the table moves down with acceleration a (0.3 and 2.0 m/s^2 as in the paper): the
weight passes from the table to the fingers, the object starts to slip, df > 0 raises F_r
well above F0 = f/mu until the slip stops, and F settles at f/mu + Fi.

f and F are per finger, as the paper writes eq. 12 (its eq. 9: m g = f1 + f2, F1 = F2):
f = (Fx_left + Fx_right)/2 and F = (Fz_left + Fz_right)/2 from the two F/T boards, so
F0 = f/mu is the least force each finger needs (m g / (2 mu) once the object hangs).
Averaging the two boards also halves the sensor noise that k df amplifies.

What the drivers cannot see comes from the emulator's world: the object's slip along the
fingertips (from the start of the table move) and whether it is still between them.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.controllers.catalog.close import (APPROACH_SPEED, BRAKING_RAD_S2, TOUCH_FORCE,  # noqa: F401
                                               TOUCH_SPEED, TOUCH_ZONE, CloseOnObject)
from handbus.controllers.catalog.force_servo import SERVO_LIMIT_RAD_S, fig7_servo  # noqa: F401
from handbus.controllers.catalog.paper1_slip_grasp import SlipGraspController
from handbus.controllers.catalog.roles import TwoFingerGripper
from handbus.controllers.laws.force_servo import ForceServoPI
from handbus.controllers.laws.grasp_force_law import ROBOT_CONTACT_FORCE, SLIP_GAIN, GraspForceLaw
from handbus.controllers.laws.stability import check_force_servo
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.experiments.base import (Check, Experiment, ExperimentContext, ExperimentError, ExperimentResult, cycle_while,
                                          Param)
from handbus.experiments.rig_constants import force_servo_plant
from handbus.experiments.runner import RIG_PERIOD_S
from handbus.rig_file import RigSpec

NAME = "grasp-under-slip"
GRAVITY = 9.81
#: The paper's two table accelerations (Figs. 8 and 9), m/s^2.
PAPER_ACCELERATIONS = (0.3, 2.0)
#: Gripper force the experiment may ask for in steady state, N per finger: half the
#: motor's rated 20 N, leaving the other half for the slip term of eq. 12.
MAX_STEADY_FORCE_N = 10.0

# -- closing on the object: handbus.controllers.catalog.close (the approach speeds, TOUCH_FORCE)
# -- timeline and evaluation -------------------------------------------------------------
#: Longest the fingers may take to touch the object, s of simulated time.
CLOSE_TIMEOUT_S = 1.5
#: Holding the object on the table before it moves: the servo settles on F = Fi.
SETTLE_S = 0.4
#: After the slip is caught: the servo's transient (95 % of a step in ~0.19 s at 2 ms,
#: force_servo.py) before F is compared with eq. 12.
TRANSIENT_S = 0.25
#: Not dropped: slip below this (m) and still pinched between both pads (or below half the
#: table travel when that is shorter: drop_slip_limit).
DROP_SLIP_M = 5e-3
#: Slip onset in the world: the object slid this far (m) along the pads, past their elastic
#: shear under the whole weight (20 kN/m per pad: 49 um at m g / 2).
SLIP_ONSET_M = 5e-5
#: Slip as the sensors see it: f/F at this share of mu (the paper's Fig. 3: f/F near mu).
SLIP_RATIO = 0.95
#: Force increase: F this far above its level before the move (N; ~20x the noise of F).
FORCE_RISE_N = 0.1
#: Eq. 12 tracked: RMS of F - F_r after the transient within this share of the mean F_r
#: (the F/T noise alone, amplified by k/mu = 20 in F_r, is ~1.5 % at the paper's numbers).
TRACKING_RMS_SHARE = 0.03
#: No sustained slip: how long F may stay under F0 = f/mu once the slip is caught (s).
UNDER_F0_MAX_S = 0.0


@dataclass
class Trace:
    """One acceleration's run, one sample per control period (t = 0: the table starts)."""

    acceleration: float
    t: list[float] = field(default_factory=list)
    grasp: list[float] = field(default_factory=list)       # F (N, per finger)
    friction: list[float] = field(default_factory=list)    # f (N, per finger)
    reference: list[float] = field(default_factory=list)   # F_r of eq. 12 (N)
    dv: list[float] = field(default_factory=list)          # dV of eq. 11 (N)
    command: list[float] = field(default_factory=list)     # servo output (motor rad/s)
    slip: list[float] = field(default_factory=list)        # object down the pads (m), world
    table: list[float] = field(default_factory=list)       # table position (m), driver
    move_end: float = math.nan
    end_between_fingers: bool = False
    end_pad_forces: tuple[float, float] = (math.nan, math.nan)
    end_object_speed: float = math.nan
    simulated_s: float = 0.0                               # the whole run, bring-up included
    touched_at: float = math.nan                           # simulated time of the touch

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k), dtype=float)
                for k in ("t", "grasp", "friction", "reference", "dv", "command", "slip", "table")}


# -- the controllers: handbus.controllers.catalog (close.CloseOnObject, paper1_slip_grasp) --
# -- parameters ---------------------------------------------------------------------------
PARAMS = (
    Param("mass", 0.2, "kg", "object mass (first paper: 0.2 kg)", exclusive_minimum=0.0, maximum=2.0),
    Param("mu", 0.4, "", "Coulomb friction of pads and object, and the mu of eqs. 11-12",
          exclusive_minimum=0.0, maximum=2.0),
    Param("contact_force", ROBOT_CONTACT_FORCE, "N", "Fi of eq. 12 (first paper's robot: 1.0 N)",
          exclusive_minimum=0.0, maximum=MAX_STEADY_FORCE_N),
    Param("slip_gain", SLIP_GAIN, "", "k of eq. 12 (first paper: 8.0)", minimum=0.0, maximum=50.0),
    Param("acceleration", None, "m/s^2", "table acceleration downward: one run at this (default: the paper's two)",
          exclusive_minimum=0.0, maximum=5.0, default_label="0.3 and 2.0 m/s^2"),
    Param("distance", 0.03, "m", "table travel down", exclusive_minimum=0.0, maximum=0.1),
    Param("hold_after", 0.5, "s", "recording after the table stopped", minimum=TRANSIENT_S + 0.1, maximum=10.0),
    Param("kp", None, "(rad/s)/N", "Fig. 7 PI force servo: proportional gain (default: critically damped at 2 ms)",
          minimum=0.0, default_label="critically damped"),
    Param("ki", None, "(rad/s)/(N s)", "Fig. 7 PI force servo: integral gain (default: critically damped at 2 ms)",
          minimum=0.0, default_label="critically damped"),
)


def servo_for(params: dict, period_s: float = RIG_PERIOD_S, spec: RigSpec | None = None) -> ForceServoPI:
    """Fig. 7's PI: critically damped for the plant of rig ``spec``'s [gripper] (the reference
    rig's when None) at ``period_s`` (force_servo.py) unless kp/ki are given (then setpoint
    weight 1, the textbook PI): the catalog's handbus.controllers.catalog.force_servo.fig7_servo
    with one period of command delay."""
    return fig7_servo({"kp": params.get("kp"), "ki": params.get("ki")}, period_s, force_servo_plant(spec))


def validate(params: dict) -> None:
    steady = params["mass"] * GRAVITY / (2.0 * params["mu"]) + params["contact_force"]
    if steady > MAX_STEADY_FORCE_N:
        raise ValueError(
            f"{NAME}: holding mass {params['mass']:g} kg at mu {params['mu']:g} takes "
            f"m g/(2 mu) + Fi = {steady:.2f} N per finger, more than the {MAX_STEADY_FORCE_N:g} N "
            f"this rig allows in steady state (half its rated 20 N: the slip term needs the rest); "
            f"lower --param mass or contact_force, or raise mu")
    servo = servo_for(params)
    try:
        check_force_servo(servo.kp, servo.ki, RIG_PERIOD_S, force_servo_plant())
    except ValueError as exc:
        raise ValueError(f"{NAME}: --param kp/ki: {exc}") from None


# -- the run ------------------------------------------------------------------------------
def _ft_devices(emu) -> dict:
    return {"gripper": emu.rig.servo(), "ft_left": emu.rig.ft("ft_left"), "ft_right": emu.rig.ft("ft_right")}


async def run_one(ctx: ExperimentContext, params: dict, acceleration: float, *,
                  report=lambda phase, fraction: None) -> Trace:
    trace = Trace(acceleration)
    emu = await ctx.open_rig(object_mass=params["mass"], object_friction=params["mu"])
    async with emu:
        rig, world = emu.rig, emu.world
        report("homing, taring", 0.0)
        await emu.prepare()
        loop = ControlLoop(_ft_devices(emu), StepTicker(rig.step, rig.period_s), rig.period_s,
                           bus_budget=emu.bus_budget())
        hand = TwoFingerGripper.of_rig(rig.spec)
        close = CloseOnObject(hand, world.grasp_geometry().motor_angle_at_contact)
        loop.activate(close)
        report("closing", 0.15)
        for _ in range(round(CLOSE_TIMEOUT_S / rig.period_s)):
            await loop.cycle()
            if close.touched:
                break
        else:
            raise ExperimentError(f"{NAME}: the fingers did not touch the object within {CLOSE_TIMEOUT_S:g} s "
                               f"(motor at {rig.servo().position:.2f} rad)")
        law = GraspForceLaw(params["mu"], params["contact_force"], params["slip_gain"])
        grasp = SlipGraspController(law, servo_for(params, rig.period_s, rig.spec), hand)
        loop.switch(close, grasp)
        trace.touched_at = world.time

        period = rig.period_s
        t_move = [math.nan]
        phase = ["holding on the table"]
        # Progress in simulated time against what the run will take (bring-up and closing
        # took world.time so far; the table move as if it accelerated all the way).
        expected = world.time + SETTLE_S + math.sqrt(2 * params["distance"] / acceleration) + params["hold_after"]

        def record() -> None:
            if len(trace.t) % 25 == 0:
                report(phase[0], min(0.99, world.time / expected))
            fl, fr = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
            trace.t.append(world.time)
            trace.friction.append(0.5 * (fl.wrench[0] + fr.wrench[0]))
            trace.grasp.append(0.5 * (fl.wrench[2] + fr.wrench[2]))
            trace.reference.append(grasp.reference)
            trace.dv.append(grasp.dv)
            trace.command.append(grasp.command)
            trace.table.append(rig.table().position)
            slip = 0.5 * (world.object_slip("left")[1] + world.object_slip("right")[1])
            trace.slip.append(-float(slip) if not math.isnan(t_move[0]) else 0.0)

        async def cycle() -> None:
            await loop.cycle()
            if grasp.name not in loop.active:
                # The loop stopped it (a fault, a refused command): say why, not "dropped".
                raise ExperimentError(f"{NAME}: the grasp controller was stopped: {loop.events[-1].detail}")
            record()

        for _ in range(round(SETTLE_S / period)):
            await cycle()
        world.mark_slip_reference()
        t_move[0] = world.time
        phase[0] = f"table down at {acceleration:g} m/s^2"
        await cycle_while(asyncio.create_task(rig.table().move_down(acceleration, params["distance"])), cycle)
        trace.move_end = world.time - t_move[0]
        phase[0] = "holding after the move"
        for _ in range(round(params["hold_after"] / period)):
            await cycle()
        trace.end_pad_forces = (world.contact_normal_force("left"), world.contact_normal_force("right"))
        half_height = float(world.model.geom("object").size[2])
        pad_z = 0.5 * (world.fingertip_position("left")[2] + world.fingertip_position("right")[2])
        trace.end_between_fingers = abs(float(world.object_position()[2]) - pad_z) < half_height
        trace.end_object_speed = float(np.linalg.norm(world.object_velocity()))
        trace.simulated_s = world.time
        loop.close()
    trace.t = [t - t_move[0] for t in trace.t]
    return trace


# -- evaluation ---------------------------------------------------------------------------
def _first(t: np.ndarray, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else math.nan


def _longest_run(mask: np.ndarray, period: float) -> float:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best * period


def drop_slip_limit(distance: float) -> float:
    """The slip (m) that counts as dropped on a table travel of ``distance`` m: DROP_SLIP_M,
    or half the travel when that is shorter: an object the fingers never caught rides the
    table down its whole travel, so on a 3 mm travel it slides 3 mm, not 5, and would have
    passed for held."""
    return min(DROP_SLIP_M, 0.5 * distance)


def evaluate(trace: Trace, params: dict, period: float = RIG_PERIOD_S) -> tuple[dict, list[Check]]:
    a = trace.arrays()
    t, F, f, Fr, slip = a["t"], a["grasp"], a["friction"], a["reference"], a["slip"]
    mu, Fi = params["mu"], params["contact_force"]
    F0 = f / mu
    moving = t >= 0
    F_before = float(np.mean(F[t < 0][-50:]))
    # Slip as the sensors see it (the paper's Fig. 3: f/F at mu), and as the world has it.
    sensed = _first(t, moving & (f >= SLIP_RATIO * mu * F))
    onset = _first(t, moving & (slip > SLIP_ONSET_M))
    # Caught: after the sensed slip, F stands Fi/2 above F0 again (half of eq. 12's margin).
    caught = _first(t, moving & (t > sensed) & (F - F0 >= 0.5 * Fi)) if math.isfinite(sensed) else 0.0
    rise = _first(t, moving & (F > F_before + FORCE_RISE_N))
    held_from = t >= (caught if math.isfinite(caught) else math.inf)
    tracked = t >= (caught if math.isfinite(caught) else math.inf) + TRANSIENT_S
    hanging = t >= trace.move_end + TRANSIENT_S
    rms = float(np.sqrt(np.mean((F[tracked] - Fr[tracked]) ** 2))) if tracked.any() else math.nan
    mean_ref = float(np.mean(Fr[tracked])) if tracked.any() else math.nan
    under = _longest_run(F[held_from] < F0[held_from], period) if held_from.any() else math.inf
    margin = float(np.min(F[held_from] - F0[held_from])) if held_from.any() else math.nan
    F0_hanging = float(np.mean(F0[hanging]))
    max_slip = float(np.max(slip))
    pads = trace.end_pad_forces
    tag = f"a = {trace.acceleration:g} m/s^2"
    metrics = {
        "acceleration_m_s2": trace.acceleration,
        "peak_grasp_force_N": float(np.max(F[moving])),
        "peak_reference_N": float(np.max(Fr[moving])),
        "F0_hanging_N": F0_hanging,
        "peak_F_over_F0": float(np.max(F[moving])) / F0_hanging,
        "final_F_over_F0": float(np.mean(F[hanging] / F0[hanging])),
        "weight_felt_N": 2.0 * float(np.mean(f[hanging])),
        "slip_distance_mm": 1e3 * max_slip,
        "final_slip_mm": 1e3 * float(slip[-1]),
        "slip_onset_world_s": onset,
        "slip_sensed_s": sensed,
        "slip_caught_s": caught,
        "force_rise_s": rise,
        "reaction_time_s": rise - onset,
        "tracking_rms_N": rms,
        "min_F_minus_F0_N": margin,
        "table_move_s": trace.move_end,
        "end_pad_normal_forces_N": list(pads),
        "end_object_speed_mm_s": 1e3 * trace.end_object_speed,
    }
    drop_slip = drop_slip_limit(params["distance"])
    held = max_slip < drop_slip and trace.end_between_fingers and min(pads) > 0.5 * Fi
    checks = [
        Check(f"{tag}: object not dropped (world)", held,
              f"slip {1e3 * max_slip:.2f} mm, pads {pads[0]:.2f}/{pads[1]:.2f} N, "
              f"{'between' if trace.end_between_fingers else 'NOT between'} fingers",
              f"slip < {1e3 * drop_slip:g} mm" + ("" if drop_slip == DROP_SLIP_M else
                                                   f" (half the {1e3 * params['distance']:g} mm table travel)")
              + f", both pads > {0.5 * Fi:g} N, between fingers"),
        Check(f"{tag}: F follows eq. 12", rms <= TRACKING_RMS_SHARE * mean_ref,
              f"RMS(F - F_r) {rms:.3f} N at F_r {mean_ref:.2f} N",
              f"<= {100 * TRACKING_RMS_SHARE:g} % of F_r from {TRANSIENT_S:g} s after caught"),
        Check(f"{tag}: F >= F0 = f/mu, no sustained slip", math.isfinite(caught) and under <= UNDER_F0_MAX_S,
              f"caught at {1e3 * caught:.0f} ms, then min F - F0 {margin:+.2f} N" if math.isfinite(caught)
              else "slip never caught (F stayed near f/mu)",
              "F >= F0 at every sample after caught (F - F0 >= Fi/2)"),
    ]
    return metrics, checks


# -- figure -------------------------------------------------------------------------------
def plot(traces: list[Trace], params: dict, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handbus.experiments.figure_layout import save_figure

    rows = 4
    fig, axes = plt.subplots(rows, len(traces), figsize=(6.2 * len(traces), 10.5), sharex="col", squeeze=False,
                             gridspec_kw={"height_ratios": [2.2, 1, 1, 1]})
    mu = params["mu"]
    for col, trace in enumerate(traces):
        a = trace.arrays()
        t = a["t"]
        ax = axes[:, col]
        ax[0].plot(t, a["reference"], color="0.55", lw=0.9, label="F_r, eq. 12")
        ax[0].plot(t, a["grasp"], color="C0", lw=1.4, label="F grasp force (F/T Fz)")
        ax[0].plot(t, a["friction"] / mu, color="C3", lw=1.0, ls="--", label="F0 = f/mu")
        ax[0].plot(t, a["friction"], color="C2", lw=1.2, label="f friction force (F/T Fx)")
        ax[0].set_ylabel("force per finger [N]")
        ax[0].legend(loc="upper left", fontsize=8)
        ratio = np.where(a["grasp"] > 0.05, a["friction"] / np.maximum(a["grasp"], 0.05), np.nan)
        ax[1].plot(t, ratio, color="C4", lw=1.0, label="f/F")
        ax[1].axhline(mu, color="k", ls=":", lw=0.8, label=f"mu = {mu:g}")
        ax[1].set_ylabel("f/F")
        ax[1].set_ylim(-0.05, max(0.6, 1.3 * mu))
        ax[1].legend(loc="upper left", fontsize=8)
        ax[2].plot(t, a["dv"], color="C1", lw=1.0, label="dV = df - mu dF (eq. 11, over 10 ms)")
        ax[2].axhline(0.0, color="k", lw=0.5)
        ax[2].set_ylabel("dV [N]")
        ax[2].legend(loc="upper left", fontsize=8)
        ax[3].plot(t, 1e3 * a["slip"], color="C5", lw=1.2, label="object slip down the pads (emulator world)")
        ax[3].plot(t, 1e3 * (a["table"] - a["table"][0]) / 10.0, color="0.4", ls=":", lw=1.0,
                   label="table position / 10 (driver)")
        ax[3].set_ylabel("mm")
        ax[3].set_xlabel("time from the start of the table move [s]")
        ax[3].legend(loc="lower left", fontsize=8)
        for axis in ax:
            axis.axvspan(0.0, trace.move_end, color="0.92", zorder=0)
            axis.grid(True, alpha=0.3)
        ax[0].set_title(f"a = {trace.acceleration:g} m/s^2 (Fig. {8 if trace.acceleration < 1 else 9} of the paper)"
                        if trace.acceleration in PAPER_ACCELERATIONS else f"a = {trace.acceleration:g} m/s^2")
    fig.suptitle(f"grasp-under-slip (first paper, Figs. 8-9): eq. 12 + Fig. 7 PI servo on the emulated rig\n"
                 f"m = {params['mass']:g} kg, mu = {mu:g}, Fi = {params['contact_force']:g} N, "
                 f"k = {params['slip_gain']:g}, table {1e3 * params['distance']:g} mm down (shaded)", fontsize=11)
    return save_figure(fig, path, dpi=110)      # titles and labels inside the figure


async def run(ctx: ExperimentContext, params: dict) -> ExperimentResult:
    accelerations = PAPER_ACCELERATIONS if params.get("acceleration") is None else (params["acceleration"],)
    traces = []
    for i, acceleration in enumerate(accelerations):
        def report(phase: str, fraction: float, i=i, acceleration=acceleration) -> None:
            ctx.progress(f"a={acceleration:g}: {phase}", (i + fraction) / len(accelerations))
        traces.append(await run_one(ctx, params, acceleration, report=report))
    metrics: dict = {"per_acceleration": {}}
    checks: list[Check] = []
    simulated = 0.0
    for trace in traces:
        m, c = evaluate(trace, params)
        metrics["per_acceleration"][f"{trace.acceleration:g}"] = m
        checks += c
        simulated += trace.simulated_s
    servo = servo_for(params)
    metrics["controller"] = {"f_and_F": "per finger: mean of the two boards' Fx and Fz", "period_s": RIG_PERIOD_S,
                             "kp": servo.kp, "ki": servo.ki, "setpoint_weight": servo.setpoint_weight,
                             "output_limit_rad_s": servo.output_limit}
    ctx.progress("drawing the figure", 0.99)
    figure = plot(traces, params, ctx.out_dir / f"{NAME}.png")
    ctx.progress("done", 1.0)
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=simulated)


EXPERIMENT = Experiment(
    name=NAME,
    paper="first paper, Figs. 8-9",
    summary="eq. 12 grasp force + Fig. 7 PI servo hold the object while the table drops at 0.3 and 2.0 m/s^2",
    params=PARAMS,
    run=run,
    validate=validate,
)
