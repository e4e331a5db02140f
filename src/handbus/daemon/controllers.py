"""The controllers the daemon runs in its ControlLoop: the jog, the closing phase of a
grasp, and the selectable grasp controllers built from the first paper's laws.

- ``force_servo``: the first paper's Fig. 7 PI force servo (handbus.controllers.laws.force_servo)
  holding a constant grasp force F_r = ``force`` (N per finger) over the velocity-mode amp,
  critically damped for the reference rig at the loop period unless kp/ki are given.
- ``slip_grasp``: the first paper's eq. 12 reference F_r = (f + k df)/mu + Fi
  (handbus.controllers.laws.grasp_force_law) tracked by the same Fig. 7 servo: the grasp tightens
  while the object slips.

F (grasp force) and f (friction force) are per finger, the mean Fz and the mean Fx of the
rig's F/T boards, as the paper writes eq. 12 (and as handbus.experiments.grasp_under_slip).

The jog is a dead-man inside the loop itself: ``JogVelocity`` counts its hold time down by
the loop's dt and commands 0 once it has run out, whatever the MQTT link is doing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from handbus.controllers.laws.force_servo import REFERENCE_RIG_PLANT, ForceServoPI, critically_damped_gains
from handbus.controllers.laws.grasp_force_law import GraspForceLaw
from handbus.controllers.laws.stability import check_force_servo
from handbus.controllers.runtime import Controller

#: Motor speed limit of the grasp controllers (rad/s): 10 mm/s at the fingers, a third of the
#: reference amp's 300 rad/s (as the grasp-under-slip experiment).
SERVO_LIMIT_RAD_S = 50.0


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float | None
    unit: str
    help: str
    minimum: float
    maximum: float

    def check(self, value) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{self.name} must be a number ({self.unit or 'no unit'}), got {value!r}")
        value = float(value)
        if not math.isfinite(value) or not self.minimum <= value <= self.maximum:
            raise ValueError(f"{self.name} = {value:g} {self.unit} is outside "
                             f"[{self.minimum:g}, {self.maximum:g}] {self.unit}".rstrip())
        return value

    def describe(self) -> dict:
        return {"name": self.name, "default": self.default, "unit": self.unit, "help": self.help,
                "minimum": self.minimum, "maximum": self.maximum}


#: Everything set_params may set, checked here before it reaches a law.
PARAMS = {p.name: p for p in (
    ParamSpec("force", 2.0, "N", "force_servo: grasp force per finger", 0.05, 10.0),
    ParamSpec("mu", 0.4, "", "slip_grasp: friction coefficient of eq. 12", 0.05, 2.0),
    ParamSpec("contact_force", 1.0, "N", "slip_grasp: Fi of eq. 12", 0.0, 10.0),
    ParamSpec("slip_gain", 8.0, "", "slip_grasp: k of eq. 12", 0.0, 50.0),
    ParamSpec("kp", None, "(rad/s)/N", "Fig. 7 PI: proportional gain (default critically damped)", 0.0, 100.0),
    ParamSpec("delay_periods", 5.0, "periods", "Fig. 7 PI: command delay the default gains allow for (a free-running "
              "loop over a real bus lags more than the one period of lock-step)", 1.0, 20.0),
    ParamSpec("ki", None, "(rad/s)/(N s)", "Fig. 7 PI: integral gain (default critically damped)", 0.0, 1e5),
    ParamSpec("approach_speed", 4.0, "rad/s", "grasp: motor speed while closing on the object (the "
              "contact overshoot grows with it: ~80 N per motor rad on the reference rig)", 0.5, 60.0),
    ParamSpec("touch_force", 0.1, "N", "grasp: Fz on every board that counts as touching", 0.02, 5.0),
    ParamSpec("close_timeout", 8.0, "s", "grasp: longest the fingers may take to touch (rig time)", 0.5, 60.0),
    ParamSpec("open_speed", 20.0, "rad/s", "release: motor speed opening the fingers", 0.5, 60.0),
    ParamSpec("open_time", 0.5, "s", "release: how long the fingers open", 0.0, 5.0),
)}

CONTROLLERS = {
    "force_servo": "first paper, Fig. 7: PI force servo holding a constant grasp force (param force)",
    "slip_grasp": "first paper, eq. 12 over the Fig. 7 PI force servo: grasp force rises while the object slips",
}


def per_finger(inputs, boards: tuple[str, ...]) -> tuple[float, float]:
    """(f, F) per finger: mean Fx (friction, the weight felt) and mean Fz (squeeze)."""
    fx = fz = 0.0
    for name in boards:
        w = inputs[name]["wrench"]
        if w is None:
            raise ValueError(f"no valid F/T sample from {name} yet")
        fx += float(w[0])
        fz += float(w[2])
    return fx / len(boards), fz / len(boards)


class JogVelocity(Controller):
    """Holds ``velocity`` (rad/s) on ``axis`` for ``hold_s``, then commands 0: a dead-man.
    ``renew`` restarts the hold (each jog message does)."""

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


class CloseOnObject(Controller):
    """Closes the gripper at ``speed`` until every board feels Fz > ``touch_force``, then 0."""

    def __init__(self, gripper: str, boards: tuple[str, ...], speed: float, touch_force: float):
        self.name = "grasp:closing"
        self.reads = {b: "wrench" for b in boards}
        self.writes = {gripper: "velocity"}
        self.gripper, self.boards = gripper, boards
        self.speed, self.touch_force = speed, touch_force
        self.touched = False

    def update(self, inputs, dt):
        forces = [inputs[b]["wrench"] for b in self.boards]
        if all(w is not None and w[2] > self.touch_force for w in forces):
            self.touched = True
        return {self.gripper: 0.0 if self.touched else self.speed}


def _servo(params: dict, period_s: float) -> ForceServoPI:
    # Critically damped with the delay the daemon's loop really has: the F/T boards stream
    # on their own clock, the loop ticks late when the machine is busy, the command acts on
    # the drive's next cycle. One period (lock-step's figure) leaves no margin for that.
    gains = critically_damped_gains(REFERENCE_RIG_PLANT, period_s, round(params.get("delay_periods") or 1))
    kp, ki = params.get("kp"), params.get("ki")
    if kp is None and ki is None:
        return ForceServoPI(*gains, output_limit=SERVO_LIMIT_RAD_S)
    return ForceServoPI(gains.kp if kp is None else kp, gains.ki if ki is None else ki, 1.0,
                        output_limit=SERVO_LIMIT_RAD_S)


class _GraspBase(Controller):
    def __init__(self, gripper: str, boards: tuple[str, ...], servo: ForceServoPI):
        self.reads = {b: "wrench" for b in boards}
        self.writes = {gripper: "velocity"}
        self.gripper, self.boards, self.servo = gripper, boards, servo
        self.reference = math.nan
        self.force = math.nan

    def check_stability(self, period_s: float) -> None:
        check_force_servo(self.servo.kp, self.servo.ki, period_s, REFERENCE_RIG_PLANT)


class ForceHold(_GraspBase):
    """Fig. 7 PI force servo on a constant reference."""

    def __init__(self, gripper, boards, params: dict, period_s: float):
        super().__init__(gripper, boards, _servo(params, period_s))
        self.name = "force_servo"
        self.reference = params["force"]

    def on_activate(self, measured, handover) -> None:
        _, F = per_finger(measured, self.boards)
        self.servo.reset(F, float(handover.get(self.gripper, 0.0)))

    def update(self, inputs, dt):
        _, self.force = per_finger(inputs, self.boards)
        return {self.gripper: self.servo.update(self.reference, self.force, dt)}


class SlipGrasp(_GraspBase):
    """Eq. 12 reference from the felt friction, tracked by the Fig. 7 PI."""

    def __init__(self, gripper, boards, params: dict, period_s: float):
        super().__init__(gripper, boards, _servo(params, period_s))
        self.name = "slip_grasp"
        self.law = GraspForceLaw(params["mu"], params["contact_force"], params["slip_gain"])

    def on_activate(self, measured, handover) -> None:
        f, F = per_finger(measured, self.boards)
        self.law.reset(f)
        self.servo.reset(F, float(handover.get(self.gripper, 0.0)))

    def update(self, inputs, dt):
        f, self.force = per_finger(inputs, self.boards)
        self.reference = self.law.update(f, dt)
        return {self.gripper: self.servo.update(self.reference, self.force, dt)}


def build(name: str, gripper: str, boards: tuple[str, ...], params: dict, period_s: float) -> _GraspBase:
    if name == "force_servo":
        return ForceHold(gripper, boards, params, period_s)
    if name == "slip_grasp":
        return SlipGrasp(gripper, boards, params, period_s)
    raise ValueError(f"unknown controller '{name}' (controllers: {', '.join(CONTROLLERS)})")
