"""A rig file's ``[hand]`` table: a multi-finger hand's geometry, the property of the rig
its finger controllers need (the third paper's eqs. 5-7 kinematics, its contact frames),
read from the rig file like the bus and the nodes, so a controller gets it from the rig it
runs on and never from the emulator's model or an experiment module.

    [hand]
    palm = [0.0, 0.0, 0.21]            # m: the palm frame's origin in the base frame, arm at home

    [hand.fingers.thumb]
    base_position = [-0.05, 0.0, 0.2]  # m: the finger's base joint (abduction x flexion 1)
    base_rotation = [[0, 0, -1], [0, -1, 0], [-1, 0, 0]]   # rows; columns are the base's axes
    link_lengths = [0.065, 0.055, 0.042]                     # m: proximal, middle, distal (to the pad)
    tip_p_sensor = [0.0, 0.0, 0.004]                         # m: F/T origin in the fingertip frame
    pad_stiffness = 2000.0                                   # N/m along the pad normal
    pad_damping = 5.0                                        # N s/m along the pad normal

    [hand.joint_inertia]               # kg m^2, joint side, at the home pose (eq. 5's nominal M)
    thumb_abd = 0.0024646

The attribute names are those of the emulator's ``FingerGeometry`` so one layout builder
(controllers/catalog/paper3_hand_layout.py) serves both; tests/sim check the packaged
three-finger rig's table against its model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handbus.errors import ConfigError
from handbus.rig_schema import check_keys

HAND_KEYS = frozenset({"palm", "fingers", "joint_inertia"})
FINGER_KEYS = frozenset({"base_position", "base_rotation", "link_lengths", "tip_p_sensor", "pad_stiffness",
                         "pad_damping"})


@dataclass(frozen=True)
class HandFinger:
    finger: str
    base_position: np.ndarray          # (3,) m
    base_rotation: np.ndarray          # (3, 3), finger base axes as columns
    link_lengths: tuple[float, float, float]
    tip_p_sensor: np.ndarray           # (3,) m
    pad_stiffness: float               # N/m
    pad_damping: float                 # N s/m


@dataclass(frozen=True)
class HandSpec:
    palm: np.ndarray                       # (3,) m
    fingers: dict[str, HandFinger]
    joint_inertia: dict[str, float]        # joint (servo node) name -> kg m^2


def _array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        out = None
    if out is None or out.shape != shape or not np.all(np.isfinite(out)):
        raise ConfigError(f"{where}: give {'a 3x3 matrix as 3 rows of 3 numbers' if len(shape) == 2 else f'{shape[0]} numbers'}"
                          f", not {value!r}")
    return out


def _finger(name: str, raw: Any, where: str) -> HandFinger:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: [hand.fingers.{name}] must be a table")
    check_keys(raw, where, f"hand.fingers.{name}", FINGER_KEYS)
    missing = sorted(FINGER_KEYS - raw.keys())
    if missing:
        raise ConfigError(f"{where}: [hand.fingers.{name}] needs {', '.join(missing)}")
    at = f"{where}: [hand.fingers.{name}]"
    rotation = _array(raw["base_rotation"], (3, 3), f"{at} base_rotation")
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) <= 0:
        raise ConfigError(f"{at} base_rotation is not a rotation (orthonormal, determinant +1): {raw['base_rotation']!r}")
    links = _array(raw["link_lengths"], (3,), f"{at} link_lengths")
    if np.any(links <= 0):
        raise ConfigError(f"{at} link_lengths must be positive (m), not {raw['link_lengths']!r}")
    pad = {}
    for key, unit in (("pad_stiffness", "N/m"), ("pad_damping", "N s/m")):
        value = raw[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"{at} {key} must be a positive number ({unit}), not {value!r}")
        pad[key] = float(value)
    return HandFinger(name, _array(raw["base_position"], (3,), f"{at} base_position"), rotation,
                      tuple(float(x) for x in links), _array(raw["tip_p_sensor"], (3,), f"{at} tip_p_sensor"),
                      pad["pad_stiffness"], pad["pad_damping"])


def parse_hand(raw: Any, source: Path, servo_names: set[str]) -> HandSpec | None:
    """The ``[hand]`` table of rig file ``source`` (None when there is none), checked: every
    finger complete, and an inertia for each of its joints (``<finger>_abd``, ``_flex1``..
    ``_flex3``), each a servo node of the rig."""
    if raw is None:
        return None
    where = str(source)
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: [hand] must be a table")
    check_keys(raw, where, "hand", HAND_KEYS)
    fingers_raw = raw.get("fingers")
    if not isinstance(fingers_raw, dict) or "thumb" not in fingers_raw:
        raise ConfigError(f"{where}: [hand] needs [hand.fingers.<name>] tables, a thumb among them "
                          f"(the grasp force is the thumb's; the others balance it)")
    fingers = {name: _finger(name, value, where) for name, value in fingers_raw.items()}
    inertia_raw = raw.get("joint_inertia")
    if not isinstance(inertia_raw, dict):
        raise ConfigError(f"{where}: [hand] needs a [hand.joint_inertia] table (kg m^2 per joint)")
    inertia: dict[str, float] = {}
    for joint, value in inertia_raw.items():
        if joint not in servo_names:
            raise ConfigError(f"{where}: [hand.joint_inertia] {joint}: the rig has no servo_amp node of that name")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"{where}: [hand.joint_inertia] {joint} must be a positive number (kg m^2), not {value!r}")
        inertia[joint] = float(value)
    for name in fingers:
        for joint in (f"{name}_{j}" for j in ("abd", "flex1", "flex2", "flex3")):
            if joint not in inertia:
                raise ConfigError(f"{where}: [hand.joint_inertia] has no {joint} (finger {name}'s joints are "
                                  f"{name}_abd, {name}_flex1, {name}_flex2, {name}_flex3)")
    return HandSpec(_array(raw.get("palm"), (3,), f"{where}: [hand] palm"), fingers, inertia)
