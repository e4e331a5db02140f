"""What the controller catalog needs from a rig beyond its device roles, bound once the rig is
up: the tactile arrays' taxel layout (the device layer's) and a multi-finger hand's layout and
finger wirings (the rig file's ``[hand]`` geometry with the gear ratio and torque limit each
servo amp reported at bring-up, 0x6091 and 0x6072).

The daemon and the experiments bind their rigs here, so a hand controller gets the same
kinematics and drive trains from either; the catalog reads no rig file and no drive itself
(``controllers`` may not). Sits with rig_budget above the controllers and the devices.
"""

from __future__ import annotations

from typing import Any, Mapping

from handbus.controllers.catalog import DeviceRoles
from handbus.controllers.catalog.paper3_hand_layout import finger_wirings, hand_layout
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
    """``hand_layout`` and ``finger_wirings`` for a rig whose file has a ``[hand]`` table, from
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
    return {"hand_layout": layout, "finger_wirings": finger_wirings(layout, inertia, reduction, limits)}


def bound_roles(spec: RigSpec, drives: Mapping[str, Any] | None = None) -> DeviceRoles:
    """The rig's device roles with the properties above (the hand's only once ``drives``, the
    brought-up servo amps by name, are given)."""
    properties: dict[str, Any] = {"taxel_layout": taxel_layout()}
    if drives is not None:
        properties.update(hand_properties(spec, drives))
    return DeviceRoles.from_rig(spec, properties=properties)
