"""The MuJoCo world of the third paper's three-finger hand (models/three_finger_hand.xml).

Three fingers (thumb, index, middle) x four joints (``<finger>_abd``, ``_flex1..3``), each
joint a geared DC motor the servo-amp emulators drive through ``set_joint_torque``; an F/T
site per fingertip and one at the wrist; a tactile pad per fingertip; the grasped object
(a 52 g cylinder, or a cube); a wall (mocap plate) for the pushing-wall experiment; the
manipulator's flange on a vertical slide (``set_arm_target``), which lifts the hand.

It is a :class:`World` (same stepping, time, hooks, joints, object, pad friction, tactile
images and F/T readings, tested on the reference rig) with its own names: the reference
rig's gripper motor and ball-screw table do not exist here, and their methods say so.

Where things are: the geometry records (JointDrive, FingerGeometry, HandGeometry) are in
hand_geometry.py, the tactile images (``tactile_pressure``, the flat pad's Winkler layer,
``winkler_indentation``) in hand_pads.py; the rest of HandWorld here.

Keys: pads and tactile images by finger (``"thumb"``, ``"pad_thumb"``, ``"tactile_thumb"``),
F/T sites by finger or ``"wrist"`` (``"ft_thumb"``, ``"ft_wrist"``).

Construction options (``HandWorld.from_file(path, object_shape=..., added_mass=...)``, or
the ``world_options`` of the experiment runner's ``open_rig``):
- ``object_shape``: ``"cylinder"`` (default: the paper's paper-wrapped cylinder, 50 mm
  diameter x 100 mm) or ``"cube"`` (the slippery cube; 40 mm unless ``object_size``);
- ``added_mass``: kg added to ``object_mass`` (the paper's 0/100/200/300 g weights);
- ``pad_face``: ``"flat"`` (default: the model's 30 x 27 mm box; its tactile image is the
  pad layer's pressure under the object, see :meth:`HandWorld.tactile_pressure`) or ``"dome"`` (a 20 mm
  sphere with its apex at the face centre: one contact point in the pad's interior, and the
  tactile image is the layer's patch around it, shifted by the layer's shear; see
  :meth:`HandWorld.tactile_pressure`);
- ``gear_friction``: ``"coulomb"`` (default: the model's frictionloss on the finger joints,
  MuJoCo's Coulomb friction) or ``"presliding"`` (the same Coulomb level as a LuGre bristle
  with presliding, ``gear_friction.py``: frictionloss zeroed, the model a pre-step hook), with
  ``presliding_rad`` (theta_p at the joint, default 1 mrad) and ``presliding_damping_ratio``;
- ``pad_stiffness``: N/m of every fingertip's viscoelastic layer along the pad normal (the
  ``<finger>_tip`` slides; default the model's 2000 N/m, what the 9 ms loop of the 1 Mbit/s bus
  is stable on), its damping scaled to keep the model's damping ratio. A stiffer fingertip
  needs a faster loop and a finer ``physics_dt`` (the layer on the 5 g tip: keep
  ``physics_dt * sqrt(k / 0.005 kg)`` near the model's 0.63).
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Iterable, Mapping

import mujoco
import numpy as np

from handbus.errors import ConfigError
from handbus.protocol.tactile_layout import TAXEL_AREA_M2, TAXEL_XY  # noqa: F401

from . import gear_friction
from .pad_layer import (LAYER_SHEAR_TO_NORMAL_STIFFNESS, PAD_LAYER_THICKNESS_M, SLIDING_LOAD,  # noqa: F401 (re-exported)
                        partial_slip_factor, tilt_pressure)
from .tactile_projection import pressure_from_contacts, pressure_from_dome  # noqa: F401
# The hand's geometry records and its tactile images are their own modules; their names
# stay importable from here.
from .hand_geometry import FingerGeometry, HandGeometry, JointDrive
from .hand_pads import PAD_RAY_START_M, _HandPads, winkler_indentation  # noqa: F401
from .world import _OBJ, World, _positive

__all__ = ["HandWorld", "HandGeometry", "JointDrive", "FingerGeometry", "FINGERS", "FINGER_JOINTS",
           "MODEL_NAME"]

#: ``<mujoco model=...>`` of the three-finger hand (how the assembly recognises the model).
MODEL_NAME = "three_finger_hand"
FINGERS = ("thumb", "index", "middle")
#: The joints of a finger, base to tip (FingerKinematics order: abduction, flexion 1-3).
FINGER_JOINTS = ("abd", "flex1", "flex2", "flex3")
OBJECT_SHAPES = ("cylinder", "cube")
#: Pad faces: the model's flat box, or a dome (world option pad_face="dome").
PAD_FACES = ("flat", "dome")
#: Radius of the domed pad face (m), about a fingertip's.
DOME_RADIUS_M = 0.02
#: How long the arm's trajectory interpolator carries a set-point on without a new sample
#: (s): several 9 ms control periods, short enough that a host that stopped leaves the arm
#: where it was going (set_arm_target).
ARM_PLAN_HORIZON_S = 0.05
#: Edge of the slippery cube (m) unless object_size says otherwise.
DEFAULT_CUBE_EDGE_M = 0.04

#: The finger joints with a geared motor (and its gear friction), FINGERS x FINGER_JOINTS.
_GEARED_JOINTS = tuple(f"{f}_{j}" for f in FINGERS for j in FINGER_JOINTS)

_REQUIRED = {
    "joint": ("arm_z", "object") + tuple(f"{f}_{j}" for f in FINGERS for j in FINGER_JOINTS + ("tip",)),
    "site": ("ft_wrist",) + tuple(f"{k}{f}{s}" for f in FINGERS for k, s in
                                  (("ft_", ""), ("pad_", "_surface"), ("", "_base"))),
    "geom": ("object", "wall") + tuple(f"pad_{f}" for f in FINGERS),
    "body": ("object", "wall", "arm", "palm"),
    "actuator": ("arm",) + tuple(f"{f}_{j}" for f in FINGERS for j in FINGER_JOINTS),
    "numeric": ("handbus_encoder_increments",) + tuple(f"handbus_{f}_{j}" for f in FINGERS for j in FINGER_JOINTS),
}
def _key_table(keys: Iterable[str], prefixes: Iterable[str]) -> dict[str, str]:
    return {f"{p}{k}": k for k in keys for p in ("",) + tuple(prefixes)}


_PAD_OF = _key_table(FINGERS, ("pad_", "tactile_", "tip_"))
_FT_OF = _key_table(FINGERS + ("wrist",), ("ft_",))


class HandWorld(_HandPads, World):
    """The three-finger hand in MuJoCo. Build with :meth:`from_file` or :meth:`packaged`."""

    _pad_keys = FINGERS
    _ft_keys = FINGERS + ("wrist",)

    @staticmethod
    def _pad_key(name: str) -> str:
        key = _PAD_OF.get(name) if isinstance(name, str) else None
        if key is None:
            raise ConfigError(f"unknown pad {name!r}: use one of {', '.join(FINGERS)} (or pad_/tactile_ prefixed)")
        return key

    @staticmethod
    def _ft_key(name: str) -> str:
        key = _FT_OF.get(name) if isinstance(name, str) else None
        if key is None:
            raise ConfigError(f"unknown F/T site {name!r}: use one of "
                              f"{', '.join('ft_' + k for k in FINGERS + ('wrist',))}")
        return key

    # ------------------------------------------------------------------ construction
    def __init__(self, model: mujoco.MjModel, **kw) -> None:
        super().__init__(model, **kw)
        # world option gear_friction="presliding": the model carries its settings (SPEC_NUMERIC)
        self._gear_friction = gear_friction.PreslidingGearFriction.from_model(model, _GEARED_JOINTS,
                                                                              where=str(self._path))
        if self._gear_friction is not None:
            self._gear_friction.install(self)
        self.add_pre_step(HandWorld._interpolate_arm)      # the arm's trajectory interpolator

    @property
    def gear_friction(self) -> "gear_friction.PreslidingGearFriction | None":
        """The presliding gear friction of the finger joints (None: MuJoCo's frictionloss)."""
        return self._gear_friction

    @classmethod
    def packaged(cls, **kw) -> "HandWorld":
        """The packaged model (``handbus/firmware_sim/models/three_finger_hand.xml``)."""
        res = resources.files("handbus.firmware_sim").joinpath("models", "three_finger_hand.xml")
        with resources.as_file(res) as path:
            return cls.from_file(path, **kw)

    @classmethod
    def _edit_spec(cls, spec, where: str, object_mass: float, options: dict) -> float:
        options = dict(options)
        shape = options.pop("object_shape", "cylinder")
        added = options.pop("added_mass", 0.0)
        pad_face = options.pop("pad_face", "flat")
        pad_stiffness = options.pop("pad_stiffness", None)
        presliding = gear_friction.parse_options(options, where)
        if options:
            raise ConfigError(f"{where}: unknown world option(s) {', '.join(sorted(options))} "
                              f"(the three-finger hand takes object_shape, added_mass, pad_face, pad_stiffness, "
                              f"gear_friction, presliding_rad, presliding_damping_ratio)")
        if pad_stiffness is not None:
            _set_pad_stiffness(spec, pad_stiffness, where)
        if presliding is not None:
            gear_friction.configure_spec(spec, _GEARED_JOINTS, presliding, where)
        if pad_face not in PAD_FACES:
            raise ConfigError(f"{where}: pad_face must be one of {', '.join(PAD_FACES)}, got {pad_face!r}")
        if pad_face == "dome":
            for f in FINGERS:
                pad = spec.geom(f"pad_{f}")
                face = spec.site(f"pad_{f}_surface")
                # the sphere's apex on the flat face's centre: its centre DOME_RADIUS_M behind
                # it, along the pad normal (the site's z, out of the pad: -z of the tip frame)
                pad.type = mujoco.mjtGeom.mjGEOM_SPHERE
                pad.size = [DOME_RADIUS_M, 0.0, 0.0]
                pad.pos = [float(face.pos[0]), float(face.pos[1]), float(face.pos[2]) + DOME_RADIUS_M]
        if shape not in OBJECT_SHAPES:
            raise ConfigError(f"{where}: object_shape must be one of {', '.join(OBJECT_SHAPES)}, got {shape!r}")
        if isinstance(added, bool) or not isinstance(added, (int, float)) or not math.isfinite(added) or added < 0:
            raise ConfigError(f"{where}: added_mass must be a finite number of kg >= 0, got {added!r}")
        if shape == "cube":
            body, geom = spec.body("object"), spec.geom("object")
            half = DEFAULT_CUBE_EDGE_M / 2.0
            geom.type = mujoco.mjtGeom.mjGEOM_BOX
            geom.size = [half, half, half]
            body.pos[2] = half                      # standing on the table (top face z = 0)
        return object_mass + float(added)

    def _bind_names(self) -> None:
        m = self.model
        missing = [f"{kind} {name!r}" for kind, names in _REQUIRED.items() for name in names
                   if mujoco.mj_name2id(m, _OBJ[kind], name) < 0]
        if missing:
            raise ConfigError(f"{self._path}: not a three-finger-hand model, missing " + ", ".join(missing))
        self._bind_common()
        absent = [f"{f}_{j}" for f in FINGERS for j in FINGER_JOINTS if f"{f}_{j}" not in self._torque_ctrl]
        if absent:
            raise ConfigError(f"{self._path}: joints {', '.join(absent)} need a <motor> actuator of "
                              f"the same name, gear 1")
        arm_act = self._id("actuator", "arm")
        if m.actuator_ctrlnum[arm_act] != 3:
            raise ConfigError(f"{self._path}: actuator 'arm' must be a pid with input='pos vel ff'")
        self._arm_ctrl = int(m.actuator_ctrladr[arm_act])
        self._arm_body = self._id("body", "arm")
        arm_joint = self._id("joint", "arm_z")
        self._arm_qadr, self._arm_dadr = int(m.jnt_qposadr[arm_joint]), int(m.jnt_dofadr[arm_joint])
        wall = self._id("body", "wall")
        if m.body_mocapid[wall] < 0:
            raise ConfigError(f"{self._path}: body 'wall' must be a mocap body")
        self._wall_mocap = int(m.body_mocapid[wall])
        self._wall_geom = self._id("geom", "wall")

    def _numeric_vector(self, name: str) -> np.ndarray:
        i = self._id("numeric", name)
        a, n = int(self.model.numeric_adr[i]), int(self.model.numeric_size[i])
        return np.array(self.model.numeric_data[a:a + n], dtype=float)

    def _compute_geometry(self) -> HandGeometry:
        m = self.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        encoder = int(self._numeric("handbus_encoder_increments"))
        joints: dict[str, JointDrive] = {}
        for f in FINGERS:
            for j in FINGER_JOINTS:
                name = f"{f}_{j}"
                values = self._numeric_vector(f"handbus_{name}")
                if values.size != 5 or np.any(values <= 0):
                    raise ConfigError(f"{self._path}: numeric handbus_{name} needs 5 positive values (gear ratio, "
                                      f"rotor inertia, back-EMF damping, starting torque, torque constant)")
                gear, rotor, damping, starting, kt = values.tolist()
                jid = self._joint[name]
                dof = int(m.jnt_dofadr[jid])
                if not math.isclose(float(m.dof_armature[dof]), rotor * gear * gear, rel_tol=1e-4):
                    raise ConfigError(f"{self._path}: joint {name!r} armature {m.dof_armature[dof]:g} is not rotor "
                                      f"inertia x gear ratio^2 = {rotor * gear * gear:g}")
                joints[name] = JointDrive(name, gear, rotor, damping, starting, kt, float(M[dof, dof]), encoder)
        fingers = {}
        for f in FINGERS:
            site = self._id("site", f"{f}_base")
            body_of = lambda j: int(m.jnt_bodyid[self._joint[f"{f}_{j}"]])  # noqa: E731
            lengths = (float(np.linalg.norm(m.body_pos[body_of("flex2")])),
                       float(np.linalg.norm(m.body_pos[body_of("flex3")])))
            tip_body = int(m.jnt_bodyid[self._joint[f"{f}_tip"]])
            tip_offset = np.array(m.body_pos[tip_body], dtype=float)       # in the distal frame
            pad_face = tip_offset + np.array(m.site_pos[self._pad_site[f]], dtype=float)
            sensor = tip_offset + np.array(m.site_pos[self._ft_site[f]], dtype=float)
            tip_joint = self._joint[f"{f}_tip"]
            fingers[f] = FingerGeometry(
                finger=f, joints=tuple(f"{f}_{j}" for j in FINGER_JOINTS),
                base_position=d.site_xpos[site].copy(), base_rotation=d.site_xmat[site].reshape(3, 3).copy(),
                link_lengths=(lengths[0], lengths[1], float(pad_face[0])),
                tip_p_sensor=sensor - pad_face,
                pad_stiffness=float(m.jnt_stiffness[tip_joint]),
                pad_damping=float(m.dof_damping[int(m.jnt_dofadr[tip_joint])]),
                pad_mass=float(m.body_subtreemass[tip_body]))
        palm = self._id("body", "palm")
        return HandGeometry(joints, fingers, d.site_xpos[self._ft_site["wrist"]].copy(),
                            float(m.body_subtreemass[palm]))

    # ------------------------------------------------------------------ the hand
    def grasp_geometry(self) -> HandGeometry:
        """The hand's drive trains and finger geometry (`hand_geometry`)."""
        return self._geometry

    def hand_geometry(self) -> HandGeometry:
        return self._geometry

    def joint_drive(self, joint: str) -> JointDrive:
        """Drive-train constants of one finger joint (what a servo amp needs to emulate it)."""
        drive = self._geometry.joints.get(joint)
        if drive is None:
            raise ConfigError(f"{self._path.name}: {joint!r} is not a finger joint; joints: "
                              f"{', '.join(self._geometry.joints)}")
        return drive

    def set_joint_positions(self, positions: Mapping[str, float]) -> None:
        """Teleport finger joints (test and scenario helper): each named joint at its angle
        (rad), at rest; the fingertip layers relaxed. The servo amps count from power-on, so
        do this before the emulator starts (their encoders read the pose as zero otherwise)."""
        with self._lock:
            m, d = self.model, self.data
            for name, q in positions.items():
                v = float(q)
                if not math.isfinite(v):
                    raise ValueError(f"joint position for {name!r} must be finite, got {q!r}")
                j = self._joint_id(name)
                d.qpos[m.jnt_qposadr[j]] = v
                d.qvel[m.jnt_dofadr[j]] = 0.0
            for f in FINGERS:
                j = self._joint[f"{f}_tip"]
                d.qpos[m.jnt_qposadr[j]] = 0.0
                d.qvel[m.jnt_dofadr[j]] = 0.0
            if self._gear_friction is not None:
                self._gear_friction.reset()              # the gears' bristles relax with the teleport
            self._teleported()
    def reset(self) -> None:
        m = self.model
        for f in FINGERS:               # a domed pad's layer disc resists twisting (friction.py)
            g = self._pad_geom[f]
            if int(m.geom_type[g]) == mujoco.mjtGeom.mjGEOM_SPHERE:
                tip = self._joint[f"{f}_tip"]
                self._pads[f].dome = (float(m.geom_size[g, 0]), float(m.jnt_stiffness[tip]))
        with self._lock:
            super().reset()
            self._arm_plan = None                      # the arm holds its reset set-point (0)
            self._arm_move = None
            friction = self.__dict__.get("_gear_friction")      # None while World.__init__ resets
            if friction is not None:
                friction.reset()

    # ------------------------------------------------------------------ the arm
    def set_arm_target(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        """Set-point of the manipulator's vertical slide (m, m/s, m/s^2; up positive, 0 =
        home): kp 1e6 N/m, kv 2000 N s/m, acceleration feed-forward times the arm's subtree
        mass (the hand included), the arm's own weight compensated.

        The manipulator has its own trajectory interpolator: from this call on, the set-point
        moves on with ``velocity`` and ``acceleration`` every physics substep (for at most
        ``ARM_PLAN_HORIZON_S``, then it holds where it got to), so a host that gives one
        sample per control period drives a smooth motion. Why: the stiff servo turned a 9 ms
        staircase of positions into a jerk of the hand every period (about 70 m/s^2 at the
        tactile lift's 8 mm/s), and the pads' friction slipped to mu N and back within each
        period; the tactile images, taken at 38.8 Hz, sampled that cycle at drifting phases
        and read millimetres of centre-of-pressure motion while the object was held."""
        p, v, a = float(position), float(velocity), float(acceleration)
        if not (math.isfinite(p) and math.isfinite(v) and math.isfinite(a)):
            raise ValueError(f"arm target must be finite, got {(position, velocity, acceleration)!r}")
        with self._lock:
            self._arm_move = None
            self._arm_plan = (p, v, a, self.time)
            self._set_arm_ctrl(p, v, a)

    def move_arm(self, height: float, duration: float) -> float:
        """The manipulator's own move, for a host that does not drive the arm every period
        (hand-daemon's ``sim_arm``): from its present set-point to ``height`` (m above home)
        on a cosine velocity profile over ``duration`` (s), every physics substep. Returns the
        simulated time the move ends."""
        height, duration = float(height), float(duration)
        if not (math.isfinite(height) and math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"arm move: height must be finite and duration > 0, got {height!r}, {duration!r}")
        with self._lock:
            start = float(self._ctrl[self._arm_ctrl])
            self._arm_plan = None
            self._arm_move = (start, height - start, self.time, duration)
            return self.time + duration

    def _set_arm_ctrl(self, p: float, v: float, a: float) -> None:
        c = self._arm_ctrl
        self._ctrl[c] = p
        self._ctrl[c + 1] = v
        self._ctrl[c + 2] = a * float(self._body_subtreemass[self._arm_body])
        self._fresh = False

    def _interpolate_arm(self, dt: float) -> None:
        """Pre-step hook: the set-point of the last :meth:`set_arm_target` moved on to now, or
        of :meth:`move_arm`."""
        if self._arm_move is not None:
            start, span, since, duration = self._arm_move
            p, v, a = cosine_move(self.time - since, duration, span)
            self._set_arm_ctrl(start + p, v, a)
            return
        if self._arm_plan is None:
            return
        p, v, a, since = self._arm_plan
        elapsed = self.time - since
        tau = min(elapsed, ARM_PLAN_HORIZON_S)
        position = p + v * tau + 0.5 * a * tau * tau
        if elapsed > ARM_PLAN_HORIZON_S:               # no new sample: hold, do not run away
            self._set_arm_ctrl(position, 0.0, 0.0)
        else:
            self._set_arm_ctrl(position, v + a * tau, a)

    def arm_position(self) -> float:
        with self._lock:
            return float(self._qpos[self._arm_qadr])

    def arm_velocity(self) -> float:
        with self._lock:
            return float(self._qvel[self._arm_dadr])

    # ------------------------------------------------------------------ the wall
    def place_wall(self, position: Iterable[float], normal: Iterable[float] = (1.0, 0.0, 0.0)) -> None:
        """Put the wall plate's centre at ``position`` (m, world); ``normal`` is the unit
        normal of the face the fingertip touches, pointing out of the wall toward the
        fingertip (world). The plate is 4 mm thick, 30 x 30 mm, so that face is at
        position + 2 mm * normal. Until placed (and after reset) the wall is parked out of
        reach. Its contact with the pads is frictionless (it is pushed along its normal)."""
        pos = np.asarray(list(position), dtype=float)
        n = np.asarray(list(normal), dtype=float)
        if pos.shape != (3,) or n.shape != (3,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(n))):
            raise ValueError(f"wall pose needs 3 finite coordinates and a normal of 3, got {position!r}, {normal!r}")
        length = float(np.linalg.norm(n))
        if length <= 0.0:
            raise ValueError("wall normal must not be zero")
        n = n / length
        quat = np.zeros(4)
        mujoco.mju_quatZ2Vec(quat, n)                           # z onto the normal ...
        turn = np.array([math.cos(-math.pi / 4), 0.0, math.sin(-math.pi / 4), 0.0])
        mujoco.mju_mulQuat(quat, quat.copy(), turn)             # ... then x onto it
        with self._lock:
            self.data.mocap_pos[self._wall_mocap] = pos
            self.data.mocap_quat[self._wall_mocap] = quat
            self._teleported()

    def wall_half_thickness(self) -> float:
        return float(self.model.geom_size[self._wall_geom, 0])

    # ------------------------------------------------------------------ not on this rig
    def _absent(self, what: str, instead: str):
        raise ConfigError(f"the three-finger hand has no {what}: {instead}")

    def set_table_target(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        self._absent("ball-screw table", "its table is fixed; lift the hand with set_arm_target")

    def table_position(self) -> float:
        self._absent("ball-screw table", "its table is fixed at z = 0; see arm_position")

    def table_velocity(self) -> float:
        self._absent("ball-screw table", "its table is fixed; see arm_velocity")

    def set_motor_angle(self, theta: float) -> None:
        self._absent("gripper motor", "teleport finger joints with set_joint_positions")

    def min_grasp_force(self) -> float:
        self._absent("two-finger grasp", "the minimum grasp force depends on the finger forces' balance")

    def __repr__(self) -> str:
        return (f"HandWorld({self._path.name}, t={self.time:.4f} s, dt={self._dt}, "
                f"object {self.object_mass:g} kg mu {self.object_friction:g})")
def cosine_move(t: float, duration: float, distance: float) -> tuple[float, float, float]:
    """A move of ``distance`` over ``duration`` with a cosine velocity profile (the third
    paper's lift): (position, velocity, acceleration) ``t`` after its start."""
    s = t / duration
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return distance, 0.0, 0.0
    w = math.pi / duration
    return (0.5 * distance * (1.0 - math.cos(math.pi * s)), 0.5 * distance * w * math.sin(math.pi * s),
            0.5 * distance * w * w * math.cos(math.pi * s))


def world_class_for(path: str | Path) -> type[World]:
    """The World class of a model file, by its ``<mujoco model=...>`` name."""
    try:
        name = mujoco.MjSpec.from_file(str(path)).modelname
    except Exception:
        return World          # World.from_file reports the broken file
    return HandWorld if name == MODEL_NAME else World


def _set_pad_stiffness(spec, stiffness, where: str) -> None:
    """Every fingertip layer (the ``<finger>_tip`` slide) at ``stiffness`` N/m, its damping
    scaled by sqrt(k / k_model): the same tip mass, so the same damping ratio."""
    stiffness = _positive("pad_stiffness", stiffness, where)
    for f in FINGERS:
        joint = spec.joint(f"{f}_tip")
        k, c = joint.stiffness.copy(), joint.damping.copy()
        c[0] *= math.sqrt(stiffness / float(k[0]))
        k[0] = stiffness
        joint.stiffness, joint.damping = k, c
