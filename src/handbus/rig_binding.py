"""What the controller catalog needs from a rig beyond its device roles, bound once the rig is
up: the tactile arrays' taxel layout (the device layer's) and a multi-finger hand's layout and
finger wirings (the rig file's ``[hand]`` geometry with the gear ratio and torque limit each
servo amp reported at bring-up, 0x6091 and 0x6072), and a two-finger gripper's drive train
(the rig file's ``[gripper]``: ``gripper_constants`` for the fourth paper's design,
``force_servo_plant`` for the first paper's Fig. 7 servo).

The daemon and the experiments bind their rigs here, so a hand controller gets the same
kinematics and drive trains from either; the catalog reads no rig file and no drive itself
(``controllers`` may not). Sits with rig_budget above the controllers and the devices.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from handbus.controllers.catalog import DeviceRoles
from handbus.controllers.catalog.paper3_force_position import FingerSetup
from handbus.controllers.catalog.paper4_pid_grasp import GripperConstants
from handbus.controllers.laws.force_servo import ForceServoPlant
from handbus.controllers.catalog.paper3_hand_layout import JOINTS, finger_wirings, hand_layout
from handbus.controllers.catalog.roles import FINGER_JOINT
from handbus.controllers.catalog.tactile_slip import TaxelLayout
from handbus.protocol.tactile_layout import COLUMNS, ROWS, TAXEL_AREA_M2, TAXEL_ROW_COL, TAXEL_XY
from handbus.rig_file import RigSpec


def taxel_layout() -> TaxelLayout:
    """The tactile arrays' taxels as the slip extractors take them."""
    return TaxelLayout(TAXEL_ROW_COL, TAXEL_XY, (ROWS, COLUMNS), TAXEL_AREA_M2)


def drive_train(drive: Any) -> tuple[float, float | None]:
    """(gear ratio: motor revolutions per shaft revolution, torque limit at the joint in N m or
    None) of a brought-up servo amp (its 0x6091 and its limits)."""
    factors = drive.factors
    try:
        gear = factors["gear_motor_revolutions"] / factors["gear_shaft_revolutions"]
    except (KeyError, ZeroDivisionError):
        raise ValueError(f"{drive.name}: no gear ratio (0x6091) read at bring-up: bring the drive up first") from None
    limit = drive.limits.torque_limit()
    return gear, None if limit is None else limit * gear


def hand_properties(spec: RigSpec, drives: Mapping[str, Any]) -> dict[str, Any]:
    """``hand_layout``, ``finger_wirings`` and ``finger_setups`` (FingerSetup by finger) for a
    rig whose file has a ``[hand]`` table, from
    its geometry and ``drives`` (name -> the brought-up servo amp of each finger joint); empty
    for a rig without a hand."""
    if spec.hand is None:
        return {}
    joints = DeviceRoles.from_rig(spec).of(FINGER_JOINT)
    missing = [j for j in joints if j not in drives]
    if missing:
        raise ValueError(f"rig '{spec.name}': no brought-up drive for finger joint(s) {', '.join(missing)}")
    reduction, torque_limit = {}, {}
    for name in joints:
        reduction[name], torque_limit[name] = drive_train(drives[name])
    layout = hand_layout(spec.hand, spec.hand.palm)
    inertia = {name: spec.hand.joint_inertia[name] for name in joints}
    limits = None if any(v is None for v in torque_limit.values()) else torque_limit
    return {"hand_layout": layout, "finger_wirings": finger_wirings(layout, inertia, reduction, limits),
            "finger_setups": {f: finger_setup(spec, f, drives) for f in spec.hand.fingers}}


def finger_setup(spec: RigSpec, finger: str, drives: Mapping[str, Any] | None = None, *,
                 pad_stiffness: float | None = None) -> FingerSetup:
    """One finger of the rig's ``[hand]`` as the force/position controller takes it
    (paper3_force_position.FingerSetup), its drive train from ``drives`` (the brought-up servo
    amps by name). Without drives, before bring-up: gear ratios 1 and no torque limit, which
    is all the loop's stability check needs (it works on the joint side). ``pad_stiffness``:
    a fingertip layer other than the file's (N/m, damping ratio kept)."""
    if spec.hand is None:
        raise ValueError(f"rig '{spec.name}' ({spec.source}) has no [hand] table: no finger to set up")
    if finger not in spec.hand.fingers:
        raise ValueError(f"rig '{spec.name}' has no finger '{finger}' (fingers: {', '.join(spec.hand.fingers)})")
    joints = [f"{finger}_{j}" for j in JOINTS]
    if drives is None:
        trains = [(1.0, math.inf)] * len(joints)
    else:
        trains = [drive_train(drives[j]) for j in joints]
    setup = FingerSetup.of_hand(spec.hand.fingers[finger], joints, [spec.hand.joint_inertia[j] for j in joints],
                                [gear for gear, _ in trains],
                                [math.inf if limit is None else limit for _, limit in trains])
    return setup if pad_stiffness is None else setup.with_pad_stiffness(pad_stiffness)


def gripper_properties(spec: RigSpec) -> dict[str, Any]:
    """``gripper_constants`` and ``force_servo_plant`` from the rig file's ``[gripper]`` (none
    without one). Fig. 7's plant stiffness is Kx over k2 (N/m), its velocity gain 1 (the
    amp's loop follows its command at DC)."""
    g = spec.gripper
    if g is None:
        return {}
    return {"gripper_constants": GripperConstants(k2=g.finger_travel, kx=g.grasp_stiffness,
                                                  motor_inertia=g.motor_inertia, motor_damping=g.motor_damping),
            "force_servo_plant": ForceServoPlant(tau=g.velocity_lag, k1=1.0, k2=g.finger_travel,
                                                 kx=g.grasp_stiffness / g.finger_travel)}


def bound_roles(spec: RigSpec, drives: Mapping[str, Any] | None = None) -> DeviceRoles:
    """The rig's device roles with the properties above (the hand's only once ``drives``, the
    brought-up servo amps by name, are given)."""
    properties: dict[str, Any] = {"taxel_layout": taxel_layout(), **gripper_properties(spec)}
    if drives is not None:
        properties.update(hand_properties(spec, drives))
    return DeviceRoles.from_rig(spec, properties=properties)
