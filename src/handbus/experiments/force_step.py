"""`force-step` (fourth paper, Fig. 6): the grasp-force PI-D on the velocity-mode gripper.

The reference gripper squeezes the rigid object standing on the table. The desired grasp force
steps aperiodically between 0.5 N and 4.5 N (0.5 -> 4.5 -> 0.5 -> 4.5 N, holds of uneven length)
and the fourth paper's controller follows it, once with k_gp = 0.1 and once with 0.3
(k_gi = 1e-5, k_gd = 0.25): eq. 10 gives the command force, eq. 9 the motor torque, eq. 1 (the
velocity-torque transformer) the velocity command for the amplifier in cyclic synchronous
velocity. The loop runs at the paper's 250 Hz: the rig's SYNC period is 2 ms, so the control
loop ticks every second SYNC (the command is held over both; the rig keeps its 2 ms period,
which the bus budget was made for).

The paper's numbers are for its own hand. On ours:
- Jacobian (eq. 9). Both fingertips ride on the one motor, each k2 = 2e-4 m per motor radian
  along its grasp direction (thumb-to-index is the finger axis: the F/T z axes face each
  other). Each fingertip's eq. 9 gives k2 lambda_c; both act on the same joint, so
  tau = 2 k2 lambda_c (the static torque that squeezes each finger with lambda_c).
- lambda (eq. 11) is the mean of the two F/T boards' Fz (u^T f_ext, u = sensor z); p_dot_g
  (eq. 10) is one fingertip's closing speed, k2 * motor speed.
- The amp (second paper, eq. 7: a PI velocity loop over J_m w' = tau - B_m w, J_m = 1.0e-5
  kg m^2, B_m = 1.19e-3 N m s/rad at the motor shaft) gives way to the finger springs while it
  squeezes: it delivers Ki / (Ki + 2 k2 Kx) = 0.79 of a commanded speed (63 of the 80 N/rad,
  measured on the rig) with a 6 ms lag (`GripperConstants.squeezed_velocity_servo`).
- J_eff and B_eff (eq. 1) are the transformer's virtual joint, the paper's J_m N^2 and B_m N^2
  of its own hand. Our motor's constants (at the shaft the amp commands, N = 1) would make
  every gain overdamped: J_m/B_m = 8.4 ms is far quicker than the paper's hand, so k_gp = 0.3
  gives zeta = 1.0 on the sampled loop (`stability.grasp_pid_poles`) and cannot overshoot, and
  B_m makes k_gp = 0.1 reach 95 % only after 1.4 s (time constant 0.46 s), not "within one
  second". The paper's k_gp are dimensionless, its plant unknown; what it reports of set 1
  fixes both constants instead: k_gp = 0.1 critically damped (no overshoot) with 95 % of a
  step after 0.8 s (its 1 s, with a margin). That gives B_eff = 0.71 B_m and J_eff = 6.5 J_m
  (`design_transformer`). Set 2 is then the test: tripling k_gp predicts zeta = 0.57 (an 11 %
  overshoot, Fig. 6c's "too much") and a three times faster rise.
- k_gd acts on metres per second: at our fingertip speeds (mm/s) it adds < 1e-3 N, so it is
  kept as in the paper but does nothing visible (it does little on the paper's hand too).
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, AsyncIterator

import numpy as np

from handbus.controllers.catalog.paper4_pid_grasp import (DESIGN_SETTLING_S, GraspForceStep,  # noqa: F401
                                                          GripperConstants, TransformerDesign, design_transformer,
                                                          grasp_axis_plant, predicted_loop)
from handbus.controllers.catalog.roles import TwoFingerGripper
from handbus.controllers.laws.stability import check_grasp_force_pid
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.protocol.cia402 import Mode
from handbus.experiments.rig_constants import gripper_constants, reference_spec
from handbus.experiments.base import (Check, Experiment, ExperimentContext, ExperimentError, ExperimentResult,
                                          Param)

NAME = "force-step"
#: The paper's loop rate, 250 Hz.
CONTROL_PERIOD_S = 0.004
#: Uneven holds of the desired force, as multiples of the `segment_s` parameter: 0.5 N first,
#: then 4.5 N, 0.5 N, 4.5 N ("given aperiodically").
HOLDS = (0.5, 1.0, 1.4, 1.2)
#: Settled (for the ripple): the last this many seconds of each hold after the first.
STEADY_WINDOW_S = 0.3
#: "No overshoot": below this share of the step (a 4 N step: 0.08 N, 13 F/T counts).
NO_OVERSHOOT = 0.02
#: "Reached": within this share of the step of the target (4 N step: 0.2 N).
REACHED_BAND = 0.05
#: The paper's steady ripple of the measured force (Fig. 6a) and of the command force (6b).
PAPER_RIPPLE_N = 0.15
PAPER_COMMAND_RIPPLE_N = 0.015

# -- shared with the other gripper experiments (fuzzy_slip) --------------------------------

#: Both fingers feel the object: Fz above this on both boards (N).
TOUCH_FORCE = 0.1
#: Approach: fast through free space, slowly for the last SLOW_ZONE motor radians (rad/s, rad).
APPROACH_SPEED = 60.0
TOUCH_SPEED = 8.0
SLOW_ZONE = 3.0
#: Proportional force servo used to settle the touch force before a controller takes over,
#: (rad/s)/N: with Kx = 80 N/rad a 12.5 ms force time constant, under the amp's lag.
SETTLE_GAIN = 1.0
SETTLE_TOLERANCE = 0.03
SETTLE_CYCLES = 25


# GripperConstants (the drive train, a rig property): handbus.controllers.catalog.paper4_pid_grasp.


@dataclass
class OpenedRig:
    rig: Any                     # handbus.devices.rig.Rig, brought up, lock-step
    world: Any | None            # the emulator's world: ground truth for checks only


@contextlib.asynccontextmanager
async def opened_rig(ctx: ExperimentContext, **world_overrides) -> AsyncIterator[OpenedRig]:
    """``ctx.open_rig(**world_overrides)``, unpacked and closed again.

    The runner's opener returns an EmulatedRig: ``.rig`` the host Rig, ``.world`` the emulator's
    world, ``close()`` for both. A plain Rig (real hardware) has no world and its own close()."""
    if ctx.open_rig is None:
        raise ExperimentError("this experiment needs a rig: ExperimentContext.open_rig is not set "
                              "(run it with `handctl run NAME`, which provides the emulated rig)")
    opened = await ctx.open_rig(**world_overrides)
    try:
        yield OpenedRig(getattr(opened, "rig", opened), getattr(opened, "world", None))
    finally:
        try:
            await opened.close()
        finally:
            close_emulator = getattr(opened, "close_emulator", None)   # idempotent; a no-op after close()
            if close_emulator is not None:
                done = close_emulator()
                if inspect.isawaitable(done):
                    await done


async def prepare_gripper(rig) -> None:
    """Home the table where it stands (profile position afterwards, ready to move), tare both
    F/T boards with the fingers open, enable the gripper in cyclic synchronous velocity."""
    async with rig.ticking():
        table = rig.table()
        await table.enable(Mode.HOMING)
        await table.home(method=35)
        await table.enable(Mode.PROFILE_POSITION)
        # both at once: each averages its own stream (one after the other costs 0.2 s more)
        await asyncio.gather(*(rig.ft(name).tare(100, progress=False) for name in ("ft_left", "ft_right")))
        await rig.servo().enable(Mode.CYCLIC_SYNC_VELOCITY)


def grasp_force(rig) -> float:
    """Mean F/T Fz of both fingertips (N): the grasp force per finger the drivers see."""
    left, right = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
    if left is None or right is None:
        raise ExperimentError("no valid F/T sample from ft_left/ft_right: are the F/T streams running?")
    return 0.5 * (float(left.wrench[2]) + float(right.wrench[2]))


async def touch_object(rig, constants: GripperConstants, force: float, *, timeout_s: float = 5.0) -> int:
    """Close the fingers until both touch the object, then settle each at ``force`` N with a
    proportional force servo (velocity mode). Returns the SYNC steps it took.

    Fast through free space up to SLOW_ZONE before the contact angle when it is known (the
    encoder counts from power-on with the fingers open, as the model starts), slowly else."""
    gripper = rig.servo()
    touched, settled = False, 0
    steps = round(timeout_s / rig.period_s)
    for step in range(steps):
        left, right = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
        if not touched and left is not None and right is not None:
            touched = min(left.wrench[2], right.wrench[2]) > TOUCH_FORCE
        if touched:
            error = force - grasp_force(rig)
            settled = settled + 1 if abs(error) < SETTLE_TOLERANCE else 0
            if settled >= SETTLE_CYCLES:
                gripper.command_velocity(0.0)
                await rig.step()
                return step + 1
            gripper.command_velocity(SETTLE_GAIN * error)
        elif constants.contact_angle is not None and gripper.position < constants.contact_angle - SLOW_ZONE:
            gripper.command_velocity(APPROACH_SPEED)
        else:
            gripper.command_velocity(TOUCH_SPEED)
        await rig.step()
    what = "touch the object" if not touched else f"settle at {force:.3f} N"
    raise ExperimentError(f"the fingers did not {what} within {timeout_s:g} s (motor at {gripper.position:.2f} rad)")


async def open_fingers(rig, position: float, *, timeout_s: float = 2.0) -> None:
    """Open at the approach speed back to motor ``position`` (rad), then stop."""
    gripper = rig.servo()
    for _ in range(round(timeout_s / rig.period_s)):
        if gripper.position <= position:
            break
        gripper.command_velocity(-APPROACH_SPEED)
        await rig.step()
    gripper.command_velocity(0.0)
    await rig.step()


def decimated_ticker(rig, period_s: float) -> StepTicker:
    """A lock-step ticker for a control period that is a whole number of SYNC periods: each
    tick is that many SYNC steps (the command written before it is held over all of them)."""
    ratio = period_s / rig.period_s
    syncs = round(ratio)
    if syncs < 1 or abs(ratio - syncs) > 1e-9:
        raise ExperimentError(f"control period {period_s * 1e3:g} ms is not a whole number of the rig's "
                           f"{rig.period_s * 1e3:g} ms SYNC periods")

    async def step() -> None:
        for _ in range(syncs):
            await rig.step()

    return StepTicker(step, syncs * rig.period_s)


def gripper_devices(rig) -> dict[str, Any]:
    return {"gripper": rig.servo(), "ft_left": rig.ft("ft_left"), "ft_right": rig.ft("ft_right")}


# -- the controller -------------------------------------------------------------------------

# TransformerDesign, grasp_axis_plant, design_transformer, predicted_loop: handbus.controllers.catalog.paper4_pid_grasp.

# GraspForceStep (eqs. 10, 9, 1): handbus.controllers.catalog.paper4_pid_grasp.


# -- the run --------------------------------------------------------------------------------

def schedule(segment_s: float, low: float, high: float) -> list[tuple[float, float, float]]:
    """(start s, end s, desired N) of each hold: low, high, low, high with HOLDS lengths."""
    out, t = [], 0.0
    for i, hold in enumerate(HOLDS):
        out.append((t, t + hold * segment_s, low if i % 2 == 0 else high))
        t += hold * segment_s
    return out


@dataclass
class Trace:
    k_gp: float
    t: list[float] = field(default_factory=list)
    desired: list[float] = field(default_factory=list)
    measured: list[float] = field(default_factory=list)
    command_force: list[float] = field(default_factory=list)
    velocity_command: list[float] = field(default_factory=list)

    def arrays(self):
        return tuple(np.asarray(x, dtype=float) for x in (self.t, self.desired, self.measured, self.command_force))


async def run_gain(rig, constants: GripperConstants, design: TransformerDesign, plan, *, k_gp: float, k_gi: float,
                   k_gd: float, progress=lambda f: None) -> Trace:
    """Touch at the first desired force, then the PI-D through the schedule at 250 Hz."""
    await touch_object(rig, constants, plan[0][2])
    ctl = GraspForceStep(constants, design, k_gp=k_gp, k_gi=k_gi, k_gd=k_gd, desired=plan[0][2],
                         hand=TwoFingerGripper.of_rig(rig.spec), name=f"grasp-force PI-D k_gp={k_gp:g}")
    loop = ControlLoop(gripper_devices(rig), decimated_ticker(rig, CONTROL_PERIOD_S), CONTROL_PERIOD_S)
    loop.activate(ctl)
    trace = Trace(k_gp)
    end = plan[-1][1]
    cycles = round(end / CONTROL_PERIOD_S)
    try:
        for k in range(cycles):
            t = k * CONTROL_PERIOD_S
            ctl.desired = next(d for a, b, d in plan if t < b or b == end)
            await loop.cycle()
            if not loop.active:
                raise ExperimentError(f"{ctl.name} was stopped: {loop.events[-1].detail}")
            trace.t.append(t)
            trace.desired.append(ctl.desired)
            trace.measured.append(ctl.grasp_force)
            trace.command_force.append(ctl.command_force)
            trace.velocity_command.append(ctl.command)
            if k % 50 == 0:
                progress(k / cycles)
    finally:
        loop.close()
    return trace


@dataclass
class StepResponse:
    start: float          # s, when the desired force stepped
    size: float           # N, signed
    rise_s: float         # 10 -> 90 % of the step
    reach_s: float        # first within REACHED_BAND of the step of the target
    overshoot: float      # beyond the target, share of the step (0 if it never passes)
    ripple_n: float       # max |F - target| over the hold's last STEADY_WINDOW_S
    ripple_std_n: float
    command_ripple_n: float   # max |lambda_c| over the same window


def _first(t: np.ndarray, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else math.nan


def step_responses(trace: Trace, plan) -> list[StepResponse]:
    """Rise, reach, overshoot and steady ripple of every step of the schedule."""
    t, desired, force, command = trace.arrays()
    out = []
    for (a, b, target), (_, _, before) in zip(plan[1:], plan[:-1]):
        seg = (t >= a) & (t < b)
        ts, fs = t[seg] - a, force[seg]
        size = target - before
        progress = (fs - before) / size          # 0 at the old force, 1 at the target
        rise = _first(ts, progress >= 0.9) - _first(ts, progress >= 0.1)
        reach = _first(ts, np.abs(fs - target) <= REACHED_BAND * abs(size))
        overshoot = max(0.0, float(np.max(progress)) - 1.0)
        steady = seg & (t >= b - STEADY_WINDOW_S)
        err = force[steady] - target
        out.append(StepResponse(a, size, rise, reach, overshoot, float(np.max(np.abs(err))), float(np.std(err)),
                                float(np.max(np.abs(command[steady])))))
    return out


def evaluate(responses: dict[float, list[StepResponse]], slow: float, fast: float) -> tuple[list[Check], dict]:
    s, f = responses[slow], responses[fast]
    worst = lambda rs, attr: max(getattr(r, attr) for r in rs)   # noqa: E731
    mean = lambda rs, attr: float(np.mean([getattr(r, attr) for r in rs]))   # noqa: E731
    checks = [
        Check(f"k_gp = {slow:g}: reaches the desired force within 1 s (every step)",
              worst(s, "reach_s") <= 1.0, f"{worst(s, 'reach_s'):.3f} s (slowest step)",
              f"<= 1 s to within {REACHED_BAND:.0%} of the step"),
        Check(f"k_gp = {slow:g}: no overshoot", worst(s, "overshoot") < NO_OVERSHOOT,
              f"{100 * worst(s, 'overshoot'):.2f} % of the step (largest)", f"< {100 * NO_OVERSHOOT:g} %"),
        Check(f"k_gp = {fast:g}: faster (10-90 % rise time)", mean(f, "rise_s") < mean(s, "rise_s"),
              f"{mean(f, 'rise_s'):.3f} s vs {mean(s, 'rise_s'):.3f} s (mean of the steps)",
              f"< the k_gp = {slow:g} rise time"),
        Check(f"k_gp = {fast:g}: overshoots", min(r.overshoot for r in f) >= NO_OVERSHOOT,
              f"{100 * min(r.overshoot for r in f):.1f} % of the step (smallest)",
              f">= {100 * NO_OVERSHOOT:g} % on every step"),
    ]
    for gain, rs in ((slow, s), (fast, f)):
        checks.append(Check(f"k_gp = {gain:g}: steady ripple of the grasp force",
                            worst(rs, "ripple_n") <= PAPER_RIPPLE_N,
                            f"+-{worst(rs, 'ripple_n'):.4f} N (std {max(r.ripple_std_n for r in rs):.4f} N)",
                            f"within +-{PAPER_RIPPLE_N:g} N (paper, Fig. 6a), last {STEADY_WINDOW_S:g} s of each hold"))
        checks.append(Check(f"k_gp = {gain:g}: steady command force",
                            worst(rs, "command_ripple_n") <= PAPER_COMMAND_RIPPLE_N,
                            f"+-{worst(rs, 'command_ripple_n'):.4f} N",
                            f"within +-{PAPER_COMMAND_RIPPLE_N:g} N (paper, Fig. 6b): no command when on target"))
    metrics = {f"k_gp={gain:g}": [{"step_at_s": round(r.start, 3), "step_N": round(r.size, 3),
                                    "rise_time_s": round(r.rise_s, 4), "reach_time_s": round(r.reach_s, 4),
                                    "overshoot_pct": round(100 * r.overshoot, 3), "ripple_N": round(r.ripple_n, 5),
                                    "ripple_std_N": round(r.ripple_std_n, 5),
                                    "command_ripple_N": round(r.command_ripple_n, 6)} for r in rs]
               for gain, rs in responses.items()}
    return checks, metrics


def plot(traces: list[Trace], path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handbus.experiments.figure_layout import save_figure

    fig, axes = plt.subplots(2, len(traces), figsize=(6.0 * len(traces), 7.0), sharex=True, squeeze=False)
    for col, (trace, letters) in enumerate(zip(traces, (("a", "b"), ("c", "d")))):
        t, desired, force, command = trace.arrays()
        ax = axes[0, col]
        ax.plot(t, desired, "r:", lw=1.6, label="desired grasp force")
        ax.plot(t, force, "b-", lw=1.0, label="measured grasp force (F/T Fz, mean of both)")
        ax.set_ylabel("grasp force [N]")
        ax.set_title(f"({letters[0]}) k_gp = {trace.k_gp:g}: grasp force")
        ax.legend(loc="center", fontsize=8)
        ax = axes[1, col]
        ax.plot(t, command, "b-", lw=1.0, label="command force lambda_c (eq. 10)")
        ax.set_ylabel("command grasp force [N]")
        ax.set_xlabel("time [s]")
        ax.set_title(f"({letters[1]}) k_gp = {trace.k_gp:g}: command grasp force")
        ax.legend(loc="lower right", fontsize=8)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    fig.suptitle("force-step (fourth paper, Fig. 6): grasp-force PI-D through eq. 1 to the velocity-mode amp, 250 Hz")
    return save_figure(fig, path, dpi=110)      # titles and labels inside the figure


def validate(params: dict[str, float]) -> None:
    """Before anything moves: the two forces and gains in order, and both gain sets stable on
    the reference gripper with the transformer designed for set 1."""
    slow, fast = params["k_gp"], params["k_gp_fast"]
    if not params["force_low"] < params["force_high"]:
        raise ValueError(f"--param force_low ({params['force_low']:g} N) must be below force_high "
                         f"({params['force_high']:g} N)")
    if not slow < fast:
        raise ValueError(f"--param k_gp ({slow:g}) must be below k_gp_fast ({fast:g}): set 2 is the faster one")
    constants = gripper_constants(reference_spec())
    design = design_transformer(constants, k_gp=slow, period_s=CONTROL_PERIOD_S)
    for name, gain in (("k_gp", slow), ("k_gp_fast", fast)):
        try:
            check_grasp_force_pid(gain, params["k_gi"], params["k_gd"], CONTROL_PERIOD_S, design.effective_inertia,
                                  design.effective_damping, grasp_axis_plant(constants))
        except ValueError as exc:
            raise ValueError(f"--param {name} {gain:g} with k_gi {params['k_gi']:g}, "
                             f"k_gd {params['k_gd']:g}: {exc}") from None


async def run(ctx: ExperimentContext, params: dict[str, float]) -> ExperimentResult:
    slow, fast = params["k_gp"], params["k_gp_fast"]
    plan = schedule(params["segment_s"], params["force_low"], params["force_high"])
    traces: list[Trace] = []
    async with opened_rig(ctx) as opened:
        rig = opened.rig
        constants = gripper_constants(rig.spec, opened.world)
        design = design_transformer(constants, k_gp=slow, period_s=CONTROL_PERIOD_S)
        ctx.progress("preparing the rig", 0.0)
        await prepare_gripper(rig)
        open_position = rig.servo().position
        for i, gain in enumerate((slow, fast)):
            if i:   # the next set starts from free space, as the first did
                await open_fingers(rig, open_position)
            traces.append(await run_gain(
                rig, constants, design, plan, k_gp=gain, k_gi=params["k_gi"], k_gd=params["k_gd"],
                progress=lambda f, i=i, gain=gain: ctx.progress(f"k_gp = {gain:g}", (i + f) / 2)))
        simulated = opened.world.time if opened.world is not None else rig.sync_stats.syncs * rig.period_s
    ctx.progress("done", 1.0)
    responses = {tr.k_gp: step_responses(tr, plan) for tr in traces}
    checks, metrics = evaluate(responses, slow, fast)
    gains = dict(k_gi=params["k_gi"], k_gd=params["k_gd"], period_s=CONTROL_PERIOD_S)
    dc_gain, lag = constants.squeezed_velocity_servo()
    metrics["mapping"] = {
        "jacobian": "tau = 2 k2 lambda_c (eq. 9 of both fingertips on the one motor), p_dot_g = k2 * motor speed",
        "k2_m_per_rad": constants.k2, "kx_N_per_rad": constants.kx,
        "squeezed_servo_dc_gain": round(dc_gain, 4), "squeezed_servo_lag_s": round(lag, 5),
        "J_eff_kg_m2": design.effective_inertia,
        "J_eff_over_J_motor": round(design.effective_inertia / design.motor_inertia, 3),
        "B_eff_N_m_s_per_rad": design.effective_damping,
        "B_eff_over_B_motor": round(design.effective_damping / design.motor_damping, 3),
        "design": f"k_gp = {slow:g} critically damped, 95 % of a step after {DESIGN_SETTLING_S:g} s",
        "predicted": {f"k_gp={g:g}": predicted_loop(constants, design.effective_inertia, design.effective_damping,
                                                    k_gp=g, **gains) for g in (slow, fast)},
        "predicted_with_the_motors_J_and_B": {
            f"k_gp={g:g}": predicted_loop(constants, constants.motor_inertia, constants.motor_damping, k_gp=g, **gains)
            for g in (slow, fast)},
        "control_period_s": CONTROL_PERIOD_S, "rig_sync_period_s": rig.period_s,
        "schedule": [{"from_s": round(a, 3), "to_s": round(b, 3), "desired_N": d} for a, b, d in plan],
    }
    figure = plot(traces, Path(ctx.out_dir) / f"{NAME}.png")
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=float(simulated))


EXPERIMENT = Experiment(
    name=NAME,
    paper="fourth paper, Fig. 6",
    summary="grasp-force PI-D (eq. 10) through the velocity-torque transformer (eq. 1): 0.5/4.5 N steps, "
            "k_gp = 0.1 (no overshoot, within 1 s) and 0.3 (faster, overshoot)",
    params=(
        Param("k_gp", 0.1, "N/N", "proportional gain of set 1 (the no-overshoot one)", exclusive_minimum=0.0),
        Param("k_gp_fast", 0.3, "N/N", "proportional gain of set 2 (faster, overshoots)", exclusive_minimum=0.0),
        Param("k_gi", 1e-5, "1/s", "integral gain (both sets)", minimum=0.0),
        Param("k_gd", 0.25, "N s/m", "damping gain on the fingertip closing speed (both sets)", minimum=0.0),
        Param("force_low", 0.5, "N", "the lower desired grasp force", exclusive_minimum=0.0, maximum=20.0),
        Param("force_high", 4.5, "N", "the higher desired grasp force", exclusive_minimum=0.0, maximum=20.0),
        Param("segment_s", 1.5, "s", "base hold length; the holds are 0.5, 1.0, 1.4, 1.2 times it",
              minimum=1.3, maximum=30.0),
    ),
    run=run,
    validate=validate,
)
