"""The receiving hand of the hand-over rig: a person taking the object from the robot.

The second paper's robot experiment (section 5, Fig. 7) hands an object from the robot's
gripper to a person. In the emulator that person is this world-side actor on the hand-over
model (models/handover_rig.xml): not a CAN node, nothing on the bus knows it exists, so the
robot learns of it only as a real robot would, through what its own sensors feel. It drives
the model's receiver joints through the World's public API (joint state in, joint forces
out) from a pre-step hook, so it acts at every physics substep as a hand would, whatever the
control period on the bus.

What it does, scripted like a human's grasp (the second paper, section 3: the receiver moves
to contact the object, then "the grasp forces of them are controlled by the weights of the
object which are felt"; and the grip-load coupling of human grasping):

1. idle: the fingers are held open, the arm holds its height -- the hand is there but does
   not touch;
2. approach (from :meth:`ReceiverHand.start`): the thumb and finger close toward the object
   (the person sees where it is), slowing for the last millimetres, their force limited to
   a light touch force, until a pad feels the object;
3. grasp: after a human reaction time the grip force rises along a minimum-jerk profile
   from the touch force to its final value, and never stays below ``margin`` times what the
   load the fingers feel needs (grip-load coupling: grip rises with the load, ahead of slip);
   with the grip the arm lifts gently, a small scripted load force (a share of the weight,
   never more than the grip holds with its margin): what the giver feels as "variations in
   weight of the object as the receiver contacts the object". Beyond that the arm holds its
   height (a stiffness and a damping) and carries the load its fingers feel (load
   compensation: a person holding an object keeps it where it is), so the rest of the weight
   comes to the receiver only as the giver lets it go.

The person's fingertip friction (mu 0.5, the second paper's Fig. 3) is MuJoCo's contact
friction on the receiver's pads (handover_rig.xml says why not friction.py's bristles).
What the receiver feels (its grasp force N and the part of the weight its pads carry F, the
paper's N4 and F4) is ground truth read from the contacts: :meth:`ReceiverHand.forces`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import mujoco
import numpy as np

from handbus.errors import ConfigError

from .world import World

__all__ = ["ReceiverHand", "ReceiverProfile", "ReceiverForces", "ReceiverPhase", "minimum_jerk",
           "HUMAN_FINGERTIP_MU", "GRIP_MARGIN", "LIFT_SHARE"]

#: The human fingertip's friction coefficient on the object (second paper, Fig. 3).
HUMAN_FINGERTIP_MU = 0.5
#: Final grip over the least that holds the weight: people grip 10-40 % above it (fifth paper).
GRIP_MARGIN = 1.4
#: The share of the weight the arm lifts on purpose as it takes hold (ours: the paper says the
#: giver feels the weight change; 0.25 of 0.2 kg is 0.25 N per giver finger, 2.5 x the
#: robot's detection threshold).
LIFT_SHARE = 0.25
GRAVITY = 9.81

#: The model's names for the receiver (handover_rig.xml).
ARM_JOINT = "receiver_z"
FINGER_JOINTS = ("receiver_a", "receiver_b")
PAD_GEOMS = ("receiver_pad_a", "receiver_pad_b")
PAD_SITES = ("receiver_pad_a_surface", "receiver_pad_b_surface")

#: Finger position servo while idle and approaching: 200 N/m, 4 N s/m (a 20 g finger,
#: well damped), its force clipped to the touch force so the touch is light.
FINGER_KP = 200.0
FINGER_KD = 4.0
#: The approach slows to touch_speed this far (m) before where the object's face is.
SLOW_ZONE = 0.004
#: The grip-load coupling feels the load through a first-order lag of this (s): skin and
#: reflex, a person's grip answers a load in some tens of ms.
COUPLING_LAG_S = 0.03
#: Damping on the fingers while they squeeze (N s/m): keeps the force-controlled pinch quiet
#: against the soft fingertip contact without taking from the static grip.
FINGER_SQUEEZE_DAMPING = 2.0


def minimum_jerk(tau: float) -> float:
    """The minimum-jerk rise from 0 at tau <= 0 to 1 at tau >= 1 (a reaching human's profile)."""
    if tau <= 0.0:
        return 0.0
    if tau >= 1.0:
        return 1.0
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _positive(name: str, value: float, unit: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"receiver profile: {name} must be a positive number of {unit}, got {value!r}")
    return v


def _non_negative(name: str, value: float, unit: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"receiver profile: {name} must be a finite number >= 0 {unit}, got {value!r}")
    return v


@dataclass(frozen=True)
class ReceiverProfile:
    """The person's scripted grasp, SI units; forces per finger except the arm's lift."""

    grip_force: float                 # N per finger, the final grasp force
    lift_force: float                 # N upward, the arm's deliberate lift as it takes hold
    margin: float = GRIP_MARGIN       # grip >= margin x felt load / mu (grip-load coupling)
    approach_speed: float = 0.1       # m/s of each finger toward the object
    touch_speed: float = 0.01         # m/s over the last SLOW_ZONE
    touch_force: float = 0.3          # N per finger at first contact
    reaction_s: float = 0.1           # touch felt -> grip and lift start rising (reflex latency)
    grip_rise_s: float = 0.6          # grip from touch force to grip_force
    lift_rise_s: float = 0.2          # lift from 0 to lift_force
    arm_stiffness: float = 1500.0     # N/m of the arm around its start height
    arm_damping: float = 60.0         # N s/m (about critical with hand and object, 0.5 kg)
    contact_threshold: float = 0.05   # N of pad normal force that is a touch

    def __post_init__(self) -> None:
        _positive("grip_force", self.grip_force, "N")
        _non_negative("lift_force", self.lift_force, "N")
        if not math.isfinite(self.margin) or self.margin < 1.0:
            raise ValueError(f"receiver profile: margin must be >= 1 (a grip that holds the load), got {self.margin!r}")
        _positive("approach_speed", self.approach_speed, "m/s")
        _positive("touch_speed", self.touch_speed, "m/s")
        _positive("touch_force", self.touch_force, "N")
        _non_negative("reaction_s", self.reaction_s, "s")
        _positive("grip_rise_s", self.grip_rise_s, "s")
        _positive("lift_rise_s", self.lift_rise_s, "s")
        _positive("arm_stiffness", self.arm_stiffness, "N/m")
        _non_negative("arm_damping", self.arm_damping, "N s/m")
        _positive("contact_threshold", self.contact_threshold, "N")
        if self.touch_force > self.grip_force:
            raise ValueError(f"receiver profile: touch_force {self.touch_force:g} N must not exceed "
                             f"grip_force {self.grip_force:g} N")

    @classmethod
    def for_object(cls, mass: float, mu: float = HUMAN_FINGERTIP_MU, margin: float = GRIP_MARGIN,
                   lift_share: float = LIFT_SHARE, **timing) -> "ReceiverProfile":
        """A person taking an object of ``mass`` kg with fingertip friction ``mu``: final grip
        ``margin`` x m g / (2 mu) per finger, lifting ``lift_share`` of the weight."""
        mass = _positive("mass", mass, "kg")
        mu = _positive("mu", mu, "(friction coefficient)")
        if not 0.0 <= lift_share <= 1.0:
            raise ValueError(f"receiver profile: lift_share must be within 0..1, got {lift_share!r}")
        weight = mass * GRAVITY
        return cls(grip_force=margin * weight / (2.0 * mu), lift_force=lift_share * weight, margin=margin,
                   **timing)

    def grip_at(self, since_touch: float, felt_load: float = 0.0, mu: float = HUMAN_FINGERTIP_MU) -> float:
        """Grasp force per finger (N) ``since_touch`` s after the touch was felt, with
        ``felt_load`` N per finger on the pads of friction ``mu``: the scripted rise, or
        the coupling's margin x felt_load / mu where that is more."""
        s = minimum_jerk((since_touch - self.reaction_s) / self.grip_rise_s)
        scripted = self.touch_force + (self.grip_force - self.touch_force) * s
        return max(scripted, self.margin * max(felt_load, 0.0) / mu)

    def lift_at(self, since_touch: float) -> float:
        """The arm's deliberate upward force (N) ``since_touch`` s after the touch was felt."""
        return self.lift_force * minimum_jerk((since_touch - self.reaction_s) / self.lift_rise_s)

    @property
    def settled_s(self) -> float:
        """From the touch until the scripted grip and lift have reached their final values."""
        return self.reaction_s + max(self.grip_rise_s, self.lift_rise_s)


class ReceiverPhase(str, Enum):
    IDLE = "idle"
    APPROACHING = "approaching"
    GRASPING = "grasping"


class ReceiverForces(NamedTuple):
    """Ground truth of the receiver's pads on the object (both pads, a and b)."""

    normal: tuple[float, float]       # N, grasp force of each pad
    load: tuple[float, float]         # N, upward friction force of each pad on the object

    @property
    def grasp_per_finger(self) -> float:      # the paper's N4
        return 0.5 * (self.normal[0] + self.normal[1])

    @property
    def load_per_finger(self) -> float:       # the paper's F4
        return 0.5 * (self.load[0] + self.load[1])

    @property
    def total_load(self) -> float:
        return self.load[0] + self.load[1]


class ReceiverHand:
    """Drives the receiver of ``world`` (a handover_rig.xml model) through ``profile``.

    Attaches itself as a pre-step hook on construction (the fingers are held open from then
    on); :meth:`start` begins the approach; :meth:`detach` removes the hook. The state it
    reports (phase, times, commands) is written on the thread stepping the world; read it
    between steps (lock-step) or under ``world.lock``.
    """

    def __init__(self, world: World, profile: ReceiverProfile) -> None:
        m = world.model
        missing = [f"{kind} {name!r}" for kind, names, obj in
                   (("joint", (ARM_JOINT, *FINGER_JOINTS), mujoco.mjtObj.mjOBJ_JOINT),
                    ("geom", PAD_GEOMS, mujoco.mjtObj.mjOBJ_GEOM),
                    ("site", PAD_SITES, mujoco.mjtObj.mjOBJ_SITE))
                   for name in names if mujoco.mj_name2id(m, obj, name) < 0]
        if missing:
            raise ConfigError(f"{world.path.name}: no receiving hand in this model (missing "
                              f"{', '.join(missing)}); the hand-over rig's model is handover_rig.xml")
        self.world = world
        self.profile = profile
        self._pads = tuple(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in PAD_GEOMS)
        self._pad_sites = tuple(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, g) for g in PAD_SITES)
        self._object_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        self._f6 = np.zeros(6)
        with world.lock:
            self._arm_home = float(world.joint_position(ARM_JOINT))
            self._finger_home = float(world.joint_position(FINGER_JOINTS[0]))
        self.phase = ReceiverPhase.IDLE
        self.started_at = math.nan        # world time the approach began
        self.touched_at = math.nan        # world time a pad first felt the object
        self.grip_command = 0.0           # N per finger, what the fingers push with now
        self.lift_command = 0.0           # N, the arm's deliberate lift now
        self.felt_load = 0.0              # N per finger, the load the fingers feel (lagged)
        self.arm_command = 0.0            # N, the arm's load force now (lift or the felt load)
        self._target = self._finger_home
        self._contact_at = math.inf       # finger position where the pads reach the object
        world.add_pre_step(self._pre_step)

    @property
    def mu(self) -> float:
        """The receiver's fingertip friction coefficient (the model's pad friction)."""
        return float(self.world.model.geom_friction[self._pads[0], 0])

    def start(self) -> None:
        """Begin the approach now (world time)."""
        w = self.world
        with w.lock:
            if self.phase is not ReceiverPhase.IDLE:
                raise RuntimeError(f"the receiver has already started ({self.phase.value})")
            self.phase = ReceiverPhase.APPROACHING
            self.started_at = w.time
            self._target = float(w.joint_position(FINGER_JOINTS[0]))
            self._contact_at = self._target + self._gap()

    def _gap(self) -> float:
        """Distance (m) from the pads' faces to the object's faces along the pinch (the
        person sees the object): the smaller of the two, from the geometry now."""
        w = self.world
        obj = w.object_position()
        half = float(w.model.geom_size[self._object_geom, 1])
        w.fingertip_position("left")                     # brings derived quantities up to date
        d = w.data
        gaps = []
        for site in self._pad_sites:
            y = float(d.site_xpos[site, 1])
            gaps.append(abs(y - obj[1]) - half)
        return max(0.0, min(gaps))

    def detach(self) -> None:
        """Stop driving the receiver (its joints get no more forces from here)."""
        with self.world.lock:
            try:
                self.world.remove_pre_step(self._pre_step)
            except ValueError:
                return                                   # already detached
            for joint in (ARM_JOINT, *FINGER_JOINTS):
                self.world.set_joint_torque(joint, 0.0)

    # -- the hook ------------------------------------------------------------------------
    def _contact_forces(self, *, with_load: bool) -> tuple[list[float], list[float]]:
        """Each pad's normal force and upward friction on the object (N) from the contacts
        of the last constraint solve (the load only ``with_load``: it costs a contact-force
        extraction per contact)."""
        m, d = self.world.model, self.world.data
        o = self._object_geom
        normal = [0.0, 0.0]
        load = [0.0, 0.0]
        con = d.contact
        for k in range(d.ncon):
            g1, g2, adr = int(con.geom1[k]), int(con.geom2[k]), int(con.efc_address[k])
            if adr < 0 or o not in (g1, g2):
                continue
            other = g2 if g1 == o else g1
            if other not in self._pads:
                continue
            i = self._pads.index(other)
            if not with_load:
                # for an elliptic cone the first constraint row of a contact is its normal force
                normal[i] += float(d.efc_force[adr])
                continue
            mujoco.mj_contactForce(m, d, k, self._f6)
            # contact frame rows: normal (geom1 -> geom2), tangent 1, tangent 2; the force
            # is geom1's on geom2
            on_geom2 = con.frame[k].reshape(3, 3).T @ self._f6[:3]
            on_object = on_geom2 if g2 == o else -on_geom2
            normal[i] += float(self._f6[0])
            load[i] += float(on_object[2])
        return normal, load

    def _pre_step(self, world: World, dt: float) -> None:
        p = self.profile
        t = world.time
        finger_q = float(world.joint_position(FINGER_JOINTS[0]))
        finger_v = float(world.joint_velocity(FINGER_JOINTS[0]))
        if self.phase is ReceiverPhase.APPROACHING:
            normal, _ = self._contact_forces(with_load=False)
            if max(normal) > p.contact_threshold:
                self.phase = ReceiverPhase.GRASPING
                self.touched_at = t
        if self.phase is ReceiverPhase.GRASPING:
            since = t - self.touched_at
            _, load = self._contact_forces(with_load=True)
            felt = 0.5 * (load[0] + load[1])
            self.felt_load += (1.0 - math.exp(-dt / COUPLING_LAG_S)) * (felt - self.felt_load)
            self.grip_command = p.grip_at(since, self.felt_load, self.mu)
            # a person lifts no more than the grip holds with its margin (load follows grip)
            self.lift_command = min(p.lift_at(since), 2.0 * self.mu * self.grip_command / p.margin)
            finger = self.grip_command - FINGER_SQUEEZE_DAMPING * finger_v
        else:
            if self.phase is ReceiverPhase.APPROACHING:
                remaining = self._contact_at - self._target
                self._target += (p.approach_speed if remaining > SLOW_ZONE else p.touch_speed) * dt
            servo = FINGER_KP * (self._target - finger_q) - FINGER_KD * finger_v
            finger = min(servo, p.touch_force)
            self.grip_command = max(finger, 0.0)
            self.lift_command = 0.0
        for joint in FINGER_JOINTS:            # coupled: both push toward the object alike
            world.set_joint_torque(joint, finger)
        # The arm: holds its height (spring, damper) and carries the deliberate lift, or the
        # load the fingers feel where that is more (then the object stays where it is).
        self.arm_command = max(self.lift_command, 2.0 * self.felt_load) if self.phase is ReceiverPhase.GRASPING else 0.0
        error = self._arm_home - float(world.joint_position(ARM_JOINT))
        world.set_joint_torque(ARM_JOINT, self.arm_command + p.arm_stiffness * error
                               - p.arm_damping * float(world.joint_velocity(ARM_JOINT)))

    # -- what the receiver feels -----------------------------------------------------------
    def forces(self) -> ReceiverForces:
        """Each pad's normal force and upward friction on the object (N), from the contacts
        of the last constraint solve."""
        with self.world.lock:
            normal, load = self._contact_forces(with_load=True)
        return ReceiverForces((normal[0], normal[1]), (load[0], load[1]))

    def arm_height(self) -> float:
        """The hand's height (m) from where it started (receiver_z)."""
        return float(self.world.joint_position(ARM_JOINT)) - self._arm_home

    def finger_travel(self) -> float:
        """How far (m) each finger has closed from where it started."""
        return float(self.world.joint_position(FINGER_JOINTS[0])) - self._finger_home
