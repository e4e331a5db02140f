"""handover: the second paper's hand-over from the robot to a person (section 5, Fig. 7).

Rig: rigs/handover.toml, the reference rig's nodes on models/handover_rig.xml, the reference
model plus a receiving hand (handbus/firmware_sim/world/receiver_hand.py: a world-side actor, not
a CAN node, scripted like a person taking an object: reach, touch, grip, take the weight).

Run:
1. The robot picks the object up: the fingers close on it on the table, the first paper's
   grasp controller (eq. 12 + the Fig. 7 PI servo, as in grasp-under-slip) holds it while the
   table moves away, so the object hangs in the gripper.
2. The second paper's hand-over law takes over the same PI servo (bumpless): eq. 9,
   N = F/mu + alpha while holding. F and N are per finger (the paper's F2 and N2): the mean of
   the two boards' Fx (the weight felt) and Fz (the squeeze). Its receiver-contact detector
   is armed on the weight felt now (handbus/controllers/laws/handover.py).
3. The receiver reaches in, touches, grips and takes the weight. The robot knows nothing of
   it but the weight it feels: when that has changed by the detector's threshold it switches
   to N = F/mu - alpha, a grip just short of what holds its share, so the object's weight
   slides over to the receiver, F falls, N follows to 0: released. Then the robot opens.

Ground truth from the emulator's world, which no driver sees: the receiver's grasp and load
forces (N4, F4, from its pad contacts), its touch, the robot's pad contact forces and the
object's height (nothing drops).

What the paper gives for Fig. 7 is mu = 0.4, alpha = 0.5 N and the behaviour (its Fig. 4 of
two people: the giver's F2/N2 rises toward mu, dV2 > 0 and dV4 < 0, the giver releases
first): those are the checks. The paper names no object mass (0.2 kg here, the first
paper's) and no timing; the receiver's profile is ours (receiver_hand.py).

The figure (``plot``) is in handover_plot.py, importable from here as before.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.controllers.laws.grasp_force_law import GraspForceLaw
from handbus.controllers.laws.handover import (CONTACT_FILTER_TIME_CONSTANT, CONTACT_THRESHOLD, PAPER_ALPHA, PAPER_MU,
                                       HandoverLaw, HandoverPhase, Role, WeightChangeDetector)
from handbus.controllers.catalog.close import OpenGripper
from handbus.controllers.catalog.paper2_handover import HandoverGiver
from handbus.controllers.catalog.roles import TwoFingerGripper
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.firmware_sim.world.receiver_hand import (GRIP_MARGIN, HUMAN_FINGERTIP_MU, LIFT_SHARE, ReceiverHand,
                                              ReceiverPhase, ReceiverProfile)
from handbus.experiments.base import (Check, Experiment, ExperimentContext, ExperimentError, ExperimentResult, cycle_while,
                                          Param)
from handbus.experiments.grasp_under_slip import (CLOSE_TIMEOUT_S, MAX_STEADY_FORCE_N, CloseOnObject,
                                                      SlipGraspController, _ft_devices, servo_for)
from handbus.experiments.rig_constants import gripper_constants
from handbus.experiments.runner import RIG_PERIOD_S
from handbus.rig_catalog import packaged_rig
from handbus.rig_file import load_rig
# the figure is its own module (it reads this module's constants when it draws)
from handbus.experiments.handover_plot import plot

NAME = "handover"
GRAVITY = 9.81
#: The packaged hand-over rig (handbus/rigs/handover.toml).
HANDOVER_RIG = packaged_rig("handover")

# -- the pick-up (setup, first paper's controller) -----------------------------------------
#: Contact force of eq. 12 while picking up (first paper's robot: 1.0 N) and the table's move.
PICKUP_CONTACT_FORCE = 1.0
TABLE_ACCELERATION = 0.3            # m/s^2, the first paper's gentle drop
TABLE_DISTANCE = 0.04               # m: clear of the object's 80 mm height by far more than any slip
SETTLE_ON_TABLE_S = 0.3
#: Wall-clock bound on the table's move (s): the driver times the move on the wall clock, and
#: a lock-step run on a loaded machine runs several times slower than real time. Only there
#: so a hang ends.
TABLE_MOVE_TIMEOUT_S = 120.0
SETTLE_HANGING_S = 0.4              # eq. 12's servo settles on the hanging weight
# -- the hand-over -------------------------------------------------------------------------
SETTLE_HANDOVER_S = 0.3             # eq. 9 (+alpha) settles before the receiver comes
RECEIVER_TIMEOUT_S = 1.5            # reach until the touch, at most
RELEASE_TIMEOUT_S = 3.0             # touch until the robot has released, at most
#: After the law has released (reference 0), the servo brings the grip to 0 for this long
#: (95 % of a step in 142 ms, force_servo.py) before the robot opens.
RELEASED_SETTLE_S = 0.15
#: After releasing, the robot opens by this much (m at each finger) at the servo's speed
#: limit, so the receiver alone holds the object; then the record goes on for hold_after.
OPEN_DISTANCE = 0.003
OPEN_SPEED = 50.0                   # rad/s of the motor (10 mm/s at the fingers)

# -- evaluation ----------------------------------------------------------------------------
#: eq. 9 tracked while holding: |F - (f/mu + alpha)| within this (N; ~10x the F/T noise).
HOLD_TOLERANCE_N = 0.05
#: Robot let go: its pads press the object with less than this (N, world).
LET_GO_N = 0.02
#: The receiver has taken the load: it carries the weight within this share.
LOAD_SHARE_TOLERANCE = 0.03
#: Nothing drops: the object's lowest and final height within these of its height before the
#: hand-over (m), and at rest at the end.
MAX_SAG_M = 2e-3
MAX_END_SPEED_M_S = 1e-3
#: The giver at the edge of slip: F2/N2 reaches this share of mu while it releases.
EDGE_OF_SLIP_SHARE = 0.9
#: Ratios F/N are taken only where N is above this (N): below it both are noise.
RATIO_MIN_FORCE = 0.2
#: dV of eq. 6 over this window (s), as the first paper's 10 ms samples.
DV_WINDOW_S = 0.010
#: Load transferred: the receiver carries this share of the weight.
TRANSFERRED_SHARE = 0.95


# -- the controller -------------------------------------------------------------------------
# HandoverGiver: handbus.controllers.catalog.paper2_handover (eq. 9, giver, over the Fig. 7 PI).


# OpenGripper (open by an angle, then stand): handbus.controllers.catalog.close.


# -- parameters ---------------------------------------------------------------------------
PARAMS = (
    Param("mass", 0.2, "kg", "object mass (the paper names none: the first paper's 0.2 kg)",
          exclusive_minimum=0.0, maximum=1.0),
    Param("mu", PAPER_MU, "", "Coulomb friction of the robot's pads and object, and the mu of eq. 9 (paper: 0.4)",
          exclusive_minimum=0.0, maximum=2.0),
    Param("alpha", PAPER_ALPHA, "N", "eq. 9's margin: +alpha holding, -alpha releasing (paper: 0.5 N)",
          minimum=0.0, maximum=3.0),
    Param("contact_threshold", CONTACT_THRESHOLD, "N", "change in the felt weight (per finger) that is the "
          "receiver's contact", minimum=0.02, maximum=1.0),
    Param("receiver_margin", GRIP_MARGIN, "", "receiver's final grip over m g/(2 mu_r), mu_r = 0.5 "
          "(people: 1.1-1.4)", minimum=1.05, maximum=3.0),
    Param("receiver_grip_rise", 0.6, "s", "how long the receiver's scripted grip takes from touch to final",
          minimum=0.05, maximum=3.0),
    Param("receiver_lift", LIFT_SHARE, "", "share of the weight the receiver lifts on purpose as it takes hold "
          "(what the robot feels)", minimum=0.0, maximum=1.0),
    Param("hold_after", 0.5, "s", "recording after the robot has opened", minimum=0.2, maximum=10.0),
)


def receiver_profile(params: dict) -> ReceiverProfile:
    return ReceiverProfile.for_object(params["mass"], HUMAN_FINGERTIP_MU, params["receiver_margin"],
                                      params["receiver_lift"], grip_rise_s=params["receiver_grip_rise"])


def validate(params: dict) -> None:
    weight = params["mass"] * GRAVITY
    for what, force in (("holding (eq. 9, +alpha)", weight / (2.0 * params["mu"]) + params["alpha"]),
                        ("picking up (eq. 12, Fi = 1 N)", weight / (2.0 * params["mu"]) + PICKUP_CONTACT_FORCE)):
        if force > MAX_STEADY_FORCE_N:
            raise ValueError(
                f"{NAME}: {what} mass {params['mass']:g} kg at mu {params['mu']:g} takes {force:.2f} N per "
                f"finger, more than the {MAX_STEADY_FORCE_N:g} N this rig allows in steady state; lower "
                f"--param mass or alpha, or raise mu")
    if params["alpha"] > 0 and params["contact_threshold"] >= weight / 2.0:
        raise ValueError(f"{NAME}: --param contact_threshold {params['contact_threshold']:g} N is not below the "
                         f"weight per finger {weight / 2:.3f} N: the receiver's contact could never be felt")
    grip = receiver_profile(params).grip_force
    if grip > MAX_STEADY_FORCE_N:
        raise ValueError(f"{NAME}: the receiver would grip with {grip:.2f} N per finger (margin "
                         f"{params['receiver_margin']:g} on a {params['mass']:g} kg object): lower --param mass "
                         f"or receiver_margin")


# -- the run ------------------------------------------------------------------------------
@dataclass
class Trace:
    """One sample per control period; t = 0 is the receiver's touch (world)."""

    t: list[float] = field(default_factory=list)
    grasp: list[float] = field(default_factory=list)           # N2: robot, per finger (F/T Fz)
    friction: list[float] = field(default_factory=list)        # F2: robot, per finger (F/T Fx)
    reference: list[float] = field(default_factory=list)       # eq. 9 (NaN while picking up)
    phase: list[str] = field(default_factory=list)             # the law's phase, or the setup step
    receiver_grasp: list[float] = field(default_factory=list)  # N4 (world)
    receiver_load: list[float] = field(default_factory=list)   # F4 (world)
    receiver_grip_cmd: list[float] = field(default_factory=list)
    receiver_lift_cmd: list[float] = field(default_factory=list)
    robot_pads: list[float] = field(default_factory=list)      # robot pads' mean normal force (world)
    object_z: list[float] = field(default_factory=list)        # m, world
    touched_at: float = math.nan             # world times
    started_at: float = math.nan
    detected_at: float = math.nan
    released_at: float = math.nan
    opened_at: float = math.nan
    armed_at: float = math.nan
    z_before: float = math.nan               # object height when the receiver started (m)
    end_speed: float = math.nan
    end_receiver_pads: tuple[float, float] = (math.nan, math.nan)
    receiver_mu: float = math.nan
    simulated_s: float = 0.0

    def arrays(self) -> dict[str, np.ndarray]:
        keys = ("t", "grasp", "friction", "reference", "receiver_grasp", "receiver_load", "receiver_grip_cmd",
                "receiver_lift_cmd", "robot_pads", "object_z")
        return {k: np.asarray(getattr(self, k), dtype=float) for k in keys}


