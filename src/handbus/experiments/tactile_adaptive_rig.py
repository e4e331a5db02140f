"""tactile-adaptive-grasp: one grasp-and-lift on the emulated three-finger rig, over the bus.

The sequence (the third paper's Secs. III-A and IV-C):
1. bring-up: 19 nodes, F/T boards tared and tactile arrays baselined with the fingers
   hanging free, the twelve amps enabled in cyclic synchronous torque;
2. approach (position mode on every component, eqs. 9-10): each pad moves on a
   minimum-jerk path from where it hangs to ``APPROACH_GAP`` outside the object, the pad
   vertical (the grasp posture is planned from the object's size and place, which the
   paper's vision would give; here the emulator's world);
3. contact: still in position mode, each pad's command goes through the surface by its
   share of the initial force over the loop's stiffness (the pads touch slowly and hold the
   free-standing object centred between them, where opposed force-controlled pads pushed
   it to and fro); then the grasp axis fades into force mode on F_cmd = the initial thumb
   force (0.3 N cylinder, 1.0 N cube) times each finger's share (eq. 8; the
   force-constrained mode with its command inside the object is the same, Sec. II-D),
   until every tactile array feels its pad pressing;
4. t = 0 of the paper's plots: F_CNTy^cmd follows the tactile slip (eqs. 13-22); from
   ``lift_start`` the manipulator lifts the hand ``lift_height`` in ``lift_time`` (a
   cosine velocity profile) and holds it until the run's end.

The manipulator is not on the hand's bus (the paper's MOTOMAN has its own position
controller): the experiment gives the emulated arm its set-points directly. Everything the
hand controller sees crossed the bus as CAN frames; the world gives the ground truth of the
evaluation (object height against the hand's, the pads' contact forces).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.protocol.cia402 import Mode
from handbus.protocol.tactile_layout import TAXEL_ROW_COL, TAXEL_XY
from handbus.experiments import tactile_adaptive_hand as hand
from handbus.experiments.base import ExperimentContext, ExperimentError
from handbus.experiments.runner import open_rig
from handbus.rig_budget import rig_bus_budget
from handbus.controllers.catalog.paper3_tactile_adaptive import (LAW_LABELS, HandGraspController,
                                                              TactileGraspForce)
from handbus.experiments.tactile_adaptive_report import LiftTrace

#: Approach: pads stop this far (m) outside the object's surface ...
APPROACH_GAP = 0.002
#: ... after this long (s), then rest this long before pressing.
APPROACH_S = 1.0
APPROACH_REST_S = 0.2
#: The grasp axis' position command then goes through the surface over this time (s) ...
PRESS_S = 0.6
#: ... and holds there this long, before the grasp axis fades into force mode and settles
#: for FORCE_SETTLE_S (s): then t = 0 of the paper's run.
PRESS_SETTLE_S = 0.3
FORCE_SETTLE_S = 0.3
FORCE_TIMEOUT_S = 3.0
#: "Pressing": a pad's tactile force at least this share of its part of the initial force.
TOUCH_SHARE = 0.2
#: The pad axis along which the load slips when lifting: pad y runs up the finger.
SLIP_AXIS = "y"
#: The paper's position-loop gains (Sec. II-F): K_PP = 50 /s, K_VP = 30 N s/m on x, y, z and
#: 30 N s/m x (50 mm)^2 on the tilt about the flexion axis (paper3_modes' rotational rule),
#: kept at the bus's 9 ms period as wall-push keeps them. (They rang only while the
#: observer assumed a period of command delay, which lock-step does not have.)
K_PP = 50.0
K_VP = (30.0, 30.0, 30.0, 0.075)


#: How long a lock-step SYNC step may go unanswered, and the heartbeats and drive watchdogs
#: (wall time, s): 19 emulated nodes in one interpreter on a loaded two-core machine have
#: been seen to miss rig.step's 1 s and the in-process 3 s watchdog (load average 10: every
#: drive's RPDO_TIMEOUT mid-run), which stops the run for nothing physical.
STEP_TIMEOUT_S = 5.0


def _object_radius(world, shape: str) -> float:
    size = world.model.geom("object").size
    return float(size[0])          # cylinder radius, or the cube's half edge


def _pregrasp_radius(layout, shape: str, radius: float) -> float:
    """Where each pad stops, from the palm axis along its own azimuth."""
    if shape == "cylinder":
        return radius + APPROACH_GAP
    # a cube's face at the finger's side: the flat face is |cos(azimuth)| from the axis
    return (radius + APPROACH_GAP) / abs(math.cos(layout.azimuth))


def _tactile_force(array) -> float:
    image = array.latest
    return 0.0 if image is None else float(image.total_force)


def _minimum_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _arm_setpoint(t: float, start: float, duration: float, height: float) -> tuple[float, float, float]:
    """Cosine velocity profile: (position, velocity, acceleration) of the lift at time t."""
    s = (t - start) / duration
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return height, 0.0, 0.0
    w = math.pi / duration
    return (0.5 * height * (1.0 - math.cos(math.pi * s)), 0.5 * height * w * math.sin(math.pi * s),
            0.5 * height * w * w * math.cos(math.pi * s))


async def lift(ctx: ExperimentContext, params: dict, *, rig_path, object_kind: str, mass: float, friction: float,
               law: str, initial_force: float, duration: float, progress) -> LiftTrace:
    label = (f"cylinder {1e3 * params['cylinder_mass']:g} g + {1e3 * (mass - params['cylinder_mass']):.0f} g"
             if object_kind == "cylinder" else f"cube {1e3 * mass:g} g, {LAW_LABELS[law]}")
    trace = LiftTrace(label, object_kind, LAW_LABELS[law], mass, friction, params["lift_height"],
                      params["lift_start"], params["lift_start"] + params["lift_time"])
    progress("bring-up", 0.0)
    emu = await open_rig(object_mass=mass, object_friction=friction, rig_path=rig_path, period_s=None,
                         world_options={"object_shape": object_kind,
                                        "pad_face": "dome" if params.get("dome_pads") else "flat"},
                         comms_timeout_s=STEP_TIMEOUT_S)
    async with emu:
        rig, world, spec = emu.rig, emu.world, emu.spec
        # This experiment's first touch was tuned with SDO exchanges taking simulated time;
        # with them settled inside a step (Rig.step's default since) the 52 g cylinder's
        # first touch does not build its force. Kept as tuned until that is understood.
        rig.settle_sdo_in_step = False
        servos = [n.name for n in spec.nodes_of("servo_amp")]
        await emu.prepare(servo_modes={name: Mode.CYCLIC_SYNC_TORQUE for name in servos})
        # The hand's geometry is the rig file's ([hand]); the world's model only simulates it
        # (tests/sim check that the two agree). The pads' stiffness sets the press below.
        if spec.hand is None:
            raise ExperimentError(f"{spec.source}: the rig file has no [hand] table (the hand's geometry)")
        geometry = spec.hand
        layout = hand.hand_layout(geometry, geometry.palm)
        reduction, torque_limit = {}, {}
        for name in servos:
            drive = rig.servo(name)
            gear = drive.factors["gear_motor_revolutions"] / drive.factors["gear_shaft_revolutions"]
            reduction[name] = gear
            torque_limit[name] = drive.limits.torque_limit() * gear
        inertia = {name: geometry.joint_inertia[name] for name in servos}
        wirings = hand.finger_wirings(layout, inertia, reduction, torque_limit)
        trace.shares = tuple(w.share for w in wirings)
        extractors = [SlipExtractor(TAXEL_ROW_COL, TAXEL_XY, (9, 10),
                                    cop_average_frames=int(params["cop_average_frames"]),
                                    slip_average_frames=int(params["slip_average_frames"]),
                                    length_unit=1e-3 * params["cop_unit"]) for _ in wirings]
        grasp = TactileGraspForce(law, extractors, initial_force=initial_force, slip_axis=SLIP_AXIS)
        controller = HandGraspController(wirings, grasp, k_pp=K_PP, k_vp=K_VP)
        devices = {name: rig.servo(name) for name in servos}
        for w in wirings:
            devices[w.ft] = rig.ft(w.ft)
            devices[w.tactile] = rig.tactile(w.tactile)
        period = rig.period_s
        loop = ControlLoop(devices, StepTicker(functools.partial(rig.step, timeout_s=STEP_TIMEOUT_S), period),
                           period,
                           bus_budget=rig_bus_budget(spec, torque_commands=True))
        loop.activate(controller)

        async def cycle() -> None:
            await loop.cycle()
            if controller.name not in loop.active:
                raise ExperimentError(f"{label}: the hand controller was stopped: {loop.events[-1].detail}")

        # 2. approach
        progress("approach", 0.02)
        radius = _object_radius(world, object_kind)
        start = [p.copy() for p in controller.position_targets]
        goal = []
        for w in wirings:
            q = hand.pregrasp_posture(layout[w.name], _pregrasp_radius(layout[w.name], object_kind, radius))
            goal.append(w.space.position(q))
        steps = round(APPROACH_S / period)
        for k in range(steps + round(APPROACH_REST_S / period)):
            s = _minimum_jerk((k + 1) / steps)
            controller.position_targets = [a + (b - a) * s for a, b in zip(start, goal)]
            await cycle()
        # 3. contact, in position mode: each pad's command goes through the surface by
        # its share of the initial force over the position loop's stiffness, so the pads
        # touch slowly and centre the object between them like springs; then the grasp axis
        # fades into force mode (eq. 8) on F_cmd (the force-constrained mode with its
        # command inside the object is the same, Sec. II-D).
        progress("contact", 0.05)
        stiffness = 1.0 / (1.0 / (K_PP * K_VP[1]) + 1.0 / geometry.fingers["thumb"].pad_stiffness)
        surface = [g[1] + APPROACH_GAP for g in goal]
        steps = round(PRESS_S / period)
        for k in range(steps + round(PRESS_SETTLE_S / period)):
            s = _minimum_jerk((k + 1) / steps)
            for i, (g, w) in enumerate(zip(goal, wirings)):
                target = g.copy()
                target[1] = g[1] + s * (surface[i] + w.share * initial_force / stiffness - g[1])
                controller.position_targets[i] = target
            await cycle()
        touching = [world.contact_normal_force(w.name) for w in wirings]
        if min(touching) <= 0.0:
            raise ExperimentError(f"{label}: not every pad touches the object after the approach "
                                  f"(contact forces {', '.join(f'{f:.2f}' for f in touching)} N)")
        controller.hold_force()
        # t = 0 once every pad's tactile image shows its share of the initial force (the
        # images lag the contact by up to a frame period and 15 segments).
        settled = 0
        for _ in range(round(FORCE_TIMEOUT_S / period)):
            await cycle()
            felt = [_tactile_force(rig.tactile(w.tactile)) for w in wirings]
            pressing = all(f >= TOUCH_SHARE * w.share * initial_force for f, w in zip(felt, wirings))
            settled = settled + 1 if pressing else 0
            if settled * period >= FORCE_SETTLE_S:
                break
        else:
            raise ExperimentError(f"{label}: the tactile arrays did not all feel the initial grasp force "
                                  f"within {FORCE_TIMEOUT_S:g} s (felt {', '.join(f'{f:.2f}' for f in felt)} N)")
        # 4. the paper's run
        controller.start_adapting()
        world.mark_slip_reference()
        t0 = world.time
        z0 = float(world.object_position()[2])
        arm0 = world.arm_position()
        n = round(duration / period)
        for k in range(n):
            t = k * period
            z, v, a = _arm_setpoint(t, params["lift_start"], params["lift_time"], params["lift_height"])
            world.set_arm_target(arm0 + z, v, a)
            await cycle()
            trace.t.append(world.time - t0)
            trace.desired.append(grasp.force)
            trace.thumb_force.append(float(controller.measured_force[0]))
            trace.pad_force.append(grasp.normal_force.tolist())
            trace.e_sx.append(grasp.e_sx.tolist())
            trace.e_bar_sx.append(float(grasp.e_bar_sx[0]))
            trace.slip_term.append(grasp.slip_term)
            trace.height.append(float(world.object_position()[2]) - z0)
            trace.hand_height.append(world.arm_position() - arm0)
            if k % 50 == 0:
                progress(f"t = {t:.1f} s", 0.08 + 0.92 * k / n)
        trace.end_contact_forces = tuple(world.contact_normal_force(w.name) for w in wirings)
        trace.simulated_s = world.time
        loop.close()
    return trace
