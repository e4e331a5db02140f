"""tactile-adaptive-grasp: the three-finger hand's pre-grasp posture.

The hand's geometry is the rig file's (``[hand]``, handbus.rig_hand); its layout for the
controller (contact frames, force shares, the wiring) is the catalog's
(handbus.controllers.catalog.paper3_hand_layout). This module adds what only the experiment
needs: the pre-grasp posture, the pad vertical (flexions summing to zero), its face ``gap``
outside the object's surface, reached by a fixed flexion synergy solved by bisection. With
the fingers' force shares, the pads' normal forces sum to (1 + 1/cos 35 deg) F_thumb.
"""

from __future__ import annotations

import math

import numpy as np

# The hand's layout (kinematics, contact frames, force shares, wiring) is the catalog's: the
# daemon builds it too. Re-exported here for the experiment's modules.
from handbus.controllers.catalog.paper3_hand_layout import (FINGERS, JOINTS, FingerLayout, contact_space,  # noqa: F401
                                                          finger_wirings, force_shares, hand_layout)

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


