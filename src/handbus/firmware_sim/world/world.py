"""The MuJoCo world of the reference rig: plain synchronous physics with typed accessors.

The firmware emulators (servo amplifier, ball-screw table, F/T boards, tactile arrays) are
bound to one :class:`World`. They act on it only through this API: motor torque and table
setpoints go in, joint states, F/T wrenches, tactile images and contact quantities come
out. Servo loops that must run at the physics rate register a pre-step hook, called before
every physics substep.

Threading: a World is not asyncio code and never touches an event loop. The clock module
runs it on a worker thread (``mj_step`` releases the GIL); every public method takes the
world's re-entrant lock, so readers on other threads see whole substeps only.

Time: the world counts substeps; ``time`` is ``substeps * physics_dt`` (no accumulated float
drift), and :meth:`advance` keeps an exact running target so that any sequence of durations
lands on the nearest substep of their exact sum.

Friction: the pads make frictionless MuJoCo contacts; the world adds their Coulomb friction
(an elasto-plastic bristle model, ``friction.py``) before every substep. The object's contact
with the table keeps MuJoCo's elliptic-cone friction.

Derived quantities (contacts, sensors, site poses) are recomputed lazily with ``mj_forward``
when read after a step; that call does not change the trajectory (checked bit for bit).
Calling ``step``/``advance`` from inside a running asyncio event loop raises RuntimeError.
"""

from __future__ import annotations

import asyncio
import math
import threading
from dataclasses import dataclass
from fractions import Fraction
from importlib import resources
from pathlib import Path
from typing import Callable, Iterable

import mujoco
import numpy as np

from handbus.errors import ConfigError, HandbusError
from handbus.protocol.tactile_layout import PAD_HEIGHT_M, PAD_WIDTH_M

from .friction import PadFriction, PadFrictionSet, bristle_gains
from .tactile_projection import pressure_from_contacts

__all__ = ["World", "GraspGeometry", "PhysicsError", "PreStepHook"]

PreStepHook = Callable[["World", float], None]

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
_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
_FREE_JOINT = int(mujoco.mjtJoint.mjJNT_FREE)
_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)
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


class PhysicsError(HandbusError):
    """The simulation diverged (MuJoCo reported bad accelerations and reset the state)."""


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


# every accepted spelling of a side, looked up once (the F/T boards name their site per sample)
_SIDE_OF = {name: s for s in _SIDES for name in (s, f"pad_{s}", f"ft_{s}", f"tip_{s}", f"finger_{s}")}


def _side(name: str) -> str:
    s = _SIDE_OF.get(name) if isinstance(name, str) else None
    if s is not None:
        return s
    raise ConfigError(f"unknown side {name!r}: use 'left' or 'right' (or pad_/ft_ prefixed)")


