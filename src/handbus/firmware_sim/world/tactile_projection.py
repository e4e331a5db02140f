"""Turn the MuJoCo contacts of one tactile pad into an 86-taxel pressure image.

MuJoCo represents a flat contact by a few points (a box face on a box face gives the four
corners of the overlap polygon, a cylinder on a face gives the two ends of a line), each
with a normal force. A real pad under such a contact sees pressure spread over the whole
contact patch, so the points are not splatted where they are: the patch is taken to be the
convex hull of the contact points (a point or a segment for one or two points), widened by
``patch_radius``, and a pressure that varies linearly over the taxels inside it (the
pressure of a flat rigid body on an elastic layer) is fitted to the two things the physics
gives exactly: the total normal force and its centre of pressure.

Guarantees (tested): ``sum(p) * TAXEL_AREA_M2 == total normal force`` to rounding, and the
taxel centre of pressure equals the contact centre of pressure whenever a non-negative
linear pressure over the patch can produce it; taxels the fit would make negative are
dropped and the fit repeated, so a centre of pressure near the rim of the patch (one
contact point carrying most of the force) concentrates the pressure there.
"""

from __future__ import annotations

import numpy as np

from handbus.protocol.tactile_layout import COLUMNS, PITCH_M, ROWS, TAXEL_AREA_M2, TAXEL_ROW_COL, TAXEL_XY

__all__ = ["pressure_from_contacts", "pressure_from_dome", "centre_of_pressure"]

#: Default widening of the contact patch (0.75 pitch): a point contact midway between four
#: taxel centres (2.1 mm from each) still reaches all four.
DEFAULT_PATCH_RADIUS_M = 0.75 * PITCH_M
#: Smallest loaded disc under a domed pad (pressure_from_dome): 1.5 pitch.
MIN_DOME_PATCH_RADIUS_M = 1.5 * PITCH_M


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Andrew's monotone chain; returns hull vertices counter-clockwise, no repeats."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) <= 2:
        return pts
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    pts = pts[order]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1])


