"""Third paper (Adaptive Grasping by Multi Fingered Hand ...), eqs. 5-7: Jacobian-transpose force to acceleration, contact-frame transforms.

    q''_ref = J_n^-1 Jaco^T  BASE_T_CNT F_ref_CNT                   (eq. 5)
    F_CNT   = CNT_T_BASE BASE_T_FS F                                 (eq. 6)
    P_CNT   = CNT_T_BASE f(q)                                        (eq. 7)

The paper gives no kinematic model, only "four joints per finger, finger length 162 mm"
(Table I). `FingerKinematics` is the assumed model: a human-like finger whose first joint
abducts about the base z axis and whose other three flex about one lateral axis (the base
y axis turned by the abduction), with the abduction and first flexion axes intersecting
(a universal joint, as a human knuckle) and phalanges of 65, 55 and 42 mm (= 162 mm).
At q = 0 the finger points along base +x; positive flexion curls it towards -z (the palm).
The fingertip frame is the base frame turned by Rz(q0) Ry(q1 + q2 + q3).

Conventions (all SI, base frame unless named otherwise):
- A wrench is (f_x, f_y, f_z, m_x, m_y, m_z), N and N m, the one the fingertip exerts on
  the environment, moments about the fingertip point (the Jacobian's reference point).
  Then tau = Jaco^T W is the joint torque that produces it (eq. 5 before 1/J_n).
- The contact planning coordinate CNT (Fig. 6) is a frame with rotation ``base_R_cnt``
  (columns: CNT axes in base) and origin ``base_p_cnt``. Wrenches are only re-expressed
  (their reference point stays the fingertip); positions are transformed as points.
- P_CNT is (x, y, z, rx, ry, rz): the fingertip position in CNT, and its orientation as
  the rotation vector of R_tip R_ref^T (base frame) expressed in CNT axes, R_ref an
  orientation reference (default: the CNT frame; `reset(q)` makes it the fingertip's
  present orientation). Around R_ref its rate is the angular velocity, so it is exact for
  rotations about one axis through R_ref and a first-order measure otherwise: a position
  loop on it is meant for the small rotations around a planned contact orientation.
  P_dot_CNT is (v, omega) in CNT axes.
- A 4-joint finger controls 4 of the 6 components; `ContactSpace.components` picks them
  (the paper's index finger: f_x, f_y, f_z, m_x; our finger's rotational one is the moment
  about its flexion axis, so choose the CNT frame or the components to match).
"""

from __future__ import annotations

import numpy as np

from . import _checks as checks

