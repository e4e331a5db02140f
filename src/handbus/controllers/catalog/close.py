"""Closing on the object (the first paper's approach, Figs. 8-9 start from it): the gripper
closes in velocity mode until every fingertip F/T board feels the object, then commands 0.

Fast through free space, braking toward ``contact_angle`` (motor rad from where it starts)
down to ``touch_speed`` when the contact angle is known (the emulator's geometry); at
``touch_speed`` all the way when it is not (a real rig, the daemon). Zero from the cycle the
touch is seen: the grasp controller takes over from a standing motor (a hand-over at closing
speed would start a PI's integral at that speed and squeeze far past the target).
"""

from __future__ import annotations

import math

from handbus.controllers.catalog.roles import FINGER_FT, GRIPPER, DeviceRoles, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.runtime import Controller

#: Motor speed through free space (finger 12 mm/s) and for the last radians before the
#: object (0.8 mm/s: at Kx = 80 N/rad the force rises 320 N/s on contact, ~0.6 N in the
#: cycle it is seen plus what the amp's 10 ms lag adds while it stops).
APPROACH_SPEED = 60.0
TOUCH_SPEED = 4.0
#: Braking between the two: v = sqrt(TOUCH^2 + 2 A (r - TOUCH_ZONE)) at r motor rad before the
#: contact, A half of what the current-limited amp can do (~800 rad/s^2), so it follows; the
#: last TOUCH_ZONE rad (the object a little off centre, the fingers' compliance) at touch speed.
BRAKING_RAD_S2 = 400.0
TOUCH_ZONE = 0.5
#: Touch: every fingertip board reads Fz above this (N; ~8x the count noise).
TOUCH_FORCE = 0.1


class CloseOnObject(Controller):
    def __init__(self, hand: TwoFingerGripper, contact_angle: float | None = None, *,
                 touch_speed: float = TOUCH_SPEED, touch_force: float = TOUCH_FORCE,
                 approach_speed: float = APPROACH_SPEED):
        self.name = "grasp:closing"
        self.hand = hand
        self.reads = {hand.gripper: "position", **hand.ft_reads()}
        self.writes = {hand.gripper: "velocity"}
        self.contact_angle = contact_angle
        self.touch_speed, self.touch_force, self.approach_speed = touch_speed, touch_force, approach_speed
        self.touched = False
        self._start = 0.0

    def on_activate(self, measured, handover) -> None:
        self._start = float(measured[self.hand.gripper]["position"])
        self.touched = False

    def update(self, inputs, dt):
        forces = [inputs[b]["wrench"] for b in self.hand.ft]
        if all(w is not None for w in forces) and min(w[2] for w in forces) > self.touch_force:
            self.touched = True
        if self.touched:
            return {self.hand.gripper: 0.0}
        if self.contact_angle is None:
            return {self.hand.gripper: self.touch_speed}
        remaining = self.contact_angle - (float(inputs[self.hand.gripper]["position"]) - self._start)
        braking = math.sqrt(self.touch_speed ** 2 + 2.0 * BRAKING_RAD_S2 * max(0.0, remaining - TOUCH_ZONE))
        return {self.hand.gripper: min(self.approach_speed, braking)}


class OpenGripper(Controller):
    """Opens the gripper by ``angle`` motor rad at ``speed`` (rad/s), then stands still (the
    second paper's robot letting go once the receiver holds the object)."""

    def __init__(self, hand: TwoFingerGripper, angle: float, speed: float):
        self.hand = hand
        self.reads = {hand.gripper: "position"}
        self.writes = {hand.gripper: "velocity"}
        self.angle, self.speed = angle, speed
        self._start = 0.0
        self.done = False

    def on_activate(self, measured, handover) -> None:
        self._start = float(measured[self.hand.gripper]["position"])
        self.done = False

    def update(self, inputs, dt):
        opened = self._start - float(inputs[self.hand.gripper]["position"])
        self.done = opened >= self.angle
        return {self.hand.gripper: 0.0 if self.done else -self.speed}


def _build(roles: DeviceRoles, params: dict, period_s: float) -> CloseOnObject:
    return CloseOnObject(TwoFingerGripper.of(roles), touch_speed=params["approach_speed"],
                         touch_force=params["touch_force"])


ENTRY = Entry(
    name="close_on_object",
    paper="first paper, the approach of Figs. 8-9",
    summary="close the gripper at approach_speed until every fingertip board feels Fz > touch_force, then stop",
    params=(
        ParamSpec("approach_speed", TOUCH_SPEED, "rad/s", "motor speed while closing on the object (the contact "
                  "overshoot grows with it: ~80 N per motor rad on the reference rig)", 0.5, 60.0),
        ParamSpec("touch_force", TOUCH_FORCE, "N", "Fz on every fingertip board that counts as touching", 0.02, 5.0),
    ),
    roles=(RoleUse(GRIPPER, 1, ("position",), "velocity"), RoleUse(FINGER_FT, 2, ("wrench",))),
    factory=_build,
    kind="closing",
)
