"""tactile-adaptive-grasp: one grasp-and-lift on the emulated three-finger rig, over the bus.

The sequence (the third paper's Secs. III-A and IV-C):
1. bring-up: 19 nodes, F/T boards tared and tactile arrays baselined with the fingers
   hanging free, the twelve amps enabled in cyclic synchronous torque;
2. approach (position mode on every component, eqs. 9-10): each pad moves on a
   minimum-jerk path from where it hangs to 2 mm outside the object, the pad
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

Steps 2-3 and the start of 4 are the catalog's procedure (controllers/catalog/
paper3_hand_grasp.py, its constants there); this module scripts the world and records.

The manipulator is not on the hand's bus (the paper's MOTOMAN has its own position
controller): the experiment gives the emulated arm its set-points directly. Everything the
hand controller sees crossed the bus as CAN frames; the world gives the ground truth of the
evaluation (object height against the hand's, the pads' contact forces).
"""

from __future__ import annotations

import functools

from handbus.controllers.catalog.paper3_hand_grasp import APPROACH, ENTRY as HAND_GRASP, FAILED, FORCE, PRESS, SHAPES
from handbus.controllers.catalog.paper3_tactile_adaptive import LAW_LABELS, LAWS
from handbus.controllers.runtime import ControlLoop, StepTicker
from handbus.protocol.cia402 import Mode
from handbus.experiments.base import ExperimentContext, ExperimentError
from handbus.experiments.runner import open_rig
from handbus.firmware_sim.world.hand_world import cosine_move
from handbus.rig_binding import bound_roles
from handbus.rig_budget import rig_bus_budget
from handbus.experiments.tactile_adaptive_report import LiftTrace

#: How long a lock-step SYNC step may go unanswered, and the heartbeats and drive watchdogs
#: (wall time, s): 19 emulated nodes in one interpreter on a loaded two-core machine have
#: been seen to miss rig.step's 1 s and the in-process 3 s watchdog (load average 10: every
#: drive's RPDO_TIMEOUT mid-run), which stops the run for nothing physical.
STEP_TIMEOUT_S = 5.0


def _object_radius(world) -> float:
    """The object's radius (a cube: half its edge), which the paper's vision would give."""
    return float(world.model.geom("object").size[0])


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
        # The hand's geometry is the rig file's ([hand]) and the drive trains the amps'
        # (rig_binding); the world's model only simulates it (tests/sim check that the two
        # agree). The controller and its grasp procedure are the catalog's.
        if spec.hand is None:
            raise ExperimentError(f"{spec.source}: the rig file has no [hand] table (the hand's geometry)")
        roles = bound_roles(spec, {name: rig.servo(name) for name in servos})
        procedure = HAND_GRASP.build(roles, {
            "law": float(LAWS.index(law)), "initial_force": initial_force,
            "cop_average_frames": params["cop_average_frames"], "slip_average_frames": params["slip_average_frames"],
            "cop_unit": params["cop_unit"], "object_radius": _object_radius(world),
            "object_shape": float(SHAPES.index(object_kind))}, rig.period_s)
        controller, grasp = procedure.hand, procedure.hand.grasp
        wirings = controller.fingers
        trace.shares = tuple(w.share for w in wirings)
        devices = {name: rig.servo(name) for name in servos}
        for w in wirings:
            devices[w.ft] = rig.ft(w.ft)
            devices[w.tactile] = rig.tactile(w.tactile)
        period = rig.period_s
        loop = ControlLoop(devices, StepTicker(functools.partial(rig.step, timeout_s=STEP_TIMEOUT_S), period),
                           period,
                           bus_budget=rig_bus_budget(spec, torque_commands=True))
        loop.activate(procedure)

        async def cycle() -> None:
            await loop.cycle()
            if procedure.name not in loop.active:
                raise ExperimentError(f"{label}: the hand controller was stopped: {loop.events[-1].detail}")

        # 2.-3. approach and contact (the catalog's procedure, paper3_hand_grasp): the pads
        # move to the pre-grasp posture, then go through the surface in position mode
        progress("approach", 0.02)
        while procedure.phase in (APPROACH, PRESS):
            await cycle()
        progress("contact", 0.05)
        touching = [world.contact_normal_force(w.name) for w in wirings]
        if min(touching) <= 0.0:
            raise ExperimentError(f"{label}: not every pad touches the object after the approach "
                                  f"(contact forces {', '.join(f'{f:.2f}' for f in touching)} N)")
        # the grasp axis in force mode until every tactile image shows its share of the
        # initial force; then the tactile slip adapts it
        while procedure.phase == FORCE:
            await cycle()
        if procedure.phase == FAILED:
            raise ExperimentError(f"{label}: {procedure.failure()}")
        # 4. the paper's run
        world.mark_slip_reference()
        t0 = world.time
        z0 = float(world.object_position()[2])
        arm0 = world.arm_position()
        n = round(duration / period)
        for k in range(n):
            t = k * period
            z, v, a = cosine_move(t - params["lift_start"], params["lift_time"], params["lift_height"])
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