#: Assumed phalanx lengths (m): proximal, middle, distal; sum = Table I finger length 162 mm.
DEFAULT_LINK_LENGTHS_M = (0.065, 0.055, 0.042)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ~50 us a call in axis bookkeeping; the Jacobian needs four per tick.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """The axis * angle of a rotation matrix (log map), angle in [0, pi]."""
    rotation = np.asarray(rotation, dtype=float)
    cos_angle = np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos_angle))
    skew = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0],
                     rotation[1, 0] - rotation[0, 1]])
    if angle < 1e-9:
        return skew / 2.0
    if np.pi - angle < 1e-6:
        # Near pi the skew part vanishes; take the axis from the symmetric part instead.
        axis = np.sqrt(np.clip((np.diag(rotation) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(axis))
        axis = (rotation[:, k] + np.eye(3)[:, k]) / (2.0 * axis[k])
        return axis / np.linalg.norm(axis) * angle
    return skew * angle / (2.0 * np.sin(angle))


def wrench_rotation(rotation: np.ndarray) -> np.ndarray:
    """6x6 that re-expresses a wrench (same reference point) from a frame to its parent."""
    out = np.zeros((6, 6))
    out[:3, :3] = rotation
    out[3:, 3:] = rotation
    return out


def wrench_transform(rotation: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """6x6 mapping a wrench given in frame B about B's origin to frame A about A's origin,
    where B sits at ``offset`` in A with ``rotation`` A_R_B: f_A = R f_B,
    m_A = R m_B + offset x (R f_B)."""
    rotation = checks.array("rotation", rotation, (3, 3))
    offset = checks.array("offset", offset, (3,))
    px = np.array([[0.0, -offset[2], offset[1]], [offset[2], 0.0, -offset[0]],
                   [-offset[1], offset[0], 0.0]])
    out = wrench_rotation(rotation)
    out[3:, :3] = px @ rotation
    return out


class FingerKinematics:
    """The assumed 4-joint finger: q = (abduction, flexion 1, 2, 3) rad."""

    joints = 4

    def __init__(self, link_lengths=DEFAULT_LINK_LENGTHS_M, base_rotation=None, base_position=None):
        lengths = checks.array("link_lengths", link_lengths, (3,))
        if np.any(lengths <= 0.0):
            raise ValueError(f"link_lengths must be > 0 m each, got {lengths.tolist()}")
        self.link_lengths = lengths
        self.base_rotation = np.eye(3) if base_rotation is None else \
            checks.array("base_rotation", base_rotation, (3, 3))
        self.base_position = np.zeros(3) if base_position is None else \
            checks.array("base_position", base_position, (3,))

    def _q(self, q) -> np.ndarray:
        return checks.array("q", q, (4,))

    def _chain(self, q: np.ndarray):
        """Joint origins, flexion angles and the abduction rotation, in the finger base."""
        abduction = rot_z(q[0])
        phi = np.cumsum(q[1:])
        points = [np.zeros(3)]
        for length, angle in zip(self.link_lengths, phi):
            points.append(points[-1] + abduction @ (length * np.array([np.cos(angle), 0.0, -np.sin(angle)])))
        return points, phi, abduction

    def forward(self, q) -> tuple[np.ndarray, np.ndarray]:
        """f(q): fingertip position (m) and rotation matrix, in the base frame."""
        q = self._q(q)
        points, phi, abduction = self._chain(q)
        rotation = abduction @ rot_y(phi[-1])
        return self.base_position + self.base_rotation @ points[-1], self.base_rotation @ rotation

    def jacobian(self, q) -> np.ndarray:
        """6x4 geometric Jacobian: (v, omega) of the fingertip point = J q_dot, base frame."""
        q = self._q(q)
        points, _, abduction = self._chain(q)
        tip = points[-1]
        axes = [np.array([0.0, 0.0, 1.0])] + [abduction @ np.array([0.0, 1.0, 0.0])] * 3
        origins = [np.zeros(3), points[0], points[1], points[2]]
        jac = np.zeros((6, 4))
        for j, (axis, origin) in enumerate(zip(axes, origins)):
            jac[:3, j] = _cross(axis, tip - origin)
            jac[3:, j] = axis
        rotate = wrench_rotation(self.base_rotation)  # same block form rotates twists
        return rotate @ jac


class ContactSpace:
    """Eqs. 5-7 for one finger: joint space <-> the selected components of the CNT frame.

    ``base_R_cnt``/``base_p_cnt``: the contact planning frame in base. ``tip_R_sensor``/
    ``tip_p_sensor``: the F/T sensor's mount in the fingertip frame (its origin may be off
    the fingertip point; eq. 6 moves the moment there). ``components``: indices into the
    6-vector (x, y, z, rx, ry, rz) of the ones controlled. ``nominal_inertia``: J_n per
    joint (kg m^2), the same as the disturbance observer's.
    """

    def __init__(self, kinematics: FingerKinematics, nominal_inertia, *, base_R_cnt=None,
                 base_p_cnt=None, tip_R_sensor=None, tip_p_sensor=None,
                 components=(0, 1, 2, 4), base_R_ref=None):
        self.kinematics = kinematics
        n = kinematics.joints
        self.nominal_inertia = checks.per_axis("nominal_inertia", nominal_inertia, n,
                                               minimum=0.0, strict=True, unit="kg m^2")
        self.base_R_cnt = np.eye(3) if base_R_cnt is None else checks.array("base_R_cnt", base_R_cnt, (3, 3))
        if not np.allclose(self.base_R_cnt.T @ self.base_R_cnt, np.eye(3), atol=1e-9):
            raise ValueError("base_R_cnt must be a rotation matrix (orthonormal columns)")
        self.base_p_cnt = np.zeros(3) if base_p_cnt is None else checks.array("base_p_cnt", base_p_cnt, (3,))
        self.base_R_ref = self.base_R_cnt.copy() if base_R_ref is None else \
            checks.array("base_R_ref", base_R_ref, (3, 3))
        self.tip_R_sensor = np.eye(3) if tip_R_sensor is None else checks.array("tip_R_sensor", tip_R_sensor, (3, 3))
        self.tip_p_sensor = np.zeros(3) if tip_p_sensor is None else checks.array("tip_p_sensor", tip_p_sensor, (3,))
        components = tuple(int(c) for c in components)
        if len(components) != n or len(set(components)) != n or not all(0 <= c < 6 for c in components):
            raise ValueError(f"components must be {n} distinct indices in 0..5 of "
                             f"(x, y, z, rx, ry, rz), got {components!r}")
        self.components = np.array(components)

    def _select(self, full: np.ndarray) -> np.ndarray:
        return full[self.components]

    def _expand(self, selected, name: str) -> np.ndarray:
        full = np.zeros(6)
        full[self.components] = checks.array(name, selected, (len(self.components),))
        return full

    def _position(self, p: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        return self._select(np.concatenate([
            self.base_R_cnt.T @ (p - self.base_p_cnt),
            self.base_R_cnt.T @ rotation_vector(rotation @ self.base_R_ref.T)]))

    def _velocity(self, jac: np.ndarray, q_dot) -> np.ndarray:
        twist = jac @ checks.array("q_dot", q_dot, (jac.shape[1],))
        return self._select(wrench_rotation(self.base_R_cnt.T) @ twist)

    def _force(self, rotation: np.ndarray, sensor_wrench) -> np.ndarray:
        tip_T_sensor = wrench_transform(self.tip_R_sensor, self.tip_p_sensor)
        wrench = checks.array("sensor_wrench", sensor_wrench, (6,))
        return self._select(wrench_rotation(self.base_R_cnt.T @ rotation) @ tip_T_sensor @ wrench)

    def position(self, q) -> np.ndarray:
        """Eq. 7: P_CNT = CNT_T_BASE f(q), the selected components."""
        return self._position(*self.kinematics.forward(q))

    def velocity(self, q, q_dot) -> np.ndarray:
        """P_dot_CNT = CNT_R_BASE Jaco q_dot (linear and angular velocity in CNT axes)."""
        return self._velocity(self.kinematics.jacobian(q), q_dot)

    def force(self, q, sensor_wrench) -> np.ndarray:
        """Eq. 6: F_CNT = CNT_T_BASE BASE_T_FS F. ``sensor_wrench`` is what the sensor
        reports in its own frame about its own origin (the fingertip's push on the world)."""
        return self._force(self.kinematics.forward(q)[1], sensor_wrench)

    def joint_torque(self, q, force_cnt) -> np.ndarray:
        """Jaco^T BASE_T_CNT F_CNT (N m): the torques that exert ``force_cnt``."""
        base_wrench = wrench_rotation(self.base_R_cnt) @ self._expand(force_cnt, "force_cnt")
        return self.kinematics.jacobian(q).T @ base_wrench

    def weakest_lever(self, q, moment_arm: float = 0.05) -> float:
        """The least joint torque per newton (m) that any unit combination of the controlled
        components asks of the joints at ``q``, a moment counted as a force at
        ``moment_arm`` (m): the smallest singular value of eq. 5's map. Near 0 the posture is
        near-singular: an F_ref in the lost direction moves no joint, so the force and
        position loops settle with errors there."""
        checks.positive("moment_arm", moment_arm, "m")
        scale = np.where(self.components >= 3, moment_arm, 1.0)
        torques = np.column_stack([self.joint_torque(q, e * s) for e, s in zip(np.eye(len(scale)), scale)])
        return float(np.linalg.svd(torques, compute_uv=False)[-1])

    def acceleration_reference(self, q, force_ref_cnt) -> np.ndarray:
        """Eq. 5: q''_ref = J_n^-1 Jaco^T BASE_T_CNT F_ref_CNT (rad/s^2). No Jacobian
        inverse, so it stays defined at singular postures (the paper's point)."""
        return self.joint_torque(q, force_ref_cnt) / self.nominal_inertia

    def reset(self, q=None) -> None:
        """With the measured joint angles ``q``, the fingertip's present orientation becomes
        the orientation reference (rotational components read 0 there); without, nothing
        changes (the transforms have no other state)."""
        if q is not None:
            self.base_R_ref = self.kinematics.forward(q)[1]

    def update(self, q, q_dot, sensor_wrench, dt: float | None = None):
        """Eqs. 6-7 for one tick: (P_CNT, P_dot_CNT, F_CNT) from the joint and sensor state."""
        if dt is not None:
            checks.period(dt)
        p, rotation = self.kinematics.forward(q)
        return (self._position(p, rotation), self._velocity(self.kinematics.jacobian(q), q_dot),
                self._force(rotation, sensor_wrench))