async def run_handover(ctx: ExperimentContext, params: dict, *, rig_path: Path | str = HANDOVER_RIG) -> Trace:
    trace = Trace()
    report = ctx.progress
    emu = await ctx.open_rig(object_mass=params["mass"], object_friction=params["mu"], rig_path=rig_path)
    async with emu:
        rig, world = emu.rig, emu.world
        receiver = ReceiverHand(world, receiver_profile(params))
        trace.receiver_mu = receiver.mu
        report("homing, taring", 0.0)
        await emu.prepare()
        period = rig.period_s
        loop = ControlLoop(_ft_devices(emu), StepTicker(rig.step, period), period, bus_budget=emu.bus_budget())
        hand = TwoFingerGripper.of_rig(rig.spec)
        close = CloseOnObject(hand, world.grasp_geometry().motor_angle_at_contact)
        loop.activate(close)
        report("closing on the object", 0.1)
        for _ in range(round(CLOSE_TIMEOUT_S / period)):
            await loop.cycle()
            if close.touched:
                break
        else:
            raise ExperimentError(f"{NAME}: the fingers did not touch the object within {CLOSE_TIMEOUT_S:g} s")

        pickup = SlipGraspController(GraspForceLaw(params["mu"], PICKUP_CONTACT_FORCE), servo_for({}, period, rig.spec), hand)
        loop.switch(close, pickup)
        owner = [pickup]
        giver = HandoverGiver(HandoverLaw(Role.GIVER, params["mu"], params["alpha"],
                                          WeightChangeDetector(params["contact_threshold"],
                                                               CONTACT_FILTER_TIME_CONSTANT)),
                              servo_for({}, period, rig.spec), hand)
        step_name = ["picking up"]

        def record() -> None:
            if owner[0] is giver and giver.contact and math.isnan(trace.detected_at):
                trace.detected_at = world.time       # whenever it happens, before the touch too
            fl, fr = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
            forces = receiver.forces()
            trace.t.append(world.time)
            trace.friction.append(0.5 * (fl.wrench[0] + fr.wrench[0]))
            trace.grasp.append(0.5 * (fl.wrench[2] + fr.wrench[2]))
            trace.reference.append(giver.reference if owner[0] is giver else math.nan)
            trace.phase.append(giver.phase.value if owner[0] is giver else step_name[0])
            trace.receiver_grasp.append(forces.grasp_per_finger)
            trace.receiver_load.append(forces.load_per_finger)
            trace.receiver_grip_cmd.append(receiver.grip_command)
            trace.receiver_lift_cmd.append(receiver.lift_command)
            trace.robot_pads.append(0.5 * (world.contact_normal_force("left") + world.contact_normal_force("right")))
            trace.object_z.append(float(world.object_position()[2]))

        async def cycle() -> None:
            await loop.cycle()
            if owner[0].name not in loop.active:
                raise ExperimentError(f"{NAME}: {owner[0].name} was stopped: {loop.events[-1].detail}")
            record()

        async def run_for(seconds: float, fraction: float) -> None:
            report(step_name[0], fraction)
            for _ in range(round(seconds / period)):
                await cycle()

        await run_for(SETTLE_ON_TABLE_S, 0.15)
        step_name[0] = "table moving away"
        report(step_name[0], 0.2)
        await cycle_while(asyncio.create_task(rig.table().move_down(TABLE_ACCELERATION, TABLE_DISTANCE,
                                                                    timeout_s=TABLE_MOVE_TIMEOUT_S)), cycle)
        step_name[0] = "holding (eq. 12)"
        await run_for(SETTLE_HANGING_S, 0.3)

        loop.switch(pickup, giver)
        owner[0] = giver
        await run_for(SETTLE_HANDOVER_S, 0.4)
        giver.arm()
        trace.armed_at = world.time
        trace.z_before = float(world.object_position()[2])
        receiver.start()
        trace.started_at = world.time
        report("receiver reaching in", 0.45)
        for _ in range(round(RECEIVER_TIMEOUT_S / period)):
            await cycle()
            if receiver.phase is ReceiverPhase.GRASPING:
                break
        else:
            raise ExperimentError(f"{NAME}: the receiver did not touch the object within {RECEIVER_TIMEOUT_S:g} s")
        trace.touched_at = receiver.touched_at
        report("hand-over", 0.6)
        for _ in range(round(RELEASE_TIMEOUT_S / period)):
            await cycle()
            if giver.phase is HandoverPhase.RELEASED:
                trace.released_at = world.time
                break
        if math.isfinite(trace.released_at):
            step_name[0] = "released"
            await run_for(RELEASED_SETTLE_S, 0.75)
        # Not released in time is a result (failed checks), not a broken run: the robot then
        # keeps its grip (it never felt the receiver) and the record goes on.
        if math.isfinite(trace.released_at):
            opener = OpenGripper(hand, OPEN_DISTANCE / gripper_constants(rig.spec).k2, OPEN_SPEED)
            loop.switch(giver, opener)
            owner[0] = opener
            step_name[0] = "opening"
            report(step_name[0], 0.8)
            for _ in range(round(2.0 / period)):
                await cycle()
                if opener.done:
                    break
            trace.opened_at = world.time
        step_name[0] = "receiver holds"
        await run_for(max(params["hold_after"], receiver.profile.settled_s - (world.time - trace.touched_at)), 0.85)
        trace.end_speed = float(np.linalg.norm(world.object_velocity()))
        trace.end_receiver_pads = receiver.forces().normal
        trace.simulated_s = world.time
        loop.close()
        receiver.detach()
    t0 = trace.touched_at
    trace.t = [t - t0 for t in trace.t]
    for name in ("started_at", "detected_at", "released_at", "opened_at", "armed_at"):
        setattr(trace, name, getattr(trace, name) - t0)
    trace.touched_at = 0.0
    return trace


