"""The three-finger hand's tactile images (hand_world.py): a domed pad's patch through the
viscoelastic layer, a flat pad's Winkler layer under the object's surface, both shifted by
the layer's shear (pad_layer.py).

HandWorld takes these methods from ``_HandPads``, ahead of World's own tactile image
(world_sensing.py); they use the state World and HandWorld keep.
"""

from __future__ import annotations

import mujoco
import numpy as np

from handbus.protocol.tactile_layout import TAXEL_AREA_M2, TAXEL_XY

from .pad_layer import PAD_LAYER_THICKNESS_M, tilt_pressure
from .tactile_projection import pressure_from_contacts, pressure_from_dome

#: Where the taxel rays onto the object start, behind the pad face (m): deeper than any
#: penetration of the stiff contact, so an object pressing into the face is still ahead.
PAD_RAY_START_M = 0.005


class _HandPads:
    """HandWorld's tactile images (see the module docstring)."""

    # ------------------------------------------------------------------ the tactile pads
    def _pad_layer_normal_stiffness(self, s: str) -> float:
        """The fingertip's viscoelastic layer along the normal: the ``<finger>_tip`` slide."""
        return self._geometry.fingers[s].pad_stiffness

    def tactile_pressure(self, pad: str) -> np.ndarray:
        """Pressure (Pa) at the 86 taxels of a fingertip pad (TAXEL_XY order).

        The domed pad touches the object at one point (MuJoCo's contact, the normal force
        exactly MuJoCo's); the viscoelastic layer spreads it over the patch the dome presses
        into it (``pressure_from_dome``: compression = force / the layer's stiffness, the
        ``<finger>_tip`` slide's 2000 N/m), and the layer's shear carries that patch along
        the friction force: the third paper's slip mechanism (Sec. IV-A: the viscoelastic
        media shear, the centre of pressure moves before the object slips). Shear
        displacement = the friction bristle's elastic force (friction.py; its damping is the
        object's stick dynamics) / the layer's shear stiffness
        (LAYER_SHEAR_TO_NORMAL_STIFFNESS x the slide's: 5 mm/N; the bristle is stiffer: it
        is the object's stick, the layer is what the taxels under it see) times the
        Mindlin-Cattaneo partial-slip factor (:func:`partial_slip_factor`: the rim of the
        contact slips first, so the compliance grows as the load nears mu N).
        While the object slides (gross slip), the layer's surface sticks to it and is
        dragged along until its shear holds mu N, then lets go and sticks again: the
        stick-slip of an elastomer, which moves the patch by up to mu N / shear stiffness
        as the object slides.
        (That state is sampled when an image is taken; it restarts whenever the pad loses
        contact or the slip reference is marked.)
        A flat (box) pad's image is its layer's pressure under the object's surface, tipped
        by the same shear force carried through the layer's thickness
        (:meth:`_flat_layer_pressure`); where the object is under no taxel (the wall), the
        reference rig's projection of the contact points."""
        s = self._pad_key(pad)
        g = self._pad_geom[s]
        xy, fn, _ = self.pad_contacts(pad)
        keep = fn > 0.0
        xy, fn = xy[keep], fn[keep]
        total = float(fn.sum()) if len(fn) else 0.0
        if total <= 0.0:
            self.__dict__.get("_layer_drag_state", {}).pop(s, None)     # nothing to drag
            return np.zeros(len(TAXEL_XY))
        shear = self._layer_shear(s)
        if int(self.model.geom_type[g]) != mujoco.mjtGeom.mjGEOM_SPHERE:
            return self._flat_layer_pressure(s, xy, fn, total, shear)
        centre = (fn @ xy) / total + shear
        compression = total / self._geometry.fingers[s].pad_stiffness
        return pressure_from_dome(centre, total, dome_radius=float(self.model.geom_size[g, 0]),
                                  compression=compression)

    def _flat_layer_pressure(self, s: str, xy: np.ndarray, fn: np.ndarray, total: float,
                             shear: np.ndarray) -> np.ndarray:
        """A flat pad's image: the pressure the pad's elastic layer passes to the taxels.

        Why not MuJoCo's contact points: MuJoCo touches the flat pad at the corners of the
        contact (the two ends of the cylinder's line, the corners of the cube's face) and
        splits the force between them by micro-radians of tilt of a nearly rigid contact;
        the split, and with it the centre of pressure, jumps from image to image by
        millimetres with nothing slipping (measured on a held cylinder: COP steps of
        0.3-1.5 mm per image, the slip extractor reading e_S of 10-90 mm where Table II's
        threshold is 0.075). The real pad is a soft layer on a rigid carrier, so:

        1. Winkler layer: each taxel's layer element is compressed by how far the object's
           surface reaches past its undeformed position (the gap from the taxel along the
           pad normal to the object, cast as a ray onto the object's geom), and presses with
           ``k_a`` times that compression, ``k_a`` the layer's per-area stiffness (the
           ``<finger>_tip`` slide's stiffness over the 86 taxels: the whole face pressed
           flat compresses as the slide does). The object's indentation is the one at which
           the taxels carry MuJoCo's normal force exactly. The image follows the object's
           pose relative to the pad continuously (tilt, roll, position).
        2. Layer statics: the friction force the object puts on the layer's face, carried
           by the layer of thickness ``PAD_LAYER_THICKNESS_M`` down to the taxels, tips the
           pressure toward it: the taxels' centre of pressure moves by thickness x
           tangential force / normal force (the moment balance of the layer). The force is
           the layer's shear (``shear`` m x its shear stiffness): the bristle's elastic
           force with the partial-slip factor while it sticks, and the stick-slip drag while
           it slides (see :meth:`tactile_pressure`).
        """
        m, d = self.model, self.data
        with self._lock:
            self._sync()
            i = self._pad_site[s]
            origin = d.site_xpos[i].copy()
            R = d.site_xmat[i].reshape(3, 3).copy()
            og = self._object_geom
            gpos, gmat = d.geom_xpos[og].copy(), d.geom_xmat[og].copy()
            gsize, gtype = m.geom_size[og].copy(), int(m.geom_type[og])
        normal = R[:, 2]
        start = origin[None, :] + TAXEL_XY @ R[:, :2].T - PAD_RAY_START_M * normal[None, :]
        gaps = np.full(len(TAXEL_XY), np.inf)
        for k, point in enumerate(start):
            hit = mujoco.mju_rayGeom(gpos, gmat, gsize, point, normal, gtype)
            if hit >= 0.0:
                gaps[k] = hit - PAD_RAY_START_M
        finite = np.isfinite(gaps)
        if not finite.any():                          # the object's surface under no taxel
            return pressure_from_contacts(xy, fn)
        stiffness = self._geometry.fingers[s].pad_stiffness / len(TAXEL_XY)     # N/m per taxel
        depth = winkler_indentation(gaps[finite], total / stiffness)
        compression = np.zeros(len(TAXEL_XY))
        compression[finite] = np.clip(depth - gaps[finite], 0.0, None)
        pressure = compression * (total / compression.sum()) / TAXEL_AREA_M2
        layer_force = shear * self._pad_layer_shear_stiffness(s)
        return tilt_pressure(pressure, PAD_LAYER_THICKNESS_M * layer_force / total)


def winkler_indentation(gaps: np.ndarray, volume: float) -> float:
    """How far (m) a rigid surface sinks into a layer of equal springs whose gaps to it are
    ``gaps`` (m, one per spring) so that the springs' compressions sum to ``volume`` (m;
    force over the per-spring stiffness): the level d with sum(max(0, d - gap)) == volume."""
    h = np.sort(np.asarray(gaps, dtype=float))
    if not volume > 0.0:
        return float(h[0])
    cumulative = np.cumsum(h)
    for j in range(1, len(h) + 1):
        level = (volume + cumulative[j - 1]) / j
        if j == len(h) or level <= h[j]:
            return float(level)
    return float(h[-1])
