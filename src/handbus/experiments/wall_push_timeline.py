"""The wall-push runs (experiments/wall_push.py): the paper's timeline (Sec. II-F, Figs. 9-10),
the trace one run records, and the run itself (posture, then the modes along the timeline).

The measures taken from a trace are in wall_push_analysis, the figure in wall_push_plot, the
checks and the experiment in wall_push.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from handbus.controllers.catalog.paper3_force_position import (NORMAL, POSTURE_MOVE_S, START_POSTURE,
                                                               FingerForcePosition, FingerSetup, Gains, JointPosture)
from handbus.controllers.laws.paper3_modes import Mode
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.experiments.base import ExperimentError
from handbus.rig_budget import rig_bus_budget

FINGER = "thumb"
# START_POSTURE and the posture move (POSTURE_MOVE_S, POSTURE_OMEGA): the catalog's (paper3_force_position).
#: The hold at the start posture after the move.
POSTURE_HOLD_S = 0.2

# -- the paper's times (Sec. II-F, Figs. 9-10), s -----------------------------------------
APPROACH_FROM_S = 0.6
APPROACH_TO_S = 3.6
COLLISION_S = 3.0
#: How far (s) the measured first contact may be from the time P_cmd reaches the wall.
CONTACT_TOLERANCE_S = 0.15
FCP_FROM_S = 2.0            # position -> force-constrained position
FORCE_FROM_S = 6.0          # force-constrained position -> force
STEP_AT_S = 7.6
END_S = 10.0
COMPARISON_FORCE_FROM_S = 5.5
COMPARISON_END_S = 6.2

#: "In contact": measured normal force above this (N).
CONTACT_FORCE_N = 0.1


# -- the run --------------------------------------------------------------------------------

@dataclass
class Trace:
    label: str
    t: list[float] = field(default_factory=list)
    position_cmd: list[float] = field(default_factory=list)   # normal component, m (CNT)
    position: list[float] = field(default_factory=list)
    force: list[float] = field(default_factory=list)          # normal, N, from the F/T board
    force_true: list[float] = field(default_factory=list)     # the world's pad-wall normal force
    target: list[float] = field(default_factory=list)         # the faded force target of the normal
    force_cmd: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    tangential_error: list[float] = field(default_factory=list)  # |P - P_cmd| of y, z (m)
    torque: list[list[float]] = field(default_factory=list)
    position_all: list[list[float]] = field(default_factory=list)     # the four CNT components
    position_cmd_all: list[list[float]] = field(default_factory=list)
    force_all: list[list[float]] = field(default_factory=list)
    joints: list[list[float]] = field(default_factory=list)           # q (rad)
    switches: list[tuple[float, str]] = field(default_factory=list)
    wall_x: float = math.nan                 # the wall surface along the normal (m, CNT)
    k_vp: list[float] = field(default_factory=list)
    bits_per_period: float = math.nan        # measured on the bus over the timeline (exact stuffing)

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=float)


def _approach(t: float, travel: float) -> float:
    """P_cmd along the normal: 0 until 0.6 s, a ramp to ``travel`` at 3.6 s, then held."""
    s = (t - APPROACH_FROM_S) / (APPROACH_TO_S - APPROACH_FROM_S)
    return travel * min(1.0, max(0.0, s))


def expected_contact_s(params: dict) -> float:
    """When P_cmd reaches the wall (s): the approach ramp covers ``travel_mm`` from
    APPROACH_FROM_S to APPROACH_TO_S, so it is at ``wall_gap_mm`` at 0.6 + 3.0 x gap / travel s.
    The paper's 8 mm of 10 mm give its collision time, COLLISION_S = 3.0 s."""
    return APPROACH_FROM_S + (APPROACH_TO_S - APPROACH_FROM_S) * params["wall_gap_mm"] / params["travel_mm"]


def _schedule(comparison: bool) -> list[tuple[float, Mode]]:
    if comparison:
        return [(COMPARISON_FORCE_FROM_S, Mode.FORCE)]
    return [(FCP_FROM_S, Mode.FORCE_CONSTRAINED_POSITION), (FORCE_FROM_S, Mode.FORCE)]


def _mode_at(plan: list[tuple[float, Mode]], t: float) -> Mode:
    """The normal component's mode at ``t``: the last switch of ``plan`` reached."""
    mode = Mode.POSITION
    for at, switched in plan:
        if t >= at - 1e-9:
            mode = switched
    return mode


