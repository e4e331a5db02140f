"""A rig file's ``[gripper]`` table: the two-finger gripper's drive train, the property of the
rig its force controllers need (the first paper's Fig. 7 plant, the fourth paper's eq. 1
transformer), read from the rig file like ``[hand]`` so a controller gets it from the rig it
runs on and never from the emulator's model or an experiment module.

    [gripper]
    finger_travel = 2.0e-4     # k2: m of finger travel per motor radian
    grasp_stiffness = 80.0     # Kx: N of grasp force per motor radian after contact
    motor_inertia = 1.0e-5     # J_m: kg m^2, motor side
    motor_damping = 1.192e-3   # B_m: N m s/rad, motor side
    velocity_lag = 0.0100003356   # tau: s, the amp's velocity loop as a first-order lag (eq. 7)

tests/sim check the packaged rigs' tables against their models.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from handbus.errors import ConfigError
from handbus.rig_schema import check_keys

GRIPPER_KEYS = frozenset({"finger_travel", "grasp_stiffness", "motor_inertia", "motor_damping", "velocity_lag"})
_UNITS = {"finger_travel": "m/rad", "grasp_stiffness": "N/rad", "motor_inertia": "kg m^2",
          "motor_damping": "N m s/rad", "velocity_lag": "s"}


@dataclass(frozen=True)
class GripperSpec:
    finger_travel: float       # k2, m/rad
    grasp_stiffness: float     # Kx, N/rad
    motor_inertia: float       # J_m, kg m^2
    motor_damping: float       # B_m, N m s/rad
    velocity_lag: float        # tau, s


def parse_gripper(raw: Any, source: Path) -> GripperSpec | None:
    """The ``[gripper]`` table of rig file ``source`` (None when there is none), every value
    given and positive."""
    # (the optional-table preamble of rig_hand.parse_hand: each table checks its own keys)
    if raw is None:
        return None
    where = str(source)
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: [gripper] must be a table")
    check_keys(raw, where, "gripper", GRIPPER_KEYS)
    values = {}
    for key in sorted(GRIPPER_KEYS):
        value = raw.get(key)
        if value is None:
            raise ConfigError(f"{where}: [gripper] needs {key} ({_UNITS[key]})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"{where}: [gripper] {key} must be a positive number ({_UNITS[key]}), not {value!r}")
        values[key] = float(value)
    return GripperSpec(**values)
