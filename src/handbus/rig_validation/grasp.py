"""Closing the fingers on the object and holding it with a known grasp force, through the drivers.

Closing runs in cyclic synchronous velocity: fast through free space, slowly for the last
radians before the object (so the touch does not knock the fingers back open), then a
proportional force servo on the mean F/T Fz until the force has settled at the target.

Holding switches to cyclic synchronous torque with tau = 2 k2 F (first paper, Fig. 7: finger
travel k2 per motor radian, both fingers on one motor), which gives each finger exactly F in
statics whatever the sensors read. The switch is bumpless: the torque command goes out in
the same cycle as the mode change. Without that the drive would sit at zero torque for the
cycle or two the mode change takes, and the finger springs (80 N/rad at the motor, nothing
damping them once the current loop cancels the back-EMF) would throw the fingers open.
"""

from __future__ import annotations

import asyncio
from typing import Callable

from handbus.errors import HandbusError
from handbus.protocol.cia402 import Mode
from handbus.rig_validation.session import Session

#: Motor speed through free space, rad/s (finger 12 mm/s).
APPROACH_SPEED = 60.0
#: Motor speed for the last radians before the object, rad/s (finger 1.6 mm/s).
TOUCH_SPEED = 8.0
#: Where the slow approach starts: this far (motor rad) before the contact angle, enough for
#: the current-limited amp to brake from APPROACH_SPEED (60^2 / (2 * 800 rad/s^2) = 2.3 rad).
SLOW_ZONE = 3.0
#: Both fingers feel the object: Fz above this on both boards (N; 8x the Fz count noise).
TOUCH_FORCE = 0.1
#: Proportional force servo in velocity mode: rad/s of motor speed per N of force error. With
#: Kx = 80 N/rad the force loop's bandwidth is 80 rad/s, under the amp's ~110 rad/s (eq. 7).
FORCE_GAIN = 1.0
#: Settled: mean Fz within this of the target (N) over the last SETTLE_CYCLES cycles.
SETTLE_TOLERANCE = 0.05
SETTLE_CYCLES = 25

Cycle = Callable[[], None]


def grasp_force(session: Session) -> float:
    """Mean of the two F/T boards' Fz (N): the grasp force per finger as the drivers see it."""
    left = session.rig.ft("ft_left").latest_valid
    right = session.rig.ft("ft_right").latest_valid
    if left is None or right is None:
        raise HandbusError("no valid F/T sample yet from ft_left/ft_right: are the streams running?")
    return 0.5 * (float(left.wrench[2]) + float(right.wrench[2]))


async def close_on_object(session: Session, force: float, *, on_cycle: Cycle | None = None,
                          timeout_s: float = 2.0) -> float:
    """Close the fingers (gripper enabled in CSV) until each presses the object with ``force``
    N and the force has settled; returns the simulated time of the touch (s)."""
    rig, gripper = session.rig, session.rig.servo()
    contact_angle = session.world.grasp_geometry().motor_angle_at_contact
    start = gripper.position
    cycles = round(timeout_s / session.period_s)
    touch_time = None
    settled = 0
    for _ in range(cycles):
        left = rig.ft("ft_left").latest_valid
        right = rig.ft("ft_right").latest_valid
        if touch_time is None and min(left.wrench[2], right.wrench[2]) > TOUCH_FORCE:
            touch_time = session.time
        if touch_time is not None:
            error = force - grasp_force(session)
            settled = settled + 1 if abs(error) < SETTLE_TOLERANCE else 0
            if settled >= SETTLE_CYCLES:
                return touch_time
            gripper.command_velocity(FORCE_GAIN * error)
        elif gripper.position - start < contact_angle - SLOW_ZONE:
            gripper.command_velocity(APPROACH_SPEED)
        else:
            gripper.command_velocity(TOUCH_SPEED)
        await rig.step()
        if on_cycle is not None:
            on_cycle()
    what = "touch the object" if touch_time is None else f"settle at {force:.3f} N"
    raise HandbusError(f"the fingers did not {what} within {timeout_s:g} s of closing "
                       f"(grasp force {grasp_force(session):.3f} N, motor at {gripper.position:.3f} rad)")


async def hold_with_torque(session: Session, force: float, *, not_above: bool = False) -> float:
    """Switch the gripper to CST holding ``force`` N per finger (tau = 2 k2 F, bumpless).

    The torque travels in per mille of the rated torque (8 mN*m: 0.02 N of grasp force per
    step); the driver rounds to the nearest step, ``not_above`` takes the largest step whose
    force does not exceed ``force`` instead. Returns the torque commanded (N*m)."""
    rig, gripper = session.rig, session.rig.servo()
    torque = session.world.grasp_geometry().torque_for_grasp_force(force)
    scale = gripper.scaling.torque
    if not_above:
        torque = scale.to_si(scale.limit_raw(torque))
    switching = asyncio.create_task(gripper.enable(Mode.CYCLIC_SYNC_TORQUE))
    await asyncio.sleep(0)  # enable() has sent its RPDOs (mode change, zero torque) ...
    gripper.command_torque(torque)  # ... and this one follows them before the next SYNC
    async with rig.ticking():
        await switching
    return scale.to_si(gripper.target_torque_raw)
