"""The third paper's hand as its finger controllers need it, from the hand's geometry (the
rig file's ``[hand]`` table, handbus.rig_hand; or the emulator's model, which the rig file's
table must match): per finger the kinematics and the contact planning frame in palm
coordinates (Fig. 6), the force share that balances the thumb, and the wiring of its servo
amps, F/T board and tactile array (`FingerWiring`, what `HandGraspController` drives).

- The contact planning frame: y along the grasp direction, the horizontal radius from the
  finger toward the palm axis where the object stands; z up; x = y cross z, the finger's
  flexion axis. The controlled components are (x, y, z, rx) (Sec. III-A).
- The servo amps' wiring is on the motor side: joint angle = position / N, joint torque =
  N x motor torque, N the gear ratio the drive reports in 0x6091.
- The fingers opposite the thumb (index and middle at +-35 deg azimuth) press with
  1/(2 cos 35 deg) of the thumb's force so that the three radial forces balance (the
  paper's "equilibrium of force").

``geometry`` is anything with ``fingers[name]`` carrying ``base_position``,
``base_rotation``, ``link_lengths`` and ``tip_p_sensor`` (rig_hand.HandSpec, or the
emulator's HandGeometry): the catalog reads no rig file and no model itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handbus.controllers.catalog.paper3_tactile_adaptive import FingerWiring
from handbus.controllers.laws.paper3_kinematics import ContactSpace, FingerKinematics

FINGERS = ("thumb", "index", "middle")
JOINTS = ("abd", "flex1", "flex2", "flex3")


@dataclass(frozen=True)
class FingerLayout:
    finger: str
    azimuth: float                    # rad, of the finger base around the palm axis
    kinematics: FingerKinematics      # in palm coordinates
    base_R_cnt: np.ndarray            # (3, 3) contact planning frame in palm coordinates
    tip_p_sensor: np.ndarray
    share: float                      # grasp force relative to the thumb's
    pad_stiffness: float              # N/m of the fingertip's layer along the pad normal


def force_shares(azimuths: dict[str, float]) -> dict[str, float]:
    """Thumb 1; each of the two opposite fingers 1/(2 |cos(azimuth - thumb azimuth - pi)|)."""
    thumb = azimuths["thumb"]
    return {f: 1.0 if f == "thumb" else 1.0 / (2.0 * abs(math.cos(a - thumb - math.pi)))
            for f, a in azimuths.items()}


def hand_layout(geometry, palm_position: np.ndarray) -> dict[str, FingerLayout]:
    """Per finger: kinematics and CNT frame in palm coordinates (world axes, origin at the
    palm body), from the rig file's [hand] (or a HandWorld.hand_geometry() taken with the arm
    at home)."""
    azimuths = {}
    for f in FINGERS:
        base = geometry.fingers[f].base_position - palm_position
        azimuths[f] = math.atan2(base[1], base[0])
    shares = force_shares(azimuths)
    out = {}
    for f in FINGERS:
        g = geometry.fingers[f]
        a = azimuths[f]
        y = np.array([-math.cos(a), -math.sin(a), 0.0])            # toward the palm axis
        z = np.array([0.0, 0.0, 1.0])
        x = np.cross(y, z)
        kin = FingerKinematics(g.link_lengths, base_rotation=g.base_rotation,
                               base_position=g.base_position - palm_position)
        out[f] = FingerLayout(f, a, kin, np.column_stack([x, y, z]), np.asarray(g.tip_p_sensor, float), shares[f],
                             float(g.pad_stiffness))
    return out


def contact_space(layout: FingerLayout, nominal_inertia) -> ContactSpace:
    return ContactSpace(layout.kinematics, nominal_inertia, base_R_cnt=layout.base_R_cnt,
                        tip_p_sensor=layout.tip_p_sensor, components=(0, 1, 2, 3))


def finger_wirings(layout: dict[str, FingerLayout], nominal_inertia: dict[str, float],
                   reduction: dict[str, float], torque_limit: dict[str, float] | None = None) -> list[FingerWiring]:
    """The controller's view of each finger, thumb first. Device names are the rig file's:
    servo = joint name (<finger>_<joint>), ft_<finger>, tactile_<finger>. ``nominal_inertia``,
    ``reduction`` and ``torque_limit`` (joint side) by joint name."""
    out = []
    for f in FINGERS:
        joints = tuple(f"{f}_{j}" for j in JOINTS)
        inertia = tuple(float(nominal_inertia[j]) for j in joints)
        limits = None if torque_limit is None else tuple(float(torque_limit[j]) for j in joints)
        out.append(FingerWiring(
            name=f, joints=joints, ft=f"ft_{f}", tactile=f"tactile_{f}",
            space=contact_space(layout[f], inertia), nominal_inertia=inertia,
            reduction=tuple(float(reduction[j]) for j in joints), share=layout[f].share,
            grasp_component=1, sensor_sign=-1.0, torque_limit=limits))
    return out
