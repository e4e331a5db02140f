"""The MuJoCo world of the third paper's three-finger hand (models/three_finger_hand.xml).

Three fingers (thumb, index, middle) x four joints (``<finger>_abd``, ``_flex1..3``), each
joint a geared DC motor the servo-amp emulators drive through ``set_joint_torque``; an F/T
site per fingertip and one at the wrist; a tactile pad per fingertip; the grasped object
(a 52 g cylinder, or a cube); a wall (mocap plate) for the pushing-wall experiment; the
manipulator's flange on a vertical slide (``set_arm_target``), which lifts the hand.

It is a :class:`World` (same stepping, time, hooks, joints, object, pad friction, tactile
images and F/T readings, tested on the reference rig) with its own names: the reference
rig's gripper motor and ball-screw table do not exist here, and their methods say so.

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
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Iterable, Mapping

import mujoco
import numpy as np

from handbus.errors import ConfigError
from handbus.protocol.tactile_layout import TAXEL_AREA_M2, TAXEL_XY

from . import gear_friction
from .tactile_projection import pressure_from_contacts, pressure_from_dome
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
#: Shear over normal stiffness of the fingertip's viscoelastic layer: a thin bonded layer of
#: a nearly incompressible elastomer is confined in compression and free in shear, so it is
#: several times softer in shear (shape factor; 1/10 assumed: 5 mm/N against the slide's
#: 0.5 mm/N along the normal).
LAYER_SHEAR_TO_NORMAL_STIFFNESS = 0.1
#: A pad whose friction is at this share of mu N is sliding (the bristle model clips at 1).
SLIDING_LOAD = 0.999
#: How long the arm's trajectory interpolator carries a set-point on without a new sample
#: (s): several 9 ms control periods, short enough that a host that stopped leaves the arm
#: where it was going (set_arm_target).
ARM_PLAN_HORIZON_S = 0.05
#: Thickness of a flat pad's elastic layer over the taxels (m): the friction on its face
#: tips the taxels' pressure by thickness x tangential / normal force. Assumed: the 4 mm of
#: fingertip between the pad face and the F/T origin (pad and carrier, Fig. 8b's
#: viscoelastic media); 2 mm made the slip of a 352 g cylinder at lift-off too faint for
#: eqs. 16-17 to catch it within 5 mm.
PAD_LAYER_THICKNESS_M = 0.004
#: Where the taxel rays onto the object start, behind the pad face (m): deeper than any
#: penetration of the stiff contact, so an object pressing into the face is still ahead.
PAD_RAY_START_M = 0.005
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


@dataclass(frozen=True)
class JointDrive:
    """One joint's drive train (SI). Motor-side quantities refer to the motor shaft."""

    joint: str
    gear_ratio: float            # motor revolutions per joint revolution (Table I: 94..188)
    rotor_inertia: float         # kg m^2, motor side (chosen)
    back_emf_damping: float      # N m s/rad, motor side (Kt^2/R)
    starting_torque: float       # N m, motor side (Table I: 8.7e-3 or 5.6e-3)
    torque_constant: float       # N m/A
    joint_inertia: float         # kg m^2, joint side, at the home pose: armature + links (M diagonal)
    encoder_increments: int      # per motor revolution (Table I: 16000)

    @property
    def motor_side_inertia(self) -> float:
        """joint_inertia / N^2: what the motor shaft sees (kg m^2)."""
        return self.joint_inertia / self.gear_ratio ** 2

    @property
    def joint_torque_limit(self) -> float:
        """starting torque x gear ratio (N m at the joint, ideal gear)."""
        return self.starting_torque * self.gear_ratio