# -- evaluation ---------------------------------------------------------------------------
def _first(t: np.ndarray, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else math.nan


def _at(t: np.ndarray, values: np.ndarray, when: float) -> float:
    if not math.isfinite(when):
        return math.nan
    return float(values[min(int(np.searchsorted(t, when)), len(t) - 1)])


def dv(t: np.ndarray, friction: np.ndarray, grasp: np.ndarray, mu: float, window: float = DV_WINDOW_S) -> np.ndarray:
    """Eq. 6, dV = dF - mu dN, over ``window`` s (NaN where the window reaches before the record)."""
    v = friction - mu * grasp
    n = max(1, round(window / float(np.median(np.diff(t)))))
    out = np.full_like(v, np.nan)
    out[n:] = v[n:] - v[:-n]
    return out


def evaluate(trace: Trace, params: dict) -> tuple[dict, list[Check]]:
    a = trace.arrays()
    t, N2, F2, ref = a["t"], a["grasp"], a["friction"], a["reference"]
    N4, F4, z = a["receiver_grasp"], a["receiver_load"], a["object_z"]
    mu, alpha, mu4 = params["mu"], params["alpha"], trace.receiver_mu
    weight = params["mass"] * GRAVITY
    detected, released, opened = trace.detected_at, trace.released_at, trace.opened_at

    holding = (t >= trace.armed_at) & (t < 0.0)
    hold_error = float(np.max(np.abs(N2[holding] - (F2[holding] / mu + alpha)))) if holding.any() else math.nan
    hold_N = float(np.mean(N2[holding])) if holding.any() else math.nan
    hold_F = float(np.mean(F2[holding])) if holding.any() else math.nan

    after_touch = t >= 0.0
    cross = _first(t, after_touch & (N2 < N4) & (t >= (detected if math.isfinite(detected) else np.inf)))
    stays_below = bool(math.isfinite(cross) and np.all(N2[t >= cross] < N4[t >= cross] + 0.02))
    share = 2.0 * F4 / weight
    half_taken = _first(t, after_touch & (share >= 0.5))
    transferred = _first(t, after_touch & (share >= TRANSFERRED_SHARE))
    # The reference's step at detection: from f/mu + alpha to f/mu - alpha, i.e. -2 alpha.
    i_det = int(np.searchsorted(t, detected)) if math.isfinite(detected) else None
    ref_step = float(ref[i_det] - ref[i_det - 1]) if i_det else math.nan
    releasing = (t >= (detected if math.isfinite(detected) else np.inf)) & (t <= (released if math.isfinite(released)
                                                                                  else t[-1]))
    ratio2 = np.where(N2 > RATIO_MIN_FORCE, F2 / np.maximum(N2, RATIO_MIN_FORCE), np.nan)
    ratio4 = np.where(N4 > RATIO_MIN_FORCE, F4 / np.maximum(N4, RATIO_MIN_FORCE), np.nan)
    max_ratio2 = float(np.nanmax(ratio2[releasing])) if np.any(np.isfinite(ratio2[releasing])) else math.nan
    max_ratio4 = float(np.nanmax(ratio4[after_touch])) if np.any(np.isfinite(ratio4[after_touch])) else math.nan
    # Eq. 5 over the hand-over: from the touch to the end of the load transfer (or the end).
    end_transfer = transferred if math.isfinite(transferred) else float(t[-1])
    V2, V4 = F2 - mu * N2, F4 - mu4 * N4
    dV2 = _at(t, V2, end_transfer) - _at(t, V2, 0.0)
    dV4 = _at(t, V4, end_transfer) - _at(t, V4, 0.0)
    after_open = t >= opened
    end = t >= t[-1] - 0.1
    end_load = 2.0 * float(np.mean(F4[end]))
    end_robot_pads = float(np.max(a["robot_pads"][end]))
    z_rel = z - trace.z_before
    watched = t >= trace.started_at
    sag = float(-np.min(z_rel[watched]))
    z_end = float(np.mean(z_rel[end]))
    metrics = {
        "object_mass_kg": params["mass"],
        "receiver_mu": mu4,
        "holding_N2_N": hold_N,
        "holding_F2_N": hold_F,
        "holding_eq9_max_error_N": hold_error,
        "receiver_reach_s": -trace.started_at,
        "contact_detected_after_touch_s": detected,
        "receiver_share_at_detection": _at(t, share, detected),
        "reference_step_at_detection_N": ref_step,
        "released_after_touch_s": released,
        "release_duration_s": released - detected,
        "grasp_crossing_after_touch_s": cross,
        "at_crossing": {"N2_N": _at(t, N2, cross), "N4_N": _at(t, N4, cross), "F2_N": _at(t, F2, cross),
                        "F4_N": _at(t, F4, cross), "receiver_share": _at(t, share, cross)},
        "at_detection": {"N2_N": _at(t, N2, detected), "N4_N": _at(t, N4, detected),
                         "F2_N": _at(t, F2, detected), "F4_N": _at(t, F4, detected)},
        "at_released": {"N2_N": _at(t, N2, released), "N4_N": _at(t, N4, released),
                        "F2_N": _at(t, F2, released), "F4_N": _at(t, F4, released),
                        "receiver_share": _at(t, share, released)},
        "receiver_half_load_after_touch_s": half_taken,
        "load_transfer_s": transferred - detected,
        "load_transferred_after_touch_s": transferred,
        "max_F2_over_N2_releasing": max_ratio2,
        "max_F4_over_N4": max_ratio4,
        "delta_V2_N": dV2,
        "delta_V4_N": dV4,
        "receiver_final_grasp_N": float(np.mean(N4[end])),
        "receiver_final_load_N": end_load,
        "robot_pads_end_N": end_robot_pads,
        "object_sag_mm": 1e3 * sag,
        "object_height_end_mm": 1e3 * z_end,
        "object_end_speed_mm_s": 1e3 * trace.end_speed,
        "robot_opened_after_touch_s": opened,
    }
    checks = [
        Check("robot holds with eq. 9, N = F/mu + alpha", math.isfinite(hold_error) and hold_error <= HOLD_TOLERANCE_N,
              f"N2 {hold_N:.3f} N at F2 {hold_F:.3f} N (eq. 9: {hold_F / mu + alpha:.3f} N), max error "
              f"{hold_error:.3f} N", f"within {HOLD_TOLERANCE_N:g} N before the receiver's touch"),
        Check("receiver's contact felt in the weight, then eq. 9 -alpha",
              math.isfinite(detected) and detected > 0.0 and abs(ref_step + 2 * alpha) <= 0.1 * max(alpha, 0.1),
              f"{1e3 * detected:.0f} ms after the touch, reference step {ref_step:+.3f} N"
              if math.isfinite(detected) else "never detected",
              f"after the touch (none before), step -2 alpha = {-2 * alpha:+.2f} N"),
        Check("robot releases first: N2 drops below N4", stays_below and math.isfinite(half_taken)
              and cross <= half_taken and math.isfinite(released),
              f"N2 < N4 from {1e3 * cross:.0f} ms, receiver carries half at {1e3 * half_taken:.0f} ms, released at "
              f"{1e3 * released:.0f} ms" if math.isfinite(cross) else "N2 never fell below N4",
              "N2 < N4 (and stays) before the receiver carries half the weight; N2 reaches 0"),
        Check("giver at the edge of slip, receiver not (eqs. 4-6)",
              math.isfinite(max_ratio2) and max_ratio2 >= EDGE_OF_SLIP_SHARE * mu and max_ratio4 < mu4
              and dV2 > 0.0 and dV4 < 0.0,
              f"max F2/N2 {max_ratio2:.3f}, max F4/N4 {max_ratio4:.3f}, dV2 {dV2:+.3f} N, dV4 {dV4:+.3f} N",
              f"F2/N2 >= {EDGE_OF_SLIP_SHARE * mu:.2f}, F4/N4 < mu_r {mu4:g}, dV2 > 0, dV4 < 0 (Fig. 4)"),
        Check("receiver takes the load", abs(end_load / weight - 1.0) <= LOAD_SHARE_TOLERANCE
              and end_robot_pads < LET_GO_N and bool(after_open.any()),
              f"receiver carries {end_load:.3f} N of {weight:.3f} N, robot pads {end_robot_pads:.3f} N",
              f"weight within {100 * LOAD_SHARE_TOLERANCE:g} %, robot pads < {LET_GO_N:g} N after opening"),
        Check("nothing drops (world: object height)", sag <= MAX_SAG_M and abs(z_end) <= MAX_SAG_M
              and trace.end_speed <= MAX_END_SPEED_M_S,
              f"lowest {-1e3 * sag:+.2f} mm, end {1e3 * z_end:+.2f} mm, {1e3 * trace.end_speed:.2f} mm/s",
              f"within {1e3 * MAX_SAG_M:g} mm of its height before, < {1e3 * MAX_END_SPEED_M_S:g} mm/s at the end"),
    ]
    return metrics, checks

async def run(ctx: ExperimentContext, params: dict) -> ExperimentResult:
    trace = await run_handover(ctx, params)
    metrics, checks = evaluate(trace, params)
    servo = servo_for({}, RIG_PERIOD_S, load_rig(HANDOVER_RIG))
    metrics["controller"] = {"law": "second paper eq. 9 (handbus/controllers/laws/handover.py)",
                             "servo": "first paper Fig. 7 PI, critically damped", "period_s": RIG_PERIOD_S,
                             "kp": servo.kp, "ki": servo.ki, "setpoint_weight": servo.setpoint_weight,
                             "contact_filter_s": CONTACT_FILTER_TIME_CONSTANT}
    metrics["receiver_profile"] = dict(receiver_profile(params).__dict__)
    ctx.progress("drawing the figure", 0.99)
    figure = plot(trace, params, ctx.out_dir / f"{NAME}.png")
    ctx.progress("done", 1.0)
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=trace.simulated_s)


EXPERIMENT = Experiment(
    name=NAME,
    paper="second paper, Fig. 7",
    summary="eq. 9 (N = F/mu -+ alpha) hands the object to a receiving hand: the robot releases first, nothing drops",
    params=PARAMS,
    run=run,
    validate=validate,
)