class World:
    """The reference rig in MuJoCo. Build with :meth:`from_file` or :meth:`reference`.

    Other rigs subclass it (``hand_world.HandWorld``): they bind their own names
    (``_bind_names``/``_bind_views``/``_compute_geometry``), name their pads and F/T sites
    (``_pad_keys``/``_ft_keys`` and the ``_pad_key``/``_ft_key`` lookups) and keep the
    rest: stepping, time, hooks, joints, the object, pad friction, tactile images, F/T.
    """

    #: The pads (pad_<key> geom, pad_<key>_surface site) and F/T sites (ft_<key>) by key.
    _pad_keys: tuple[str, ...] = _SIDES
    _ft_keys: tuple[str, ...] = _SIDES

    @staticmethod
    def _pad_key(name: str) -> str:
        """The pad key of any accepted spelling of a pad ("left", "pad_left", ...)."""
        return _side(name)

    @staticmethod
    def _ft_key(name: str) -> str:
        """The F/T key of any accepted spelling of an F/T site ("left", "ft_left", ...)."""
        return _side(name)

    def __init__(self, model: mujoco.MjModel, *, path: Path, seed: int = 0) -> None:
        self._path = Path(path)
        self.model = model
        self.data = mujoco.MjData(model)
        self._seed = seed
        self._lock = threading.RLock()
        self._hooks: list[PreStepHook] = []
        # body id -> (6,) world-frame wrench added to xfrc_applied every substep (set_body_wrench)
        self._body_wrenches: dict[int, np.ndarray] = {}
        self._dt = float(model.opt.timestep)
        self._dt_frac = Fraction(self._dt)
        self._steps = 0
        # Requested time = _requested_steps * dt + _requested_extra (exact). step() only adds
        # whole substeps, so it bumps an int: a Fraction add per substep cost ~10 us, as much
        # as the physics of the substep. advance() keeps the remainder exact.
        self._requested_steps = 0
        self._requested_extra = Fraction(0)
        self._fresh = False
        self._slip_ref: dict[str, np.ndarray] = {}
        self._bind_names()
        self._bind_views()
        self._geometry = self._compute_geometry()
        inertia = float(np.min(model.body_inertia[self._object_body]))
        gains = bristle_gains(self.object_mass, inertia, PAD_WIDTH_M, PAD_HEIGHT_M, self._dt)
        self._pads = {
            s: PadFriction(
                pad_geom=self._pad_geom[s],
                pad_site=self._pad_site[s],
                tip_body=int(model.geom_bodyid[self._pad_geom[s]]),
            )
            for s in self._pad_keys
        }
        self._friction = PadFrictionSet(
            model,
            [self._pads[s] for s in self._pad_keys],
            object_geom=self._object_geom,
            object_body=self._object_body,
            gains=gains,
            mu=self.object_friction,
        )
        self._friction_bodies = frozenset({self._object_body, *(p.tip_body for p in self._pads.values())})
        self.reset()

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

    # ------------------------------------------------------------------ properties
    @property
    def path(self) -> Path:
        return self._path

    @property
    def physics_dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        """Simulated time (s): substeps taken since construction or reset times physics_dt."""
        return self._steps * self._dt

    @property
    def substeps(self) -> int:
        return self._steps

    @property
    def lock(self) -> threading.RLock:
        """Hold it to read several quantities of one and the same substep from another thread."""
        return self._lock

    @property
    def object_mass(self) -> float:
        return float(self.model.body_subtreemass[self._object_body])

    @property
    def object_friction(self) -> float:
        return float(self.model.geom_friction[self._object_geom, 0])

    def grasp_geometry(self) -> GraspGeometry:
        return self._geometry

    @property
    def pad_friction_gains(self):
        """Bristle gains of the pad friction model (friction.BristleGains, per pad)."""
        return self._friction.gains

    def min_grasp_force(self) -> float:
        """m g / (2 mu): the smallest grasp force per finger that holds the object (eq. 9)."""
        g = float(np.linalg.norm(self.model.opt.gravity))
        return self.object_mass * g / (2.0 * self.object_friction)

    # ------------------------------------------------------------------ external wrenches
    def set_body_wrench(self, body: str, wrench: Iterable[float]) -> None:
        """Apply an external wrench to ``body`` at every substep until cleared: (Fx, Fy, Fz,
        Tx, Ty, Tz) in N and N m, world frame, the torque about the body's centre of mass
        (MuJoCo's xfrc_applied convention). Added after the pad friction, which rewrites the
        fingertips' xfrc_applied entries at every substep. For known test loads
        (handbus.firmware_sim.world.test_loads); the F/T sensors feel it like any other load."""
        b = self._id("body", body)
        w = np.array(list(wrench), dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"body wrench needs 6 finite numbers (N, N m), got {wrench!r}")
        with self._lock:
            self._body_wrenches[b] = w
            self._fresh = False

    def clear_body_wrench(self, body: str | None = None) -> None:
        """Remove the external wrench of ``body`` (None: of every body)."""
        with self._lock:
            bodies = list(self._body_wrenches) if body is None else [self._id("body", body)]
            for b in bodies:
                if self._body_wrenches.pop(b, None) is not None:
                    self.data.xfrc_applied[b] = 0.0   # friction rewrites its own bodies' next
            self._fresh = False

    # ------------------------------------------------------------------ stepping
    def add_pre_step(self, callback: PreStepHook) -> PreStepHook:
        """Run ``callback(world, dt)`` before every physics substep (firmware servo loops)."""
        if not callable(callback):
            raise TypeError(f"pre-step hook must be callable, got {callback!r}")
        with self._lock:
            self._hooks.append(callback)
        return callback

    def remove_pre_step(self, callback: PreStepHook) -> None:
        with self._lock:
            self._hooks.remove(callback)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics substeps (pre-step hooks run before each)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"step count must be a non-negative integer, got {n!r}")
        self._refuse_event_loop()
        with self._lock:
            self._requested_steps += int(n)
            self._run(int(n))

    def advance(self, duration: float) -> int:
        """Advance by ``duration`` seconds of simulated time; returns the substeps taken.

        The world keeps the exact sum of all requested durations and steps to the substep
        nearest to it, so repeated calls (e.g. a 1/38.8 s frame period) never drift.
        """
        dur = float(duration)
        if not math.isfinite(dur) or dur < 0.0:
            raise ValueError(f"duration must be a finite non-negative number of seconds, got {duration!r}")
        self._refuse_event_loop()
        with self._lock:
            self._requested_extra += Fraction(dur)
            n = round(self._requested_steps + self._requested_extra / self._dt_frac) - self._steps
            if n > 0:
                self._run(n)
            return max(n, 0)

    @staticmethod
    def _refuse_event_loop() -> None:
        # asyncio._get_running_loop() (what get_running_loop wraps) returns None instead of
        # raising: this runs at every substep and the raise/catch cost more than the check
        if asyncio._get_running_loop() is None:
            return
        raise RuntimeError(
            "World.step/advance called from inside a running asyncio event loop: physics must "
            "run on a worker thread (e.g. asyncio.to_thread(world.advance, dt))"
        )

    def _run(self, n: int) -> None:
        if n == 0:
            return
        m, d = self.model, self.data
        # a live view of the warning counters: d.warning[i].number builds a wrapper object
        # per access (~1.3 us, twice per substep), indexing the view costs ~0.1 us
        warnings = d.warning.number
        bad = _BADQACC
        before = int(warnings[bad])
        dt = self._dt
        friction = self._friction
        step = mujoco.mj_step
        for _ in range(n):
            for hook in tuple(self._hooks):
                hook(self, dt)
            self._pad_friction(commit=True)
            step(m, d)
            friction.record(d)
            self._steps += 1
            self._fresh = False
            if warnings[bad] != before:
                break
        d.time = self._steps * self._dt
        self._fresh = False
        if warnings[bad] != before:
            raise PhysicsError(
                f"{self._path.name}: simulation diverged at t = {self.time:.6f} s "
                f"(MuJoCo bad qacc warning; state was reset by MuJoCo)"
            )

    def reset(self) -> None:
        """Back to the initial state: fingers open, object on the table, commands zero,
        time 0. Registered pre-step hooks stay registered (their own state is theirs)."""
        with self._lock:
            mujoco.mj_resetData(self.model, self.data)
            self.data.qfrc_applied[:] = 0.0
            self.data.xfrc_applied[:] = 0.0
            self.data.ctrl[:] = 0.0
            self._steps = 0
            self._requested_steps = 0
            self._requested_extra = Fraction(0)
            self.rng = np.random.default_rng(self._seed)
            self._friction.reset()
            mujoco.mj_forward(self.model, self.data)
            self._friction.record(self.data)
            self._fresh = True
            self.mark_slip_reference()

    def _pad_friction(self, *, commit: bool) -> None:
        """Pad friction for the current state into xfrc_applied (see friction.py)."""
        m, d, f = self.model, self.data, self._friction
        if f.in_contact:
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
        f.apply(d, self._dt, commit=commit)
        # after the friction, which rewrites its bodies' entries (object, fingertips) at every
        # substep: add to those; any other body's entry is this wrench alone
        for body, wrench in self._body_wrenches.items():
            if body in self._friction_bodies:
                d.xfrc_applied[body] += wrench
            else:
                d.xfrc_applied[body] = wrench

    def _sync(self) -> None:
        if not self._fresh:
            # the friction a step from here would apply, so that sensors see it (pure)
            self._pad_friction(commit=False)
            mujoco.mj_forward(self.model, self.data)
            self._fresh = True

    # ------------------------------------------------------------------ joints and torques
    def _joint_id(self, name: str) -> int:
        try:
            return self._joint[name]
        except KeyError:
            raise ConfigError(
                f"{self._path.name}: unknown joint {name!r}; joints: {', '.join(sorted(self._joint))}"
            ) from None

    def joint_position(self, name: str) -> float | np.ndarray:
        """Position of a joint (m or rad); a copy of qpos (7,) for the object's free joint."""
        info = self._joint_info.get(name)
        if info is None:
            self._joint_id(name)  # raises the ConfigError that lists the joints
        a, _, t = info
        with self._lock:
            if t in _SCALAR_JOINTS:
                return float(self._qpos[a])
            n = 7 if t == _FREE_JOINT else 4
            return self.data.qpos[a : a + n].copy()

    def joint_velocity(self, name: str) -> float | np.ndarray:
        """Velocity of a joint (m/s or rad/s); (6,) for a free joint (linear world, angular local)."""
        info = self._joint_info.get(name)
        if info is None:
            self._joint_id(name)  # raises the ConfigError that lists the joints
        _, a, t = info
        with self._lock:
            if t in _SCALAR_JOINTS:
                return float(self._qvel[a])
            n = 6 if t == _FREE_JOINT else 3
            return self.data.qvel[a : a + n].copy()

    def set_joint_torque(self, name: str, tau: float) -> None:
        """Apply a generalized force (N m on hinges, N on slides) to a joint until changed.

        The motor goes through its <motor> actuator, other scalar joints through qfrc_applied.
        """
        t = float(tau)
        if not math.isfinite(t):
            raise ValueError(f"torque for joint {name!r} must be finite, got {tau!r}")
        info = self._joint_info.get(name)
        if info is None:
            self._joint_id(name)  # raises the ConfigError that lists the joints
        _, dof, jtype = info
        with self._lock:
            ctrl = self._torque_ctrl.get(name)
            if ctrl is not None:
                self._ctrl[ctrl] = t
            elif jtype in _SCALAR_JOINTS:
                self._qfrc_applied[dof] = t
            else:
                raise ConfigError(f"joint {name!r} is not a scalar joint; cannot apply a torque")
            self._fresh = False

    def joint_torque(self, name: str) -> float:
        """The torque last set with :meth:`set_joint_torque` (0 after reset)."""
        j = self._joint_id(name)
        with self._lock:
            if name in self._torque_ctrl:
                return float(self.data.ctrl[self._torque_ctrl[name]])
            return float(self.data.qfrc_applied[self.model.jnt_dofadr[j]])

    def set_motor_angle(self, theta: float) -> None:
        """Teleport the drive train (test and homing helper): motor at ``theta`` rad, both
        fingers at k2 * theta, fingertip springs relaxed, all three at rest."""
        th = float(theta)
        if not math.isfinite(th):
            raise ValueError(f"motor angle must be finite, got {theta!r}")
        m, d, k2 = self.model, self.data, self._geometry.k2
        with self._lock:
            for name, q in (("motor", th), ("finger_left", k2 * th), ("finger_right", k2 * th),
                            ("tip_left", 0.0), ("tip_right", 0.0)):
                j = self._joint[name]
                d.qpos[m.jnt_qposadr[j]] = q
                d.qvel[m.jnt_dofadr[j]] = 0.0
            self._teleported()

    def place_object(self, position: Iterable[float], quaternion: Iterable[float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        """Teleport the object (test and scenario helper) to a world position (m) and
        orientation (w, x, y, z), at rest; the slip reference is re-marked."""
        pos = np.asarray(list(position), dtype=float)
        quat = np.asarray(list(quaternion), dtype=float)
        if pos.shape != (3,) or quat.shape != (4,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
            raise ValueError(f"object pose needs 3 finite coordinates and a quaternion of 4, got {position!r}, {quaternion!r}")
        qn = float(np.linalg.norm(quat))
        if qn <= 0.0:
            raise ValueError("object quaternion must not be zero")
        with self._lock:
            a, v = self._object_qadr, self._object_dadr
            self.data.qpos[a : a + 3] = pos
            self.data.qpos[a + 3 : a + 7] = quat / qn
            self.data.qvel[v : v + 6] = 0.0
            self._teleported()
            self.mark_slip_reference()

    def _teleported(self) -> None:
        """After a state edit: friction bristles relaxed, contacts of the new state."""
        m, d = self.model, self.data
        self._friction.reset()
        d.xfrc_applied[:] = 0.0
        mujoco.mj_forward(m, d)
        self._friction.record(d)
        self._fresh = False

    # ------------------------------------------------------------------ table
    def set_table_target(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        """Setpoint of the ball-screw table servo (m, m/s, m/s^2; up positive, 0 = home).

        The servo is kp (position - z) + kv (velocity - zdot) + m_table * acceleration with
        kp = 1e6 N/m, kv = 2000 N s/m, the table's weight compensated. Measured tracking error
        of a constant-acceleration descent with consistent velocity: below 2.6 um at 2 m/s^2,
        of which 2 um is the static sag under the 0.2 kg object (docs/rig_model.md).
        """
        p, v, a = float(position), float(velocity), float(acceleration)
        if not (math.isfinite(p) and math.isfinite(v) and math.isfinite(a)):
            raise ValueError(f"table target must be finite, got {(position, velocity, acceleration)!r}")
        with self._lock:
            c = self._table_ctrl
            ctrl = self._ctrl
            ctrl[c] = p
            ctrl[c + 1] = v
            ctrl[c + 2] = a * float(self._body_subtreemass[self._table_body])
            self._fresh = False

    def table_position(self) -> float:
        with self._lock:
            return float(self._qpos[self._table_qadr])

    def table_velocity(self) -> float:
        with self._lock:
            return float(self._qvel[self._table_dadr])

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
        """Pressure (Pa) at the 86 taxels (TAXEL_XY order) of ``pad_left``/``pad_right``."""
        xy, fn, _ = self.pad_contacts(pad)
        return pressure_from_contacts(xy, fn)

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

    def __repr__(self) -> str:
        return (
            f"World({self._path.name}, t={self.time:.4f} s, dt={self._dt}, "
            f"object {self.object_mass:g} kg mu {self.object_friction:g})"
        )
