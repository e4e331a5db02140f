"""The rig's own constants as the two-finger scenarios take them: from the rig file they run
on (its ``[gripper]``, bound by handbus.rig_binding as the daemon binds them), never from the
emulator's model, which only simulates the same drive train (tests/sim check that the two
agree). What the scene decides, where the fingers meet the object, is the world's.

``validate`` runs before a rig exists, so it reads the reference rig's file (the rig every
two-finger scenario opens); ``run`` reads the opened rig's own spec.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

from handbus.controllers.catalog.paper4_pid_grasp import GripperConstants
from handbus.controllers.laws.force_servo import ForceServoPlant
from handbus.experiments.base import ExperimentError
from handbus.experiments.runner import REFERENCE_RIG
from handbus.rig_binding import gripper_properties
from handbus.rig_file import RigSpec, load_rig


@functools.cache
def reference_spec() -> RigSpec:
    """The packaged reference rig's file, read once."""
    return load_rig(REFERENCE_RIG)


def _gripper(spec: RigSpec, key: str) -> Any:
    properties = gripper_properties(spec)
    if key not in properties:
        raise ExperimentError(f"rig '{spec.name}' ({spec.source}) has no [gripper] table: this scenario needs "
                              f"the gripper's drive train (see handbus/rigs/reference.toml)")
    return properties[key]


def gripper_constants(spec: RigSpec, world: Any | None = None) -> GripperConstants:
    """The fourth paper's drive-train constants of rig ``spec``; the contact angle (motor rad
    from open where the fingers touch the object) from the scene when there is one, else
    unknown (the approach then goes slowly all the way, as on real hardware)."""
    constants = _gripper(spec, "gripper_constants")
    if world is None:
        return constants
    return dataclasses.replace(constants, contact_angle=world.grasp_geometry().motor_angle_at_contact)


def force_servo_plant(spec: RigSpec | None = None) -> ForceServoPlant:
    """The first paper's Fig. 7 plant of rig ``spec`` (the reference rig's when None)."""
    return _gripper(reference_spec() if spec is None else spec, "force_servo_plant")
