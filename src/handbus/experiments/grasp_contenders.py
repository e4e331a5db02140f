"""The papers' grasp controllers as contenders of `handctl compare`, each wired as its experiment wires it.

Every contender closes the reference gripper on the object the way its paper's experiment
does, with that paper's parameters, and then runs in a ControlLoop on the same devices; the
scenario (grasp_scenario.py) does the rest. What each is:

``eq12-pi`` (first paper, grasp-under-slip): CloseOnObject, then eq. 12,
    F_r = (f + k df)/mu + Fi with Fi = 1.0 N, k = 8.0, tracked by the Fig. 7 PI force servo
    (critically damped at 2 ms) over the velocity-mode amp. Its mu is the object's true
    friction, as in the paper's experiment (mu known): the only contender told anything
    about the object.
``grasp-pid`` (fourth paper, force-step): touch, then the grasp-force PI-D (eq. 10,
    k_gp = 0.1 (set 1), k_gi = 1e-5, k_gd = 0.25) through eq. 9 and the velocity-torque
    transformer (eq. 1, J_eff and B_eff designed for set 1) at the paper's 250 Hz. It has no
    slip sense and holds the desired force it is given: the paper's 4.5 N.
``flc`` (fifth paper, fuzzy-slip): FLC1 decides the touch force: with the fingertips at
    the object (zero x, y, z position errors) Table I gives "sp", 2.0 N per finger. FLC2
    (Table III) takes over the gripper when the table starts, with the measured grasp force
    and the F/T slip rate max(0, df/dt)/(2 k_t) as inputs, 0.05 rad/s per volt to the amp
    (fuzzy-slip's parameters); it holds at 4 N (its "pos" set) when nothing slips.
``tactile`` (third paper, eqs. 13-20): touch at the paper's initial 0.3 N, then each
    tactile array's image goes through the slip extractor (eqs. 13, 15: centre-of-pressure
    differences, moving average, 3x3 Gaussian) and the slip-adaptive update (eqs. 14-20,
    Table II, floor 0.3 N, cap 4.0 N: Table I's fingertip force) sets the desired grasp
    force, tracked by the reference rig's own force servo (Fig. 7 PI, eq12-pi's gains, at
    setpoint weight 1 and with the reference's rate fed forward: the paper's DOB force mode
    needs its torque-mode hand, and the weight 1/3 lagged the law's ramp by 78 ms). Two
    fingers, not three: the
    per-finger weights are chosen so every sum over fingers in eqs. 16-20 is the paper's
    hand's at the same grasp force (thumb f, fingers f/2 each): m_i = (2.5 + 1.25)/2 =
    1.875, h_p = (2.5 0.075 + 1.25 0.5 (0.025 + 0.005)) / (2 1.875) = 0.055 on both pads.
    Gravity runs along the pads' y (rows), so pad y is the law's x (Table II: G_py = 0).
    Measured on this rig (docs/rig_model.md, "handctl compare: the tactile contender"): with
    a rigid pad's image the object's 50 mm face covering the 27 mm pad moved no centre of
    pressure while it slid, e_S stayed 0 and all 3 objects dropped; the pads now image
    through the fingertip's elastic layer (firmware_sim/world/pad_layer.py), and with the
    ramp tracked it holds 8 of 8 (seed 1), slip 4-29 mm. It cannot hold an object that needs
    more than its 4.0 N cap (force_ceiling_N: DROP>cap in the table).
"""

from __future__ import annotations

import math

from handbus.controllers.catalog.roles import TwoFingerGripper
from handbus.controllers.catalog.tactile_slip import (TACTILE_INITIAL_N, TACTILE_MAXIMUM_N,  # noqa: F401
                                                      TWO_FINGER_TABLE_II, TactileSlipGrasp,
                                                      tracking_servo)
from handbus.controllers.laws.fuzzy import FLC1, FLC2
from handbus.controllers.laws.grasp_force_law import GraspForceLaw
from handbus.controllers.runtime import ControlLoop
from handbus.rig_binding import taxel_layout
from handbus.experiments import force_step, fuzzy_slip, grasp_under_slip
from handbus.experiments.base import ExperimentError
from handbus.experiments.rig_constants import force_servo_plant, gripper_constants
from handbus.experiments.grasp_scenario import Contender, Engagement

# -- eq12-pi: the first paper ------------------------------------------------------------
EQ12_PARAMS = grasp_under_slip.EXPERIMENT.resolve({})


async def engage_eq12(arena, make_ticker) -> Engagement:
    rig, world = arena.rig, arena.world
    loop = ControlLoop(force_step.gripper_devices(rig), make_ticker(rig.period_s), rig.period_s,
                       bus_budget=arena.bus_budget())
    hand = TwoFingerGripper.of_rig(rig.spec)
    close = grasp_under_slip.CloseOnObject(hand, world.grasp_geometry().motor_angle_at_contact)
    loop.activate(close)
    for _ in range(round(grasp_under_slip.CLOSE_TIMEOUT_S / rig.period_s)):
        await loop.cycle()
        if close.touched:
            break
    else:
        raise ExperimentError(f"eq12-pi: the fingers did not touch the object within "
                              f"{grasp_under_slip.CLOSE_TIMEOUT_S:g} s")
    law = GraspForceLaw(world.object_friction, EQ12_PARAMS["contact_force"], EQ12_PARAMS["slip_gain"])
    grasp = grasp_under_slip.SlipGraspController(law, grasp_under_slip.servo_for(EQ12_PARAMS, rig.period_s, rig.spec), hand)
    loop.switch(close, grasp)
    return Engagement(loop, grasp, reference=lambda: grasp.reference)


