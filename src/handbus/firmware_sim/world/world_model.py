"""How a :class:`~handbus.firmware_sim.world.world.World` is built: loading the MJCF file,
binding the model's names and the per-substep array views, reading the rig's GraspGeometry.

World takes these methods from ``_WorldModel``; subclasses (``hand_world.HandWorld``) override
``_bind_names``/``_bind_views``/``_compute_geometry``/``_edit_spec`` for their own model.
The stepping, joints and table are in world.py, the readings (object, pads, tactile, F/T)
in world_sensing.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

import mujoco
import numpy as np

from handbus.errors import ConfigError

if TYPE_CHECKING:
    from .world import World

_SIDES = ("left", "right")
_REQUIRED = {
    "joint": ("motor", "finger_left", "finger_right", "tip_left", "tip_right", "table_z", "object"),
    "site": ("ft_left", "ft_right", "pad_left_surface", "pad_right_surface"),
    "geom": ("pad_left", "pad_right", "object"),
    "body": ("object", "table"),
    "equality": ("couple_left", "couple_right"),
    "actuator": ("motor", "table"),
    "numeric": (
        "handbus_gear_ratio",
        "handbus_pinion_radius",
        "handbus_rated_torque",
        "handbus_rated_grasp_force",
        "handbus_kx",
    ),
}
_OBJ = {
    "joint": mujoco.mjtObj.mjOBJ_JOINT,
    "site": mujoco.mjtObj.mjOBJ_SITE,
    "geom": mujoco.mjtObj.mjOBJ_GEOM,
    "body": mujoco.mjtObj.mjOBJ_BODY,
    "equality": mujoco.mjtObj.mjOBJ_EQUALITY,
    "actuator": mujoco.mjtObj.mjOBJ_ACTUATOR,
    "numeric": mujoco.mjtObj.mjOBJ_NUMERIC,
    "sensor": mujoco.mjtObj.mjOBJ_SENSOR,
}


@dataclass(frozen=True)
class GraspGeometry:
    """Drive-train and finger constants of the rig, read from the model (never hard-code).

    Units: SI; motor quantities refer to the motor shaft (rad), finger quantities to one
    finger. ``k2`` is finger travel per motor radian (the first paper's k2, Fig. 7);
    ``Kx`` the grasp-force rise per motor radian after contact (second paper, 80 N/rad);
    ``J``/``B`` the motor-side inertia (incl. reflected finger masses) and viscous damping
    of the plant J w' = tau - B w that the amplifier's PI velocity loop closes (eq. 7).
    """

    k2: float
    gear_ratio: float
    pinion_radius: float
    J: float
    B: float
    Kx: float
    finger_spring_stiffness: float
    rated_torque: float
    rated_grasp_force: float
    motor_angle_at_contact: float
    fingertip_mass: float

    def grasp_force_from_torque(self, tau: float) -> float:
        """Static grasp force per finger for a motor torque (ideal transmission)."""
        return tau / (2.0 * self.k2)

    def torque_for_grasp_force(self, force: float) -> float:
        """Static motor torque that squeezes each finger with ``force`` (N)."""
        return 2.0 * self.k2 * force


def _positive(name: str, value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigError(f"{where}: {name} must be a positive number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigError(f"{where}: {name} must be a positive finite number, got {value!r}")
    return v


class _WorldModel:
    """World's construction (see the module docstring)."""

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_file(
        cls,
        path: str | Path,
        *,
        physics_dt: float = 0.0005,
        object_mass: float = 0.2,
        object_friction: float = 0.4,
        object_size: Iterable[float] | None = None,
        seed: int = 0,
        **options,
    ) -> "World":
        """Load a reference-rig MJCF file and set the construction-time parameters.

        ``object_mass`` (kg) and ``object_friction`` (Coulomb mu of every contact of the
        object: pads and table) override the file; ``object_size`` (full x, y, z extents in
        m, box objects only) optionally resizes the object, which keeps standing on the
        table. ``seed`` seeds :attr:`rng` (for emulators that add noise). ``options`` are the
        rig's own construction parameters (see :meth:`_edit_spec`; the reference rig has
        none). Bad values and missing or broken files raise :class:`handbus.errors.ConfigError`.
        """
        p = Path(path)
        where = str(p)
        if not p.is_file():
            raise ConfigError(f"MuJoCo model file not found: {where}")
        dt = _positive("physics_dt", physics_dt, where)
        mass = _positive("object_mass", object_mass, where)
        mu = _positive("object_friction", object_friction, where)
        size = None
        if object_size is not None:
            size = [_positive(f"object_size[{i}]", v, where) for i, v in enumerate(object_size)]
            if len(size) != 3:
                raise ConfigError(f"{where}: object_size must have 3 entries (x, y, z), got {len(size)}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ConfigError(f"{where}: seed must be an integer, got {seed!r}")
        try:
            spec = mujoco.MjSpec.from_file(where)
        except Exception as exc:  # MuJoCo raises ValueError with the parser's message
            raise ConfigError(f"{where}: cannot load MJCF model: {exc}") from exc
        body, geom = spec.body("object"), spec.geom("object")
        if body is None or geom is None:
            raise ConfigError(f"{where}: the model needs a body and a geom named 'object'")
        mass = cls._edit_spec(spec, where, mass, options)
        spec.option.timestep = dt
        geom.friction[0] = mu
        if size is not None:
            if geom.type != mujoco.mjtGeom.mjGEOM_BOX:
                raise ConfigError(f"{where}: object_size needs a box object geom")
            half = [s / 2.0 for s in size]
            body.pos[2] = body.pos[2] - geom.size[2] + half[2]
            geom.size = half
        body.explicitinertial = True
        body.mass = mass
        body.inertia = cls._object_inertia(geom, mass)
        try:
            model = spec.compile()
        except Exception as exc:
            raise ConfigError(f"{where}: cannot compile MJCF model: {exc}") from exc
        return cls(model, path=p, seed=int(seed))

    @classmethod
    def _edit_spec(cls, spec, where: str, object_mass: float, options: dict) -> float:
        """Apply a rig's own construction ``options`` to the model spec before the object is
        sized and weighed; returns the object mass to use. The reference rig has none."""
        if options:
            raise ConfigError(f"{where}: unknown world option(s) {', '.join(sorted(options))} "
                              f"(the reference rig takes physics_dt, object_mass, object_friction, "
                              f"object_size, seed)")
        return object_mass

    @classmethod
    def reference(cls, **kw) -> "World":
        """The packaged reference rig (``handbus/firmware_sim/models/reference_rig.xml``)."""
        res = resources.files("handbus.firmware_sim").joinpath("models", "reference_rig.xml")
        with resources.as_file(res) as path:
            return cls.from_file(path, **kw)

    @staticmethod
    def _object_inertia(geom, mass: float) -> list[float]:
        s = list(geom.size)
        if geom.type == mujoco.mjtGeom.mjGEOM_BOX:
            x, y, z = (2 * s[0]) ** 2, (2 * s[1]) ** 2, (2 * s[2]) ** 2
            return [mass * (y + z) / 12, mass * (x + z) / 12, mass * (x + y) / 12]
        if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
            r, h = s[0], 2 * s[1]
            i = mass * (3 * r * r + h * h) / 12
            return [i, i, mass * r * r / 2]
        if geom.type == mujoco.mjtGeom.mjGEOM_SPHERE:
            i = 0.4 * mass * s[0] ** 2
            return [i, i, i]
        raise ConfigError(f"object geom type {geom.type} not supported (box, cylinder, sphere)")

    def _id(self, kind: str, name: str) -> int:
        i = mujoco.mj_name2id(self.model, _OBJ[kind], name)
        if i < 0:
            raise ConfigError(f"{self._path}: no {kind} named {name!r} in the model")
        return i

    def _bind_names(self) -> None:
        m = self.model
        missing = [
            f"{kind} {name!r}"
            for kind, names in _REQUIRED.items()
            for name in names
            if mujoco.mj_name2id(m, _OBJ[kind], name) < 0
        ]
        if missing:
            raise ConfigError(f"{self._path}: not a reference-rig model, missing " + ", ".join(missing))
        self._bind_common()
        self._table_joint = self._id("joint", "table_z")
        self._table_body = self._id("body", "table")
        self._table_qadr = int(m.jnt_qposadr[self._table_joint])
        self._table_dadr = int(m.jnt_dofadr[self._table_joint])
        table_act = self._id("actuator", "table")
        if m.actuator_ctrlnum[table_act] != 3:
            raise ConfigError(f"{self._path}: actuator 'table' must be a pid with input='pos vel ff'")
        self._table_ctrl = int(m.actuator_ctrladr[table_act])
        if "motor" not in self._torque_ctrl:
            raise ConfigError(f"{self._path}: actuator 'motor' must be a <motor> on joint 'motor', gear 1")

    def _bind_common(self) -> None:
        """Names every rig has: joints, the object, torque actuators, pads and F/T sites."""
        m = self.model
        self._joint = {m.joint(i).name: i for i in range(m.njnt)}
        # (qpos address, dof address, type) per joint: model constants the drives read at
        # every substep, looked up once instead of three numpy scalar reads per call
        self._joint_info = {
            name: (int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]), int(m.jnt_type[j])) for name, j in self._joint.items()
        }
        self._object_body = self._id("body", "object")
        self._object_geom = self._id("geom", "object")
        self._object_qadr = int(m.jnt_qposadr[self._id("joint", "object")])
        self._object_dadr = int(m.jnt_dofadr[self._id("joint", "object")])
        # motor-type actuators driving a joint by the joint's name take set_joint_torque
        self._torque_ctrl: dict[str, int] = {}
        for a in range(m.nactuator):
            name = m.actuator(a).name
            if (
                name in self._joint
                and m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                and m.actuator_trnid[a, 0] == self._joint[name]
                and m.actuator_ctrlnum[a] == 1
                and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
                and m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
            ):
                if m.actuator_gainprm[a, 0] != 1.0 or m.actuator_gear[a, 0] != 1.0:
                    raise ConfigError(f"{self._path}: torque actuator {name!r} needs gain 1 and gear 1")
                self._torque_ctrl[name] = int(m.actuator_ctrladr[a])
        self._pad_geom = {s: self._id("geom", f"pad_{s}") for s in self._pad_keys}
        self._pad_site = {s: self._id("site", f"pad_{s}_surface") for s in self._pad_keys}
        self._ft_site = {s: self._id("site", f"ft_{s}") for s in self._ft_keys}
        self._ft_body = {s: int(m.site_bodyid[self._ft_site[s]]) for s in self._ft_keys}
        self._ft_adr: dict[str, tuple[int, int]] = {}
        for s in self._ft_keys:
            force = torque = None
            for k in range(m.nsensor):
                if m.sensor_objtype[k] != mujoco.mjtObj.mjOBJ_SITE or m.sensor_objid[k] != self._ft_site[s]:
                    continue
                if m.sensor_type[k] == mujoco.mjtSensor.mjSENS_FORCE:
                    force = int(m.sensor_adr[k])
                elif m.sensor_type[k] == mujoco.mjtSensor.mjSENS_TORQUE:
                    torque = int(m.sensor_adr[k])
            if force is None or torque is None:
                raise ConfigError(f"{self._path}: site 'ft_{s}' needs a <force> and a <torque> sensor")
            self._ft_adr[s] = (force, torque)

    def _bind_views(self) -> None:
        """numpy views of the MjModel/MjData arrays the per-substep accessors use.

        Each ``data.qvel``-style attribute access builds a new array wrapper (0.25-1 us);
        the views point into the same buffers, which MuJoCo never reallocates for the life
        of an MjData (mj_resetData included), so they are read once here."""
        m, d = self.model, self.data
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._qfrc_applied = d.qfrc_applied
        self._sensordata, self._site_xmat, self._site_xpos = d.sensordata, d.site_xmat, d.site_xpos
        self._subtree_com = d.subtree_com
        self._body_subtreemass, self._gravity = m.body_subtreemass, m.opt.gravity

    def _numeric(self, name: str) -> float:
        i = self._id("numeric", name)
        return float(self.model.numeric_data[self.model.numeric_adr[i]])

    def _compute_geometry(self) -> GraspGeometry:
        m = self.model
        k2s = []
        for s in _SIDES:
            e = self._id("equality", f"couple_{s}")
            if m.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT or m.eq_obj2id[e] != self._joint["motor"]:
                raise ConfigError(f"{self._path}: equality 'couple_{s}' must couple finger_{s} to motor")
            if np.any(m.eq_data[e, 2:5] != 0.0) or m.eq_data[e, 0] != 0.0:
                raise ConfigError(f"{self._path}: equality 'couple_{s}' must be linear (polycoef 0 k2 0 0 0)")
            k2s.append(float(m.eq_data[e, 1]))
        k2 = k2s[0]
        N = self._numeric("handbus_gear_ratio")
        r = self._numeric("handbus_pinion_radius")
        if k2s[1] != k2 or not math.isclose(k2, r / N, rel_tol=1e-9):
            raise ConfigError(
                f"{self._path}: coupling polycoef {k2s} disagrees with pinion_radius/gear_ratio = {r / N}"
            )
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        dof = {n: int(m.jnt_dofadr[j]) for n, j in self._joint.items()}
        J = M[dof["motor"], dof["motor"]] + k2 * k2 * (
            M[dof["finger_left"], dof["finger_left"]] + M[dof["finger_right"], dof["finger_right"]]
        )
        B = float(m.dof_damping[dof["motor"]])
        # motor angle at which both pads touch the object standing centred on the table
        og = self._object_geom
        half_x = float(m.geom_size[og, 0])
        ox = float(d.geom_xpos[og, 0])
        gaps = [
            (ox - half_x) - float(d.site_xpos[self._pad_site["left"], 0]),
            float(d.site_xpos[self._pad_site["right"], 0]) - (ox + half_x),
        ]
        tip_body = int(m.jnt_bodyid[self._joint["tip_left"]])
        return GraspGeometry(
            k2=k2,
            gear_ratio=N,
            pinion_radius=r,
            J=float(J),
            B=B,
            Kx=self._numeric("handbus_kx"),
            finger_spring_stiffness=float(m.jnt_stiffness[self._joint["tip_left"]]),
            rated_torque=self._numeric("handbus_rated_torque"),
            rated_grasp_force=self._numeric("handbus_rated_grasp_force"),
            motor_angle_at_contact=float(np.mean(gaps) / k2),
            fingertip_mass=float(m.body_subtreemass[tip_body]),
        )