@dataclass(frozen=True)
class FingerGeometry:
    """Where a finger is, for handbus.controllers.laws.paper3_kinematics (world frame, arm at home)."""

    finger: str
    joints: tuple[str, ...]          # abd, flex1, flex2, flex3 joint names
    base_position: np.ndarray        # (3,) m: the universal joint (abduction x flexion 1)
    base_rotation: np.ndarray        # (3, 3): finger base axes as columns
    link_lengths: tuple[float, float, float]  # m: proximal, middle, distal (to the pad face)
    tip_p_sensor: np.ndarray         # (3,) m: F/T origin in the fingertip frame
    pad_stiffness: float             # N/m, the viscoelastic layer along the pad normal
    pad_damping: float               # N s/m
    pad_mass: float                  # kg on the layer (the pad carrier: the layer's spring-mass)

    def layer_step_phase(self, physics_dt: float) -> float:
        """omega h of the layer's spring-mass at ``physics_dt``: the model's 2000 N/m on 5 g
        at 1 ms is 0.63; the explicit spring is well resolved below about that."""
        return physics_dt * math.sqrt(self.pad_stiffness / self.pad_mass)


@dataclass(frozen=True)
class HandGeometry:
    joints: dict[str, JointDrive]
    fingers: dict[str, FingerGeometry]
    wrist_position: np.ndarray       # (3,) m, F/T site ft_wrist, arm at home
    hand_mass: float                 # kg below the wrist sensor (palm + fingers)


def _key_table(keys: Iterable[str], prefixes: Iterable[str]) -> dict[str, str]:
    return {f"{p}{k}": k for k in keys for p in ("",) + tuple(prefixes)}


_PAD_OF = _key_table(FINGERS, ("pad_", "tactile_", "tip_"))
_FT_OF = _key_table(FINGERS + ("wrist",), ("ft_",))


class HandWorld(World):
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

    # ------------------------------------------------------------------ the tactile pads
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

    def _layer_shear(self, s: str) -> np.ndarray:
        """How far (m, pad frame) the layer's shear carries the pressure it passes to the taxels:
        the friction bristle's elastic force over the layer's shear stiffness, times the
        partial-slip factor, plus the stick-slip drag while the pad slides (see
        :meth:`tactile_pressure`)."""
        normal_stiffness = self._geometry.fingers[s].pad_stiffness
        layer_stiffness = normal_stiffness * LAYER_SHEAR_TO_NORMAL_STIFFNESS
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
        layer_force = shear * self._geometry.fingers[s].pad_stiffness * LAYER_SHEAR_TO_NORMAL_STIFFNESS
        return tilt_pressure(pressure, PAD_LAYER_THICKNESS_M * layer_force / total)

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
            friction = self.__dict__.get("_gear_friction")      # None while World.__init__ resets
            if friction is not None:
                friction.reset()

    def mark_slip_reference(self) -> None:
        super().mark_slip_reference()
        self.__dict__.pop("_layer_drag_state", None)     # the layer's stick-slip restarts with it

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
            self._arm_plan = (p, v, a, self.time)
            self._set_arm_ctrl(p, v, a)

    def _set_arm_ctrl(self, p: float, v: float, a: float) -> None:
        c = self._arm_ctrl
        self._ctrl[c] = p
        self._ctrl[c + 1] = v
        self._ctrl[c + 2] = a * float(self._body_subtreemass[self._arm_body])
        self._fresh = False

    def _interpolate_arm(self, dt: float) -> None:
        """Pre-step hook: the set-point of the last :meth:`set_arm_target` moved on to now."""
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


def partial_slip_factor(load: float) -> float:
    """Tangential compliance of a Hertzian contact relative to its initial one at ``load`` =
    tangential force / (mu x normal force) (Mindlin-Cattaneo: the displacement is
    3 mu N / (16 G a) (1 - (1 - load)^(2/3)), the initial stiffness 8 G a): 1 at no load,
    rising to 1.5 at the onset of gross slip (load >= 1)."""
    x = min(max(float(load), 0.0), 1.0)
    if x < 1e-6:
        return 1.0
    return 1.5 * (1.0 - (1.0 - x) ** (2.0 / 3.0)) / x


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
