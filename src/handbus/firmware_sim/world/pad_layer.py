"""The elastic layer of a tactile pad, between the object and the taxels (both worlds' pads).

The third paper's slip extractor (eq. 13) sees slip because its pad's viscoelastic media
shear under the tangential load: the pressure the layer passes to the taxels moves before
the object slides, and keeps moving (the elastomer's stick-slip) while it slides. A rigid
pad has neither: a flat face that covers the pad images the same uniform pressure however
the object moves (measured on the reference rig: e_S stayed 0 over a 30 mm slide). The
worlds image their pads through this layer (World.tactile_pressure,
HandWorld.tactile_pressure); it is imaging only: the physics' pad contact and its friction
(friction.py's bristle) are unchanged.
"""

from __future__ import annotations

import numpy as np

from handbus.protocol.tactile_layout import TAXEL_XY

__all__ = ["LAYER_SHEAR_TO_NORMAL_STIFFNESS", "SLIDING_LOAD", "PAD_LAYER_THICKNESS_M",
           "partial_slip_factor", "tilt_pressure"]

#: Shear over normal stiffness of the fingertip's viscoelastic layer: a thin bonded layer of
#: a nearly incompressible elastomer is confined in compression and free in shear, so it is
#: several times softer in shear (shape factor; 1/10 assumed: 5 mm/N against the slide's
#: 0.5 mm/N along the normal).
LAYER_SHEAR_TO_NORMAL_STIFFNESS = 0.1
#: A pad whose friction is at this share of mu N is sliding (the bristle model clips at 1).
SLIDING_LOAD = 0.999
#: Thickness of a flat pad's elastic layer over the taxels (m): the friction on its face
#: tips the taxels' pressure by thickness x tangential / normal force. Assumed: the 4 mm of
#: fingertip between the pad face and the F/T origin (pad and carrier, Fig. 8b's
#: viscoelastic media); 2 mm made the slip of a 352 g cylinder at lift-off too faint for
#: eqs. 16-17 to catch it within 5 mm.
PAD_LAYER_THICKNESS_M = 0.004


def partial_slip_factor(load: float) -> float:
    """Tangential compliance of a Hertzian contact relative to its initial one at ``load`` =
    tangential force / (mu x normal force) (Mindlin-Cattaneo: the displacement is
    3 mu N / (16 G a) (1 - (1 - load)^(2/3)), the initial stiffness 8 G a): 1 at no load,
    rising to 1.5 at the onset of gross slip (load >= 1)."""
    x = min(max(float(load), 0.0), 1.0)
    if x < 1e-6:
        return 1.0
    return 1.5 * (1.0 - (1.0 - x) ** (2.0 / 3.0)) / x


def tilt_pressure(pressure: np.ndarray, shift: np.ndarray, taxel_xy: np.ndarray = TAXEL_XY) -> np.ndarray:
    """The image tipped so that its centre of pressure moves by ``shift`` (m, pad frame)
    with its total unchanged: each loaded taxel scaled by 1 + g.(x - cop), g from the
    image's second moments; as far as the loaded taxels allow (none goes negative)."""
    p = np.asarray(pressure, dtype=float)
    total = float(p.sum())
    if total <= 0.0 or not np.any(shift):
        return p
    cop = (p @ taxel_xy) / total
    offset = taxel_xy - cop
    spread = (offset * p[:, None]).T @ offset / total
    gradient = np.linalg.pinv(spread, rcond=1e-9) @ np.asarray(shift, dtype=float)
    slope = offset @ gradient
    reach = 1.0
    falling = (slope < 0.0) & (p > 0.0)
    if np.any(falling):
        reach = min(1.0, float(np.min(0.999 / -slope[falling])))
    return p * (1.0 + reach * slope)