def _distance_to_segments(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each query point (n,2) to the nearest of the segments a[k]-b[k]."""
    d = np.full(len(q), np.inf)
    for pa, pb in zip(a, b):
        ab = pb - pa
        L2 = float(ab @ ab)
        if L2 <= 0.0:
            dist = np.linalg.norm(q - pa, axis=1)
        else:
            t = np.clip(((q - pa) @ ab) / L2, 0.0, 1.0)
            dist = np.linalg.norm(q - (pa + t[:, None] * ab), axis=1)
        d = np.minimum(d, dist)
    return d


def _patch_mask(xy: np.ndarray, radius: float, taxels: np.ndarray) -> np.ndarray:
    hull = _convex_hull(xy)
    if len(hull) >= 3:
        a, b = hull, np.roll(hull, -1, axis=0)
        edge = b - a
        rel = taxels[:, None, :] - a[None, :, :]
        crossz = edge[None, :, 0] * rel[:, :, 1] - edge[None, :, 1] * rel[:, :, 0]
        inside = np.all(crossz >= -1e-15, axis=1)
        return inside | (_distance_to_segments(taxels, a, b) <= radius + 1e-12)
    if len(hull) == 2:
        return _distance_to_segments(taxels, hull[:1], hull[1:]) <= radius + 1e-12
    return np.linalg.norm(taxels - hull[0], axis=1) <= radius + 1e-12


def pressure_from_contacts(
    xy: np.ndarray,
    normal_force: np.ndarray,
    *,
    patch_radius: float = DEFAULT_PATCH_RADIUS_M,
    taxel_xy: np.ndarray = TAXEL_XY,
    taxel_area: float = TAXEL_AREA_M2,
) -> np.ndarray:
    """Pressure (Pa) at each taxel from contact points in the pad frame.

    ``xy``: (n, 2) contact positions in the pad frame (m); ``normal_force``: (n,) normal
    force of each contact (N, compressive positive; non-positive entries are ignored).
    Returns an array of ``len(taxel_xy)`` (86) pressures.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    fn = np.asarray(normal_force, dtype=float).reshape(-1)
    out = np.zeros(len(taxel_xy))
    keep = fn > 0.0
    xy, fn = xy[keep], fn[keep]
    total = float(fn.sum())
    if total <= 0.0:
        return out
    cop = (fn @ xy) / total

    hull = _convex_hull(xy)
    if len(hull) <= 2 and taxel_xy is TAXEL_XY:
        return _splat_segment(hull, xy, fn, cop, total, taxel_area)
    mask = _patch_mask(xy, patch_radius, taxel_xy)
    if not mask.any():
        # contact entirely off the sensing area (corner of the pad): nearest taxel takes it
        mask[int(np.argmin(np.linalg.norm(taxel_xy - cop, axis=1)))] = True
    idx = np.flatnonzero(mask)
    w = _linear_fit(taxel_xy[idx], cop)
    for _ in range(8):  # drop taxels the fit wants negative and fit again (active set)
        if np.all(w >= 0.0) or len(idx) <= 1:
            break
        keep = w > 0.0
        if not keep.any():
            break
        idx = idx[keep]
        w = _linear_fit(taxel_xy[idx], cop)
    if np.any(w < 0.0):
        w = np.clip(w, 0.0, None)
        w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
    out[idx] = total * w / taxel_area
    return out


def _splat_segment(hull: np.ndarray, xy: np.ndarray, fn: np.ndarray, cop: np.ndarray, total: float,
                   taxel_area: float) -> np.ndarray:
    """Point or line contact: a linear load along the segment (matching the force and its
    centre), sampled at a quarter pitch and splatted bilinearly onto the taxel grid, which
    keeps the force and its first moment (so the centre of pressure) exactly, except at the
    four removed corner taxels and beyond the outermost taxel centres."""
    if len(hull) == 1:
        samples, weights = hull.copy(), np.ones(1)
    else:
        a, b = hull
        L = float(np.linalg.norm(b - a))
        k = max(2, int(np.ceil(L / (0.25 * PITCH_M))) + 1)
        s = np.linspace(0.0, 1.0, k)
        samples = a + s[:, None] * (b - a)
        sc = float(np.clip((cop - a) @ (b - a) / (L * L), 0.0, 1.0))
        weights = _linear_fit(s[:, None], np.array([sc]))
        for _ in range(8):
            if np.all(weights >= 0.0):
                break
            keep = weights > 0.0
            samples, s = samples[keep], s[keep]
            weights = _linear_fit(s[:, None], np.array([sc]))
        weights = np.clip(weights, 0.0, None)
        weights /= weights.sum()
    return total * _bilinear_splat(samples, weights) / taxel_area


_GRID_INDEX = {(int(r), int(c)): i for i, (r, c) in enumerate(TAXEL_ROW_COL)}


def _bilinear_splat(samples: np.ndarray, weights: np.ndarray) -> np.ndarray:
    out = np.zeros(len(TAXEL_XY))
    col = np.clip((samples[:, 0] / PITCH_M) + (COLUMNS - 1) / 2.0, 0.0, COLUMNS - 1)
    row = np.clip((ROWS - 1) / 2.0 - samples[:, 1] / PITCH_M, 0.0, ROWS - 1)
    for c, r, w in zip(col, row, weights):
        c0, r0 = min(int(c), COLUMNS - 2), min(int(r), ROWS - 2)
        u, v = c - c0, r - r0
        corners = (((r0, c0), (1 - u) * (1 - v)), ((r0, c0 + 1), u * (1 - v)),
                   ((r0 + 1, c0), (1 - u) * v), ((r0 + 1, c0 + 1), u * v))
        present = [(_GRID_INDEX[rc], f) for rc, f in corners if rc in _GRID_INDEX and f > 0.0]
        norm = sum(f for _, f in present)
        if norm <= 0.0:  # sample at a removed corner taxel: nearest taxel takes it
            d2 = ((TAXEL_XY - samples[0]) ** 2).sum(axis=1)
            out[int(np.argmin(d2))] += w
            continue
        for i, f in present:
            out[i] += w * f / norm
    return out


def _linear_fit(pts: np.ndarray, cop: np.ndarray) -> np.ndarray:
    """Weights (sum 1) linear in position over ``pts`` whose first moment is ``cop``
    (least-norm when the points are collinear)."""
    n = len(pts)
    w = np.full(n, 1.0 / n)
    if n >= 2:
        mean = pts.mean(axis=0)
        centred = pts - mean
        grad = np.linalg.pinv(centred.T @ centred, rcond=1e-9) @ (cop - mean)
        w = w + centred @ grad
    return w


def centre_of_pressure(pressure: np.ndarray, taxel_xy: np.ndarray = TAXEL_XY) -> np.ndarray:
    """Pressure-weighted mean taxel position (pad frame, m); NaN for an empty image."""
    p = np.asarray(pressure, dtype=float)
    s = float(p.sum())
    if s <= 0.0:
        return np.array([np.nan, np.nan])
    return (p @ taxel_xy) / s



def pressure_from_dome(
    centre: np.ndarray,
    total_force: float,
    *,
    dome_radius: float,
    compression: float,
    taxel_xy: np.ndarray = TAXEL_XY,
    taxel_area: float = TAXEL_AREA_M2,
) -> np.ndarray:
    """Pressure (Pa) at each taxel under a domed pad pressed onto an object at one point.

    The pad's elastic layer as a Winkler foundation: a dome of radius ``dome_radius`` (m)
    pressed ``compression`` (m) into it loads the disc of radius a = sqrt(2 R d) with the
    paraboloid p(r) ~ d - r^2 / (2 R) around ``centre`` (pad frame, m: the contact point,
    moved by the layer's shear). The image is scaled so that ``sum(p) * taxel_area ==
    total_force``. The disc is at least 1.5 pitch in radius (a light touch still reaches
    the taxels around it: the layer spreads the load), so the image and its centre of
    pressure move continuously with ``centre`` and with the force.
    """
    out = np.zeros(len(taxel_xy))
    force = float(total_force)
    if not force > 0.0:
        return out
    if not (dome_radius > 0.0 and compression > 0.0):
        raise ValueError(f"dome_radius and compression must be > 0 m, got {dome_radius!r}, {compression!r}")
    c = np.asarray(centre, dtype=float).reshape(2)
    r2 = ((np.asarray(taxel_xy) - c) ** 2).sum(axis=1)
    depth = max(compression, MIN_DOME_PATCH_RADIUS_M ** 2 / (2.0 * dome_radius)) - r2 / (2.0 * dome_radius)
    w = np.clip(depth, 0.0, None)
    if w.sum() <= 0.0:  # contact off the sensing area: the nearest taxel takes it
        w[int(np.argmin(r2))] = 1.0
    out[:] = force * w / (w.sum() * taxel_area)
    return out
