"""The first paper's grasp controllers on a two-finger gripper.

- ``force_servo``: Fig. 7's PI force servo holding a constant grasp force F_r = ``force`` per
  finger.
- ``slip_grasp``: eq. 12's reference F_r = (f + k df)/mu + Fi
  (handbus.controllers.laws.grasp_force_law) tracked by the same Fig. 7 servo: the grasp
  tightens while the object slips; eq. 11's dV (handbus.controllers.laws.slip_index) is kept
  for the record.

f and F are per finger (`TwoFingerGripper.per_finger`): the mean Fx and Fz of the fingertip
boards, as the paper writes eq. 12.
"""

from __future__ import annotations

import math

from handbus.controllers.catalog.force_servo import SERVO_PARAMS, fig7_servo
from handbus.controllers.catalog.roles import FINGER_FT, GRIPPER, DeviceRoles, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.force_servo import REFERENCE_RIG_PLANT, ForceServoPI, ForceServoPlant
from handbus.controllers.laws.grasp_force_law import ROBOT_CONTACT_FORCE, SLIP_GAIN, GraspForceLaw
from handbus.controllers.laws.slip_index import SlipIndex
from handbus.controllers.laws.stability import check_force_servo
from handbus.controllers.runtime import Controller

#: What the first paper's controllers read and command.
GRIPPER_ROLES = (RoleUse(GRIPPER, 1, (), "velocity"), RoleUse(FINGER_FT, 2, ("wrench",)))


class _ServoGrasp(Controller):
    """A grasp-force reference tracked by the Fig. 7 PI over the velocity-mode amp."""

    def __init__(self, hand: TwoFingerGripper, servo: ForceServoPI, plant: ForceServoPlant):
        self.hand = hand
        self.reads = hand.ft_reads()
        self.writes = {hand.gripper: "velocity"}
        self.servo, self.plant = servo, plant
        self.reference = math.nan
        self.force = math.nan
        self.command = 0.0

    def check_stability(self, period_s: float) -> None:
        check_force_servo(self.servo.kp, self.servo.ki, period_s, self.plant)   # raises if unstable


class ForceHold(_ServoGrasp):
    """First paper, Fig. 7: the PI force servo on a constant reference ``reference`` (N)."""

    def __init__(self, hand: TwoFingerGripper, servo: ForceServoPI, force: float,
                 plant: ForceServoPlant = REFERENCE_RIG_PLANT):
        super().__init__(hand, servo, plant)
        self.name = "force_servo"
        self.reference = float(force)

    def on_activate(self, measured, handover) -> None:
        _, F = self.hand.per_finger(measured)
        self.command = float(handover.get(self.hand.gripper, 0.0))
        self.servo.reset(F, self.command)

    def update(self, inputs, dt):
        _, self.force = self.hand.per_finger(inputs)
        self.command = self.servo.update(self.reference, self.force, dt)
        return {self.hand.gripper: self.command}


class SlipGraspController(_ServoGrasp):
    """First paper: eq. 12 reference F_r from the felt friction, tracked by the Fig. 7 PI
    force servo over the velocity-mode amp; eq. 11's dV and f/F kept for the record."""

    def __init__(self, law: GraspForceLaw, servo: ForceServoPI, hand: TwoFingerGripper,
                 plant: ForceServoPlant = REFERENCE_RIG_PLANT):
        super().__init__(hand, servo, plant)
        self.law = law
        self.slip = SlipIndex(law.mu, law.df_window)
        self.dv = 0.0

    def on_activate(self, measured, handover) -> None:
        f, F = self.hand.per_finger(measured)
        self.law.reset(f)
        self.slip.reset(f, F)
        self.command = float(handover.get(self.hand.gripper, 0.0))
        self.servo.reset(F, self.command)
        self.reference = self.law.reference(f, 0.0)

    def update(self, inputs, dt):
        f, self.force = self.hand.per_finger(inputs)
        self.reference = self.law.update(f, dt)
        self.dv = self.slip.update(f, self.force, dt).dv
        self.command = self.servo.update(self.reference, self.force, dt)
        return {self.hand.gripper: self.command}


def _force_servo(roles: DeviceRoles, params: dict, period_s: float) -> ForceHold:
    plant = roles.properties["force_servo_plant"]       # the rig file's [gripper] (rig_binding)
    return ForceHold(TwoFingerGripper.of(roles), fig7_servo(params, period_s, plant), params["force"], plant)


def _slip_grasp(roles: DeviceRoles, params: dict, period_s: float) -> SlipGraspController:
    law = GraspForceLaw(params["mu"], params["contact_force"], params["slip_gain"])
    plant = roles.properties["force_servo_plant"]
    grasp = SlipGraspController(law, fig7_servo(params, period_s, plant), TwoFingerGripper.of(roles), plant)
    grasp.name = "slip_grasp"
    return grasp


FORCE_SERVO = Entry(
    name="force_servo",
    paper="first paper, Fig. 7",
    summary="PI force servo holding a constant grasp force per finger (param force)",
    params=(ParamSpec("force", 2.0, "N", "grasp force per finger", 0.05, 10.0), *SERVO_PARAMS),
    roles=GRIPPER_ROLES,
    factory=_force_servo,
    needs=("force_servo_plant",),
)

SLIP_GRASP = Entry(
    name="slip_grasp",
    paper="first paper, eq. 12 over the Fig. 7 PI",
    summary="F_r = (f + k df)/mu + Fi tracked by the PI force servo: the grasp force rises while the object slips",
    params=(ParamSpec("mu", 0.4, "", "friction coefficient of eq. 12", 0.05, 2.0),
            ParamSpec("contact_force", ROBOT_CONTACT_FORCE, "N", "Fi of eq. 12 (first paper's robot: 1.0 N)",
                      0.0, 10.0),
            ParamSpec("slip_gain", SLIP_GAIN, "", "k of eq. 12 (first paper: 8.0)", 0.0, 50.0),
            *SERVO_PARAMS),
    roles=GRIPPER_ROLES,
    factory=_slip_grasp,
    needs=("force_servo_plant",),
)