# -- grasp-pid: the fourth paper ---------------------------------------------------------
#: The fourth paper's desired force (Fig. 6, the higher one) and gain set 1.
PID_DESIRED_N = 4.5
PID_PARAMS = force_step.EXPERIMENT.resolve({})


async def engage_pid(arena, make_ticker) -> Engagement:
    rig = arena.rig
    constants = gripper_constants(rig.spec, arena.world)
    period = force_step.CONTROL_PERIOD_S
    design = force_step.design_transformer(constants, k_gp=PID_PARAMS["k_gp"], period_s=period)
    await force_step.touch_object(rig, constants, PID_DESIRED_N)
    ctl = force_step.GraspForceStep(constants, design, k_gp=PID_PARAMS["k_gp"], k_gi=PID_PARAMS["k_gi"],
                                    k_gd=PID_PARAMS["k_gd"], desired=PID_DESIRED_N,
                                    hand=TwoFingerGripper.of_rig(rig.spec), name="grasp-force PI-D")
    loop = ControlLoop(force_step.gripper_devices(rig), make_ticker(period), period)
    loop.activate(ctl)
    return Engagement(loop, ctl, reference=lambda: ctl.desired)


# -- flc: the fifth paper ----------------------------------------------------------------
FLC_PARAMS = fuzzy_slip.EXPERIMENT.resolve({})


def flc1_touch_force() -> float:
    """FLC1 (Table I) with the fingertips at the object: zero x, y and z position errors."""
    return FLC1(force_range=FLC_PARAMS["force_range"]).update(0.0, 0.0, 0.0, force_step.CONTROL_PERIOD_S)


async def engage_flc(arena, make_ticker) -> Engagement:
    rig, world = arena.rig, arena.world
    await force_step.touch_object(rig, gripper_constants(rig.spec, world), flc1_touch_force())
    flc = FLC2(force_range=FLC_PARAMS["force_range"], slip_rate_range=FLC_PARAMS["slip_rate_range"])
    slip = fuzzy_slip.FrictionSlipRate(2.0 * world.pad_friction_gains.k_t, rig.period_s)
    ctl = fuzzy_slip.FuzzySlipGrasp(flc, slip, FLC_PARAMS["speed_per_volt"], TwoFingerGripper.of_rig(rig.spec))
    loop = ControlLoop(force_step.gripper_devices(rig), make_ticker(rig.period_s), rig.period_s)
    return Engagement(loop, ctl, start_with_table=True, reference=lambda: math.nan)


# -- tactile: the third paper ------------------------------------------------------------
# TWO_FINGER_TABLE_II, TACTILE_INITIAL_N/MAXIMUM_N and TactileSlipGrasp (eqs. 13-20 over the
# Fig. 7 PI): handbus.controllers.catalog.tactile_slip.
TACTILE_PADS = ("tactile_left", "tactile_right")
#: The reference tactile arrays' taxels (the device layer's layout) for the slip extractor.
TAXELS = taxel_layout()


async def engage_tactile(arena, make_ticker) -> Engagement:
    rig, world = arena.rig, arena.world
    await force_step.touch_object(rig, gripper_constants(rig.spec, world), TACTILE_INITIAL_N)
    devices = {**force_step.gripper_devices(rig), **{pad: rig.tactile(pad) for pad in TACTILE_PADS}}
    ctl = TactileSlipGrasp(tracking_servo({}, rig.period_s, force_servo_plant(rig.spec)),
                           TwoFingerGripper.of_rig(rig.spec, tactile=True), TAXELS)
    ctl.name = "tactile slip-adaptive"
    loop = ControlLoop(devices, make_ticker(rig.period_s), rig.period_s, bus_budget=arena.bus_budget())
    loop.activate(ctl)
    return Engagement(loop, ctl, reference=lambda: ctl.reference)


CONTENDERS: dict[str, Contender] = {c.name: c for c in (
    Contender("eq12-pi", "first paper, eq. 12 + Fig. 7",
              "F_r = (f + k df)/mu + Fi tracked by the PI force servo (mu: the object's)",
              {"Fi_N": EQ12_PARAMS["contact_force"], "k": EQ12_PARAMS["slip_gain"], "mu": "the object's"},
              engage_eq12),
    Contender("tactile", "third paper, eqs. 13-20",
              "tactile slip extractor -> slip-adaptive grasp force (Table II) -> PI force servo",
              {"initial_N": TACTILE_INITIAL_N, "maximum_N": TACTILE_MAXIMUM_N, "m_i": TWO_FINGER_TABLE_II.m[0],
               "h_p": TWO_FINGER_TABLE_II.h_px[0]}, engage_tactile, force_ceiling_N=TACTILE_MAXIMUM_N),
    Contender("grasp-pid", "fourth paper, eqs. 1, 8-12",
              "grasp-force PI-D through the velocity-torque transformer, 250 Hz, desired 4.5 N",
              {"desired_N": PID_DESIRED_N, "k_gp": PID_PARAMS["k_gp"], "k_gi": PID_PARAMS["k_gi"],
               "k_gd": PID_PARAMS["k_gd"], "period_s": force_step.CONTROL_PERIOD_S}, engage_pid,
              force_ceiling_N=PID_DESIRED_N),
    Contender("flc", "fifth paper, FLC1 + FLC2",
              "FLC1 touch force, then FLC2 (force, F/T slip rate -> motor voltage) from the table start",
              {"touch_N": flc1_touch_force(), "force_range_N": FLC_PARAMS["force_range"],
               "slip_rate_range_m_s": FLC_PARAMS["slip_rate_range"],
               "speed_per_volt": FLC_PARAMS["speed_per_volt"]}, engage_flc),
)}
