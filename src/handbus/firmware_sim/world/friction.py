"""Coulomb friction between the fingertip pads and the grasped object (elasto-plastic bristle).

Why not MuJoCo's own contact friction: MuJoCo's convex soft-contact model can only let a
contact slide by also moving it along its normal (MuJoCo computation chapter: "the only way
to initiate slip is to generate some motion in the normal direction"). Between the stiff
fingers of this rig (80 N per motor radian, a motor whose damping reflects to 3e4 N s/m at
the finger) and the object, that normal motion emptied the contact's sub-micrometre
penetration within a few steps of sliding: the pad lost contact, the finger spring snapped
it back, and the grasp force chattered between 0 and twice its value at the physics rate
(measured: std 100 % of the mean, 40 % of the steps without contact, the object sliding at
0.4 instead of 1.0 m/s^2). Tuning (pair solreffriction, impratio up to 1e5, softer
impedance) only moved the chatter to faster slips (docs/rig_model.md). So the pads make
frictionless MuJoCo contacts (condim 1: normal force and geometry stay MuJoCo's) and this
module adds their friction; the object's contact with the table keeps MuJoCo friction.

Model, per pad: a tangential bristle (2-D deflection z, stiffness k_t, damping c_t) and a
torsional one about the pad normal (angle phi; k_r, c_r) at the centre of pressure of the
pad's contacts. Each physics substep the velocity of the object relative to the pad at that
point advances the bristle; the force -k_t z - c_t zdot is clipped to the Coulomb limit
mu N (N: the pad's normal force from the previous substep's constraint solve) and a clipped
bristle is reset to the limit (elasto-plastic: sticking is elastic and does not creep,
sliding is exactly f = mu N). The torsional limit is mu N r with r = 2/3 of the
force-weighted mean distance of the contact points from the centre of pressure (a uniform
disc). The force acts on the object and, opposite, on the fingertip body, through
``xfrc_applied``, so the F/T sensor feels it.

Stability: the force is explicit, so the object's stick mode sqrt(2 k_t / m) is kept below
0.3 / physics_dt (k_t is lowered for very light objects, see :func:`bristle_gains`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["BristleGains", "bristle_gains", "PadFriction", "PadFrictionSet"]

#: Shear stiffness of one pad (N/m): 1 N of friction deflects it by 50 um, about what a
#: rubber-covered fingertip does.
PAD_SHEAR_STIFFNESS = 2.0e4
#: Damping ratio of the object's stick mode on the two pads.
STICK_DAMPING_RATIO = 0.7
#: Upper bound of (stick mode frequency x physics_dt) for the explicit friction force.
MAX_OMEGA_DT = 0.3

_BODY = mujoco.mjtObj.mjOBJ_BODY


@dataclass(frozen=True)
class BristleGains:
    k_t: float  # N/m, tangential, per pad
    c_t: float  # N s/m
    k_r: float  # N m/rad, torsional, per pad
    c_r: float  # N m s/rad


def bristle_gains(object_mass: float, object_inertia_min: float, pad_width: float, pad_height: float,
                  dt: float) -> BristleGains:
    """Per-pad bristle gains: the physical shear stiffness, limited for explicit stability."""
    lim = (MAX_OMEGA_DT / dt) ** 2 / 2.0
    k_t = min(PAD_SHEAR_STIFFNESS, lim * object_mass)
    c_t = STICK_DAMPING_RATIO * math.sqrt(2.0 * k_t * object_mass)  # 2 pads: zeta of sqrt(2 k / m)
    r2 = (pad_width ** 2 + pad_height ** 2) / 12.0  # radius of gyration^2 of the pad face
    k_r = min(k_t * r2, lim * object_inertia_min)
    c_r = STICK_DAMPING_RATIO * math.sqrt(2.0 * k_r * object_inertia_min)
    return BristleGains(k_t, c_t, k_r, c_r)


class PadFriction:
    """Friction state of one pad against the object."""

    def __init__(self, *, pad_geom: int, pad_site: int, tip_body: int) -> None:
        self.pad_geom, self.pad_site, self.tip_body = pad_geom, pad_site, tip_body
        #: A domed pad touches at one point, but its layer presses a disc (radius
        #: sqrt(2 R N / k)) that resists twisting: (dome radius m, layer stiffness N/m), set by
        #: the world that has such pads; None: the torsion radius is the contact points' alone.
        self.dome: tuple[float, float] | None = None
        self.reset()

    def reset(self) -> None:
        self.z1 = self.z2 = 0.0  # tangential bristle deflection, pad frame x/y (m)
        self.phi = 0.0  # torsional bristle deflection (rad)
        self.normal = 0.0  # N, from the last constraint solve
        self.cop = (0.0, 0.0)  # centre of pressure, pad frame (m)
        self.r_torsion = 0.0  # m
        self.force = np.zeros(2)  # friction force now applied to the object, pad frame (N)
        self.torque = 0.0  # friction torque now applied to the object about the pad normal (N m)

    @property
    def bristle(self) -> tuple[float, float, float]:
        return self.z1, self.z2, self.phi


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class PadFrictionSet:
    """The friction of all pads against the one object (both fingers of the rig)."""

    def __init__(self, model: mujoco.MjModel, pads: list[PadFriction], *, object_geom: int,
                 object_body: int, gains: BristleGains, mu: float) -> None:
        self.model = model
        self.pads = pads
        self.object_geom, self.object_body = object_geom, object_body
        self.gains = gains
        self.mu = mu
        self._res = np.zeros(6)

    def reset(self) -> None:
        for p in self.pads:
            p.reset()

    def record(self, d: mujoco.MjData) -> None:
        """After a solve: normal force, centre of pressure and torsion radius of each pad."""
        acc: dict[int, list] = {p.pad_geom: [] for p in self.pads}
        n = d.ncon
        if n:
            con = d.contact
            g1, g2, adr = con.geom1.tolist(), con.geom2.tolist(), con.efc_address.tolist()
            o = self.object_geom
            hits = []
            for k in range(n):
                if adr[k] < 0:
                    continue
                if g1[k] == o and g2[k] in acc:
                    hits.append((k, g2[k]))
                elif g2[k] == o and g1[k] in acc:
                    hits.append((k, g1[k]))
            if hits:
                pos = con.pos.tolist()
                efc = d.efc_force
                for k, g in hits:
                    f = float(efc[adr[k]])
                    if f > 0.0:
                        acc[g].append((pos[k], f))
        for p in self.pads:
            pts = acc[p.pad_geom]
            if not pts:
                p.normal = 0.0
                continue
            R = d.site_xmat[p.pad_site].tolist()
            ox, oy, oz = d.site_xpos[p.pad_site].tolist()
            N = sx = sy = 0.0
            local = []
            for pw, f in pts:
                rx, ry, rz = pw[0] - ox, pw[1] - oy, pw[2] - oz
                x = R[0] * rx + R[3] * ry + R[6] * rz
                y = R[1] * rx + R[4] * ry + R[7] * rz
                local.append((x, y, f))
                N += f
                sx += f * x
                sy += f * y
            cx, cy = sx / N, sy / N
            p.normal, p.cop = N, (cx, cy)
            p.r_torsion = (2.0 / 3.0) * sum(f * math.hypot(x - cx, y - cy) for x, y, f in local) / N
            if p.dome is not None:  # the layer's disc under a domed pad (uniform disc: 2/3 a)
                radius, stiffness = p.dome
                p.r_torsion = max(p.r_torsion, (2.0 / 3.0) * math.sqrt(2.0 * radius * N / stiffness))

    @property
    def in_contact(self) -> bool:
        return any(p.normal > 0.0 for p in self.pads)

    def apply(self, d: mujoco.MjData, dt: float, *, commit: bool) -> None:
        """Friction for the current state into xfrc_applied (kinematics, comPos and comVel
        must be current). ``commit`` advances the bristles (once per substep)."""
        m, gn, res, mu = self.model, self.gains, self._res, self.mu
        ob = self.object_body
        xf = d.xfrc_applied
        xf[ob] = 0.0
        for p in self.pads:
            xf[p.tip_body] = 0.0
        if not any(p.normal > 0.0 for p in self.pads):
            for p in self.pads:
                p.force = np.zeros(2)
                p.torque = 0.0
                if commit:
                    p.z1 = p.z2 = p.phi = 0.0
            return
        mujoco.mj_objectVelocity(m, d, _BODY, ob, res, 0)
        wo = res[:3].tolist()
        vo0 = res[3:].tolist()
        xo = d.xpos[ob].tolist()
        co = d.xipos[ob].tolist()
        total = [0.0] * 6
        for p in self.pads:
            if p.normal <= 0.0:
                p.force = np.zeros(2)
                p.torque = 0.0
                if commit:
                    p.z1 = p.z2 = p.phi = 0.0
                continue
            R = d.site_xmat[p.pad_site].tolist()
            t1, t2, nn = (R[0], R[3], R[6]), (R[1], R[4], R[7]), (R[2], R[5], R[8])
            ox, oy, oz = d.site_xpos[p.pad_site].tolist()
            cx, cy = p.cop
            P = (ox + cx * t1[0] + cy * t2[0], oy + cx * t1[1] + cy * t2[1], oz + cx * t1[2] + cy * t2[2])
            mujoco.mj_objectVelocity(m, d, _BODY, p.tip_body, res, 0)
            wp = res[:3].tolist()
            vp0 = res[3:].tolist()
            xp = d.xpos[p.tip_body].tolist()
            ro = _cross(wo, (P[0] - xo[0], P[1] - xo[1], P[2] - xo[2]))
            rp = _cross(wp, (P[0] - xp[0], P[1] - xp[1], P[2] - xp[2]))
            vr = (vo0[0] + ro[0] - vp0[0] - rp[0], vo0[1] + ro[1] - vp0[1] - rp[1], vo0[2] + ro[2] - vp0[2] - rp[2])
            v1 = t1[0] * vr[0] + t1[1] * vr[1] + t1[2] * vr[2]
            v2 = t2[0] * vr[0] + t2[1] * vr[1] + t2[2] * vr[2]
            wn = nn[0] * (wo[0] - wp[0]) + nn[1] * (wo[1] - wp[1]) + nn[2] * (wo[2] - wp[2])

            z1, z2 = p.z1 + v1 * dt, p.z2 + v2 * dt
            f1, f2 = -(gn.k_t * z1 + gn.c_t * v1), -(gn.k_t * z2 + gn.c_t * v2)
            fmax = mu * p.normal
            fn = math.hypot(f1, f2)
            if fn > fmax:
                s = fmax / fn
                f1, f2 = f1 * s, f2 * s
                z1, z2 = -f1 / gn.k_t, -f2 / gn.k_t
            phi = p.phi + wn * dt
            tau = -(gn.k_r * phi + gn.c_r * wn)
            tmax = fmax * p.r_torsion
            if abs(tau) > tmax:
                tau = math.copysign(tmax, tau)
                phi = -tau / gn.k_r if gn.k_r > 0.0 else 0.0
            F = (f1 * t1[0] + f2 * t2[0], f1 * t1[1] + f2 * t2[1], f1 * t1[2] + f2 * t2[2])
            cp = d.xipos[p.tip_body].tolist()
            mo = _cross((P[0] - co[0], P[1] - co[1], P[2] - co[2]), F)
            mp = _cross((P[0] - cp[0], P[1] - cp[1], P[2] - cp[2]), F)
            for i in range(3):
                total[i] += F[i]
                total[3 + i] += mo[i] + tau * nn[i]
            xf[p.tip_body] = (-F[0], -F[1], -F[2], -(mp[0] + tau * nn[0]), -(mp[1] + tau * nn[1]),
                              -(mp[2] + tau * nn[2]))
            p.force = np.array((f1, f2))
            p.torque = tau
            if commit:
                p.z1, p.z2, p.phi = z1, z2, phi
        xf[ob] = total
