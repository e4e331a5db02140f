"""The second paper's hand-over giver on a two-finger gripper: eq. 9's grasp force
(handbus.controllers.laws.handover, giver) from the per-finger weight felt, tracked by the
first paper's Fig. 7 PI force servo over the velocity-mode amp.

Until `arm` the detector follows the felt weight (the law is reset every cycle), so settling
after the pick-up is not taken for the receiver: eq. 9 with +alpha, the holding phase. Once
armed, the law's detector compares with the weight felt at arming and a change (the receiver
taking hold) starts the release, eq. 9 with -alpha. The daemon runs it unarmed (holding);
arming belongs to a scenario that has a receiver (handbus.experiments.handover).
"""

from __future__ import annotations

import math

from handbus.controllers.catalog.force_servo import SERVO_PARAMS, fig7_servo
from handbus.controllers.catalog.paper1_slip_grasp import GRIPPER_ROLES
from handbus.controllers.catalog.roles import DeviceRoles, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, ParamSpec
from handbus.controllers.laws.force_servo import REFERENCE_RIG_PLANT, ForceServoPI, ForceServoPlant
from handbus.controllers.laws.handover import (CONTACT_FILTER_TIME_CONSTANT, CONTACT_THRESHOLD, PAPER_ALPHA, PAPER_MU,
                                               HandoverLaw, Role, WeightChangeDetector)
from handbus.controllers.laws.stability import check_force_servo
from handbus.controllers.runtime import Controller


class HandoverGiver(Controller):
    def __init__(self, law: HandoverLaw, servo: ForceServoPI, hand: TwoFingerGripper,
                 plant: ForceServoPlant = REFERENCE_RIG_PLANT):
        self.hand = hand
        self.reads = hand.ft_reads()
        self.writes = {hand.gripper: "velocity"}
        self.law, self.servo, self.plant = law, servo, plant
        self.armed = False
        self.reference = math.nan
        self.command = 0.0
        self.phase = law.phase
        self.contact = False

    def on_activate(self, measured, handover) -> None:
        f, F = self.hand.per_finger(measured)
        self.law.reset(f)
        self.command = float(handover.get(self.hand.gripper, 0.0))
        self.servo.reset(F, self.command)

    def arm(self) -> None:
        self.armed = True

    def update(self, inputs, dt):
        f, F = self.hand.per_finger(inputs)
        if not self.armed:
            self.law.reset(f)
        cmd = self.law.update(f, dt)
        self.reference, self.phase, self.contact = cmd.grasp_force, cmd.phase, cmd.receiver_contact
        self.command = self.servo.update(self.reference, F, dt)
        return {self.hand.gripper: self.command}

    def check_stability(self, period_s: float) -> None:
        check_force_servo(self.servo.kp, self.servo.ki, period_s, self.plant)


def _build(roles: DeviceRoles, params: dict, period_s: float) -> HandoverGiver:
    law = HandoverLaw(Role.GIVER, params["mu"], params["alpha"],
                      WeightChangeDetector(params["contact_threshold"], CONTACT_FILTER_TIME_CONSTANT))
    plant = roles.properties["force_servo_plant"]       # the rig file's [gripper] (rig_binding)
    giver = HandoverGiver(law, fig7_servo(params, period_s, plant), TwoFingerGripper.of(roles), plant)
    giver.name = "handover_giver"
    return giver


ENTRY = Entry(
    name="handover_giver",
    paper="second paper, eq. 9 (giver) over the first paper's Fig. 7 PI",
    summary="hold with F = f/mu + alpha per finger; once armed, release with f/mu - alpha as the receiver takes "
            "the weight (through the daemon: the holding phase)",
    params=(ParamSpec("mu", PAPER_MU, "", "the mu of eq. 9 (paper: 0.4)", 0.05, 2.0),
            ParamSpec("alpha", PAPER_ALPHA, "N", "eq. 9's margin: +alpha holding, -alpha releasing (paper: 0.5 N)",
                      0.0, 3.0),
            ParamSpec("contact_threshold", CONTACT_THRESHOLD, "N", "change in the felt weight (per finger) that is "
                      "the receiver's contact", 0.02, 1.0),
            *SERVO_PARAMS),
    roles=GRIPPER_ROLES,
    factory=_build,
    needs=("force_servo_plant",),
)