async def run_trial(rig, world, setup: FingerSetup, gains: Gains, params: dict, *, comparison: bool,
                    progress=lambda fraction: None, bus_budget: bool = True) -> Trace:
    """Posture, then the timeline (the proposed modes, or position only for the comparison).
    ``bus_budget`` False: the loop does not check the rig's [bus] bit rate (the reference run
    on the paper's direct bus, which the in-process link carries at any rate)."""
    period = rig.period_s
    travel, gap = params["travel_mm"] * 1e-3, params["wall_gap_mm"] * 1e-3
    world.place_object((0.12, 0.12, 0.05))        # the grasp object out of the way

    devices = {j: rig.servo(j) for j in setup.joints}
    devices[f"ft_{FINGER}"] = rig.ft(f"ft_{FINGER}")
    loop = ControlLoop(devices, StepTicker(rig.step, period), period,
                       bus_budget=rig_bus_budget(rig.spec, torque_commands=True) if bus_budget else None)
    posture = JointPosture(setup, START_POSTURE, g_dis=gains.g_dis)
    trace = Trace("position control (comparison)" if comparison else "proposed")
    try:
        loop.activate(posture)
        for _ in range(round((POSTURE_MOVE_S + POSTURE_HOLD_S) / period)):
            await loop.cycle()
            _alive(loop)
        # t = 0: the thumb rests beside the wall. The CNT frame is the pad's at this posture (as
        # measured by the encoders); the experimenter puts the plate `gap` ahead of the pad,
        # parallel to it (the world's truth of where the pad is).
        q = np.array([rig.servo(j).position for j in setup.joints]) / setup.gear_ratios
        cnt = setup.contact_frame(q)
        origin, pad_axes = world.pad_frame(FINGER)
        world.place_wall(origin + (gap + world.wall_half_thickness()) * pad_axes[:, 2], normal=-pad_axes[:, 2])
        ctl = FingerForcePosition(setup, gains, force_limit=params["f_max"], q=q, base_R_cnt=cnt,
                                  base_p_cnt=setup.kinematics().forward(q)[0], modes=Mode.POSITION,
                                  ft=f"ft_{FINGER}")
        loop.switch(posture, ctl)
        trace.k_vp = list(ctl.k_vp)
        end = COMPARISON_END_S if comparison else END_S
        plan = _schedule(comparison)
        cycles = round(end / period)
        counters, syncs = rig.pump.counters, rig.sync_stats.syncs
        bits = counters.bits_in + counters.bits_out
        for k in range(cycles):
            t = k * period
            mode = _mode_at(plan, t)
            if ctl.modes.modes[NORMAL] != mode:
                ctl.set_modes([mode, Mode.POSITION, Mode.POSITION, Mode.POSITION])
                trace.switches.append((t, mode.name))
            ctl.position_cmd = ctl.hold.copy()
            ctl.position_cmd[NORMAL] += _approach(t, travel)
            force = params["f_max"] if (comparison or t < STEP_AT_S) else params["f_step"]
            ctl.force_cmd = np.array([force, 0.0, 0.0, 0.0])
            await loop.cycle()
            _alive(loop)
            trace.t.append(t)
            trace.position_cmd.append(float(ctl.position_cmd[NORMAL]))
            trace.position.append(float(ctl.position[NORMAL]))
            trace.force.append(float(ctl.force[NORMAL]))
            trace.force_true.append(world.contact_normal_force(FINGER))
            trace.target.append(float(ctl.modes.target[NORMAL]))
            trace.force_cmd.append(force)
            trace.mode.append(int(ctl.modes.modes[NORMAL]))
            trace.tangential_error.append(float(np.hypot(*(ctl.position[1:3] - ctl.position_cmd[1:3]))))
            trace.torque.append(ctl.torque.tolist())
            trace.position_all.append(ctl.position.tolist())
            trace.position_cmd_all.append(ctl.position_cmd.tolist())
            trace.force_all.append(ctl.force.tolist())
            trace.joints.append(ctl.q.tolist())
            if k % 50 == 0:
                progress(k / cycles)
        trace.bits_per_period = ((counters.bits_in + counters.bits_out - bits)
                                 / max(1, rig.sync_stats.syncs - syncs))
    finally:
        loop.close()
    trace.wall_x = gap
    return trace


def _alive(loop: ControlLoop) -> None:
    if not loop.active:
        raise ExperimentError(f"the controller was stopped: {loop.events[-1].detail if loop.events else 'no reason given'}")
