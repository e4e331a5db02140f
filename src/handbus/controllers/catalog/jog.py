"""The jog: a dead-man velocity on one axis inside the loop itself. ``JogVelocity`` counts
its hold time down by the loop's dt and commands 0 once it has run out, whatever the link
that asked for it is doing; ``renew`` restarts the hold (each jog message does)."""

from __future__ import annotations

from handbus.controllers.catalog.roles import GRIPPER, DeviceRoles
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.runtime import Controller


class JogVelocity(Controller):
    """Holds ``velocity`` (rad/s) on ``axis`` for ``hold_s``, then commands 0."""

    def __init__(self, axis: str, velocity: float, hold_s: float):
        self.name = f"jog:{axis}"
        self.reads = {axis: "velocity"}
        self.writes = {axis: "velocity"}
        self.axis = axis
        self.velocity = velocity
        self.remaining_s = hold_s

    def renew(self, velocity: float, hold_s: float) -> None:
        self.velocity, self.remaining_s = velocity, hold_s

    @property
    def expired(self) -> bool:
        return self.remaining_s <= 0.0

    def update(self, inputs, dt):
        self.remaining_s -= dt
        return {self.axis: self.velocity if self.remaining_s > 0.0 else 0.0}


def _build(roles: DeviceRoles, params: dict, period_s: float) -> JogVelocity:
    return JogVelocity(roles.of(GRIPPER)[0], params["velocity"], params["hold_s"])


ENTRY = Entry(
    name="jog",
    paper="(operator's tool, no paper)",
    summary="dead-man velocity on the gripper for hold_s, then 0 (the daemon's jog command jogs any servo axis)",
    params=(ParamSpec("velocity", 0.0, "rad/s", "motor speed (the rig file's max_velocity also applies)", -300.0, 300.0),
            ParamSpec("hold_s", 0.3, "s", "how long it holds before commanding 0", 0.05, 2.0)),
    roles=(RoleUse(GRIPPER, 1, ("velocity",), "velocity"),),
    factory=_build,
    kind="jog",
)
