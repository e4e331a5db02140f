"""tactile-adaptive-grasp: the three-finger hand's layout as the controller needs it.

The hand's geometry (finger bases on a 50 mm circle, FingerKinematics fingers of 65/55/42
mm, the F/T origin 4 mm behind the pad face) is the model's (`HandWorld.hand_geometry`, the
stand-in for the hand's drawings); from it this module builds, per finger:

- the contact planning frame (Fig. 6) in palm coordinates: y along the grasp direction, the
  horizontal radius from the finger toward the palm axis where the object stands; z up;
  x = y cross z, which is the finger's flexion axis. The controlled components are
  (x, y, z, rx): lateral and vertical position and the pad's tilt about the flexion axis in
  position mode, y in force-constrained position mode (Sec. III-A);
- the pre-grasp posture: the pad vertical (flexions summing to zero), its face ``gap``
  outside the object's surface, reached by a fixed flexion synergy solved by bisection;
- the wiring of the servo amps (motor side: joint angle = position / N, joint torque =
  N x motor torque, N the gear ratio the drive reports in 0x6091), F/T board and tactile array.

The fingers opposite the thumb (index and middle at +-35 deg azimuth) press with
1/(2 cos 35 deg) of the thumb's force so that the three radial forces balance (the paper's
"equilibrium of force"); the pads' normal forces then sum to (1 + 1/cos 35 deg) F_thumb.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handbus.controllers.laws.paper3_kinematics import ContactSpace, FingerKinematics
from handbus.experiments.tactile_adaptive_control import FingerWiring

FINGERS = ("thumb", "index", "middle")
JOINTS = ("abd", "flex1", "flex2", "flex3")
#: Share of flexion 1's angle that flexion 2 takes in the pre-grasp synergy (flexion 3 takes
#: the rest back so the pad stays vertical). Flexion 2 must stay clear of 0: there the
#: proximal and middle phalanges are aligned and eqs. 5-7 lose the fingertip's motion along
#: them (0.19 grasp axis, 0.98 vertical). The force loop's F_ref then settles in that
#: near-null space: with -0.2 (flexion 2 at -0.04 rad, weakest lever 1.0 mm) the thumb
#: delivered 80 % of F_CNTy^cmd and its tilt loop hunted at ~1 Hz. At 2.0, flexion 2 sits at
#: 0.2 rad, the weakest lever is 4.9 mm, and the force follows its command. Wall-push starts
#: at 0.5 rad for the same reason.
FLEX2_SHARE = 2.0
#: `pregrasp_posture` refuses a posture whose weakest lever (ContactSpace.weakest_lever) is
#: below this (m).
MIN_LEVER_M = 0.004


@dataclass(frozen=True)
class FingerLayout:
    finger: str
    azimuth: float                    # rad, of the finger base around the palm axis
    kinematics: FingerKinematics      # in palm coordinates
    base_R_cnt: np.ndarray            # (3, 3) contact planning frame in palm coordinates
    tip_p_sensor: np.ndarray
    share: float                      # grasp force relative to the thumb's


def force_shares(azimuths: dict[str, float]) -> dict[str, float]:
    """Thumb 1; each of the two opposite fingers 1/(2 |cos(azimuth - thumb azimuth - pi)|)."""
    thumb = azimuths["thumb"]
    return {f: 1.0 if f == "thumb" else 1.0 / (2.0 * abs(math.cos(a - thumb - math.pi)))
            for f, a in azimuths.items()}


def hand_layout(geometry, palm_position: np.ndarray) -> dict[str, FingerLayout]:
    """Per finger: kinematics and CNT frame in palm coordinates (world axes, origin at the
    palm body), from a HandWorld.hand_geometry() taken with the arm at home."""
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
        out[f] = FingerLayout(f, a, kin, np.column_stack([x, y, z]), np.asarray(g.tip_p_sensor, float), shares[f])
    return out


def synergy(theta: float) -> np.ndarray:
    """The pre-grasp posture family: abduction 0, pad vertical."""
    q2 = FLEX2_SHARE * theta
    return np.array([0.0, theta, q2, -(theta + q2)])


def radial_distance(layout: FingerLayout, q: np.ndarray) -> float:
    """Distance (m) of the pad face centre from the palm axis, along the finger's own
    azimuth (negative once past the axis)."""
    p, _ = layout.kinematics.forward(q)
    return float(p[0] * math.cos(layout.azimuth) + p[1] * math.sin(layout.azimuth))


def pregrasp_posture(layout: FingerLayout, radius: float) -> np.ndarray:
    """The synergy posture whose pad face is ``radius`` (m) from the palm axis."""
    lo, hi = 0.0, 0.8
    if not radial_distance(layout, synergy(hi)) < radius < radial_distance(layout, synergy(lo)):
        raise ValueError(f"{layout.finger}: a pad {1e3 * radius:.1f} mm from the palm axis is out of "
                         f"the fingers' reach ({1e3 * radial_distance(layout, synergy(hi)):.1f}.."
                         f"{1e3 * radial_distance(layout, synergy(lo)):.1f} mm)")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if radial_distance(layout, synergy(mid)) > radius:
            lo = mid
        else:
            hi = mid
    q = synergy(0.5 * (lo + hi))
    lever = contact_space(layout, np.ones(len(q))).weakest_lever(q)     # J_n does not enter it
    if lever < MIN_LEVER_M:
        raise ValueError(f"{layout.finger}: the pre-grasp posture for a pad {1e3 * radius:.1f} mm from the palm "
                         f"axis, flexion 2 at {q[2]:.3f} rad, is near-singular (weakest lever "
                         f"{1e3 * lever:.1f} mm < {1e3 * MIN_LEVER_M:g} mm): bend flexion 2 further "
                         f"(FLEX2_SHARE {FLEX2_SHARE:g})")
    return q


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
