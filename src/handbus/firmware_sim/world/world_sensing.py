"""What a :class:`~handbus.firmware_sim.world.world.World` reads out: the object and the
fingertips (positions, pad frames, slip), the pads' contacts and friction, the tactile images
through the pads' elastic layer, and the F/T wrenches.

World takes these methods from ``_WorldSensing``; they use the state world.py keeps (the lock,
``_sync``, the bound names of world_model.py).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from .pad_layer import (LAYER_SHEAR_TO_NORMAL_STIFFNESS, PAD_LAYER_THICKNESS_M, SLIDING_LOAD, partial_slip_factor,
                        tilt_pressure)
from .tactile_projection import pressure_from_contacts

#: The elastic layer under the reference rig's tactile pads, along the normal (N/m): the
#: third paper's fingertip pad, as on the three-finger hand (its ``<finger>_tip`` slide,
#: three_finger_hand.xml), 5 mm/N in shear. Imaging only (pad_layer.py): the physics' pad
#: contact stays the stiff one of reference_rig.xml, its friction the 2e4 N/m bristle.
PAD_LAYER_STIFFNESS_N_M = 2000.0


class _WorldSensing:
    """World's readings (see the module docstring)."""

    # ------------------------------------------------------------------ object and fingertips
    def object_position(self) -> np.ndarray:
        """World position (m) of the object's body frame (its centre)."""
        with self._lock:
            a = self._object_qadr
            return self.data.qpos[a : a + 3].copy()

    def object_quaternion(self) -> np.ndarray:
        with self._lock:
            a = self._object_qadr
            return self.data.qpos[a + 3 : a + 7].copy()

    def object_velocity(self) -> np.ndarray:
        """World linear velocity (m/s) of the object's centre."""
        with self._lock:
            a = self._object_dadr
            return self.data.qvel[a : a + 3].copy()

    def fingertip_position(self, side: str) -> np.ndarray:
        """World position (m) of the centre of the pad's contact face."""
        s = self._pad_key(side)
        with self._lock:
            self._sync()
            return self.data.site_xpos[self._pad_site[s]].copy()

    def pad_frame(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(origin, 3x3 rotation with the pad axes as columns), world frame. The pad frame has
        its origin at the centre of the contact face, z out of the pad toward the object,
        y up (taxel row 0 is the top row), x = y cross z along the columns (TAXEL_XY)."""
        s = self._pad_key(side)
        with self._lock:
            self._sync()
            i = self._pad_site[s]
            return self.data.site_xpos[i].copy(), self.data.site_xmat[i].reshape(3, 3).copy()

    def mark_slip_reference(self) -> None:
        """Remember which point of the object sits at each pad centre now (see object_slip)."""
        with self._lock:
            self._sync()
            d, b = self.data, self._object_body
            R_o = d.xmat[b].reshape(3, 3)
            for s in self._pad_keys:
                p = d.site_xpos[self._pad_site[s]]
                self._slip_ref[s] = R_o.T @ (p - d.xpos[b])
        self.__dict__.pop("_layer_drag_state", None)     # the layer's stick-slip restarts with it

    def object_slip(self, side: str) -> np.ndarray:
        """Tangential displacement (m, pad frame x and y) of the object relative to the
        fingertip since :meth:`mark_slip_reference` (or reset). The object slipping down
        through the fingers gives a negative y."""
        s = self._pad_key(side)
        with self._lock:
            self._sync()
            d, b = self.data, self._object_body
            point = d.xpos[b] + d.xmat[b].reshape(3, 3) @ self._slip_ref[s]
            i = self._pad_site[s]
            rel = d.site_xmat[i].reshape(3, 3).T @ (point - d.site_xpos[i])
            return rel[:2].copy()

    def pad_contacts(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Active contacts of a pad: positions (n, 2) in the pad frame (m), normal forces (n,)
        on the pad (N, compressive positive) and tangential forces (n, 2) exerted by the
        object on the pad, in the pad frame (N; the pad's friction force shared out in
        proportion to the normal forces)."""
        s = self._pad_key(side)
        with self._lock:
            self._sync()
            m, d = self.model, self.data
            g = self._pad_geom[s]
            i = self._pad_site[s]
            origin, R = d.site_xpos[i], d.site_xmat[i].reshape(3, 3)
            xy, fn = [], []
            f6 = np.zeros(6)
            for k in range(d.ncon):
                c = d.contact[k]
                if c.efc_address < 0 or g not in (c.geom1, c.geom2):
                    continue
                mujoco.mj_contactForce(m, d, k, f6)
                frame = c.frame.reshape(3, 3)  # rows: normal (geom1 -> geom2), tangent1, tangent2
                f_on_geom2 = frame.T @ f6[:3]
                f_on_pad = f_on_geom2 if c.geom2 == g else -f_on_geom2
                xy.append((R.T @ (c.pos - origin))[:2])
                fn.append(-(R.T @ f_on_pad)[2])  # the object pushes the pad along -z (into it)
            if not xy:
                return np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
            fn_a = np.asarray(fn)
            total = fn_a.sum()
            friction_on_pad = -self._pads[s].force
            share = fn_a / total if total > 0 else np.full(len(fn_a), 1.0 / len(fn_a))
            return np.asarray(xy), fn_a, share[:, None] * friction_on_pad[None, :]

    def friction_force(self, side: str) -> np.ndarray:
        """Friction force (N) of the object on the pad, pad frame (x, y); the held object's
        weight pulls the pads down: y < 0."""
        s = self._pad_key(side)
        with self._lock:
            self._sync()
            return -self._pads[s].force.copy()

    def contact_normal_force(self, side: str) -> float:
        """Total normal force (N) between the pad and what it touches (grasp force F)."""
        return float(self.pad_contacts(side)[1].sum())

    def tactile_pressure(self, pad: str) -> np.ndarray:
        """Pressure (Pa) at the 86 taxels (TAXEL_XY order) of ``pad_left``/``pad_right``.

        The contact's pressure (``pressure_from_contacts``: the object's face covers the
        pad, so it is uniform) as the pad's elastic layer passes it to the taxels: the
        layer's shear force (:meth:`_layer_shear` x its shear stiffness: the friction the
        layer carries while it sticks, the stick-slip drag while it slides), carried through
        the layer's thickness, tips it by thickness x tangential / normal force (pad_layer.py).
        Without the layer a sliding object moved no taxel's pressure at all."""
        s = self._pad_key(pad)
        xy, fn, _ = self.pad_contacts(pad)
        image = pressure_from_contacts(xy, fn)
        total = float(fn[fn > 0.0].sum()) if len(fn) else 0.0
        if total <= 0.0:
            self.__dict__.get("_layer_drag_state", {}).pop(s, None)     # nothing to drag
            return image
        layer_force = self._layer_shear(s) * self._pad_layer_shear_stiffness(s)
        return tilt_pressure(image, PAD_LAYER_THICKNESS_M * layer_force / total)

    def _pad_layer_normal_stiffness(self, s: str) -> float:
        """The taxels' elastic layer along the pad normal (N/m): PAD_LAYER_STIFFNESS_N_M."""
        return PAD_LAYER_STIFFNESS_N_M

    def _pad_layer_shear_stiffness(self, s: str) -> float:
        return self._pad_layer_normal_stiffness(s) * LAYER_SHEAR_TO_NORMAL_STIFFNESS

    def _layer_shear(self, s: str) -> np.ndarray:
        """How far (m, pad frame) the layer's shear carries the pressure it passes to the taxels:
        the friction bristle's elastic force over the layer's shear stiffness, times the
        partial-slip factor, plus the stick-slip drag while the pad slides (see
        :meth:`tactile_pressure`)."""
        layer_stiffness = self._pad_layer_shear_stiffness(s)
        with self._lock:
            state = self._pads[s]
            friction = state.force.copy()                 # on the object, pad frame (N)
            limit = self._friction.mu * state.normal      # mu N (N)
            load = float(np.hypot(*friction)) / limit if limit > 0.0 else 0.0
            drag = self._layer_drag(s, limit / layer_stiffness, sliding=load >= SLIDING_LOAD)
            # the bristle's elastic force (its damping is the object's stick dynamics, not a
            # load the layer stores)
            elastic = self._friction.gains.k_t * np.array([state.z1, state.z2])
        return elastic / layer_stiffness * partial_slip_factor(load) + drag

    def _layer_drag(self, pad: str, reach: float, *, sliding: bool) -> np.ndarray:
        """Where the sliding object has dragged the layer's surface (m, pad frame): the slide
        since the last image is added while the pad slides (its friction at mu N), and the
        surface lets go and sticks again each time the drag passes ``reach`` (mu N over the
        shear stiffness). Sticking, it stays where it was left (rolling is not sliding)."""
        states = self.__dict__.setdefault("_layer_drag_state", {})
        here = self.object_slip(pad)
        last, drag = states.get(pad, (here, np.zeros(2)))
        if reach <= 0.0:
            drag = np.zeros(2)
        elif sliding:
            drag = drag + (here - last)
            length = float(np.hypot(*drag))
            if length > reach:
                drag = drag * (math.fmod(length, reach) / length)
        states[pad] = (here, drag)
        return drag

    # ------------------------------------------------------------------ F/T sensors
    def ft_wrench(self, site: str, *, raw: bool = False) -> np.ndarray:
        """True load on the F/T sensor ``ft_left``/``ft_right``: (Fx, Fy, Fz, Tx, Ty, Tz) in N
        and N m, sensor frame (z from the object into the fingertip, x down, y = z cross x),
        torques about the sensor origin.

        Squeezing reads Fz > 0; the held object's weight reads Fx > 0 (about m g / 2 each).
        The static weight of the fingertip below the sensor (5 g: 0.049 N on Fx, plus its
        moment) is removed unless ``raw``; its inertial forces remain, as in a real sensor.
        """
        s = self._ft_key(site)
        with self._lock:
            self._sync()
            fa, ta = self._ft_adr[s]
            # MuJoCo reports the force of the parent on the child; the load is its opposite.
            # Plain float arithmetic on 3-vectors: the F/T boards read this once per sample
            # (2 kHz on the reference rig), and np.concatenate/np.cross/@ on 3-vectors made
            # it 27 us per call, nearly all numpy call overhead (3 us now, same bits).
            sensor = self._sensordata
            fx, fy, fz = sensor[fa : fa + 3].tolist()
            tx, ty, tz = sensor[ta : ta + 3].tolist()
            if raw:
                return np.array((-fx, -fy, -fz, -tx, -ty, -tz))
            i = self._ft_site[s]
            b = self._ft_body[s]
            # R (row-major) has the sensor axes as columns: R.T @ v is the sensor-frame v
            r0, r1, r2, r3, r4, r5, r6, r7, r8 = self._site_xmat[i].tolist()
            mass = float(self._body_subtreemass[b])
            gx, gy, gz = self._gravity.tolist()
            wx, wy, wz = mass * gx, mass * gy, mass * gz  # weight of the fingertip below
            cx, cy, cz = self._subtree_com[b].tolist()
            px, py, pz = self._site_xpos[i].tolist()
            ax, ay, az = cx - px, cy - py, cz - pz  # lever arm of that weight
            mx, my, mz = ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx
            return np.array((
                -fx - (r0 * wx + r3 * wy + r6 * wz),
                -fy - (r1 * wx + r4 * wy + r7 * wz),
                -fz - (r2 * wx + r5 * wy + r8 * wz),
                -tx - (r0 * mx + r3 * my + r6 * mz),
                -ty - (r1 * mx + r4 * my + r7 * mz),
                -tz - (r2 * mx + r5 * my + r8 * mz),
            ))
