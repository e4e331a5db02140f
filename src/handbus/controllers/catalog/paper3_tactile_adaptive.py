"""The third paper's tactile-adaptive hand controller (handbus.experiments.tactile_adaptive_grasp
reproduces its figures), wired for the ControlLoop.

Two layers, as in the paper's Fig. 1:

`TactileGraspForce` (Sec. IV): one `SlipExtractor` per fingertip pad (eqs. 13, 15) turns
each new tactile image into e_Sx, e_Sy and their moving averages; the grasp-force update
(eqs. 14-20, or the early method of eqs. 21-22, or nothing for the constant-force
comparison) turns them, with each pad's normal force f_i, into the desired thumb grasp force
F_CNTy^cmd. Images arrive at 38.8 Hz, the update runs every control period: between images
the last slip values stand (the law's T_c is that adjustment).

`HandGraspController` (Sec. II-III): per finger, eqs. 6-7 give the fingertip position,
velocity and force in the contact planning frame, eqs. 8-12 the force reference in the
mode each component is in, eq. 5 the joint accelerations, eqs. 1-4 (disturbance observer)
the joint torques the servo amps get in torque mode. As in the paper's adaptive grasp
(Sec. III-A) the tangential components stay in position mode (the fingertips keep their
line) and the grasp axis (CNT y, into the object) presses with the commanded force: in
force-constrained position mode with its position command inside the object (F_max), or
in force mode (F_cmd), which is the same there (Sec. II-D). The thumb's is F_CNTy^cmd; the
other fingers take ``share`` of it (the paper's equilibrium of forces).

No I/O: the controller reads the signals it declares and returns torques, so it runs on
the emulated rig or a real one unchanged. Its catalog entry (``tactile_adaptive_hand``, in
paper3_hand_grasp.py with the grasp procedure that moves it through approach, contact and
hold) binds the finger_joint, finger_ft and finger_tactile roles; each finger's kinematics
and drive train (`FingerWiring`) is a property of the hand the binder gives as
``DeviceRoles.properties["finger_wirings"]``, built by paper3_hand_layout.py from the rig
file's ``[hand]`` table and the drives' gear ratios; the pads' taxels as "taxel_layout".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from handbus.controllers.laws.paper3_adaptive_grasp import (CONSTANT_GAIN, TABLE_II, ConstantGainGraspForce,
                                                    SlipAdaptiveGraspForce)
from handbus.controllers.laws.paper3_disturbance_observer import RobustAccelerationController
from handbus.controllers.laws.paper3_kinematics import ContactSpace
from handbus.controllers.laws.paper3_modes import ForcePositionModes, Mode
from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor
from handbus.controllers.runtime import Controller

#: The grasp-force laws the experiment compares.
ADAPTIVE = "adaptive"          # eqs. 14-20, Table II
EQ21 = "eq21"                  # eqs. 21-22 with the paper's constant gain (its early method)
CONSTANT = "constant"          # no update: the initial force throughout (the comparison)
LAWS = (ADAPTIVE, EQ21, CONSTANT)
LAW_LABELS = {ADAPTIVE: "adaptive (eqs. 14-20)", EQ21: "eqs. 21-22", CONSTANT: "constant force"}


class TactileGraspForce:
    """Eqs. 13-22: the pads' pressure images -> desired thumb grasp force (N).

    ``extractors``: one SlipExtractor per finger, thumb first. ``slip_axis``: which pad axis
    ("x" or "y") the load slips along when lifting; it becomes the law's x (Table II has
    G_py = 0: only the x slip average suppresses the force)."""

    def __init__(self, law: str, extractors: Sequence[SlipExtractor], *, initial_force: float,
                 maximum_force: float = 4.0, slip_axis: str = "y"):
        if law not in LAWS:
            raise ValueError(f"law must be one of {', '.join(LAWS)}, got {law!r}")
        if slip_axis not in ("x", "y"):
            raise ValueError(f"slip_axis must be 'x' or 'y' (the pad axis the load slips along), got {slip_axis!r}")
        self.law_name = law
        self.extractors = list(extractors)
        self.fingers = len(self.extractors)
        self._swap = slip_axis == "y"
        if law == ADAPTIVE:
            self.law = SlipAdaptiveGraspForce(TABLE_II, minimum_force=initial_force, maximum_force=maximum_force)
        elif law == EQ21:
            self.law = ConstantGainGraspForce(CONSTANT_GAIN, minimum_force=initial_force, maximum_force=maximum_force)
        else:
            self.law = None
        if self.law is not None and self.law.params.fingers != self.fingers:
            raise ValueError(f"Table II has {self.law.params.fingers} finger weights, the hand {self.fingers} pads")
        self.initial_force = initial_force
        self.force = initial_force
        self._last_stamp: list[float | None] = [None] * self.fingers
        self.normal_force = np.zeros(self.fingers)
        self.e_sx = np.zeros(self.fingers)
        self.e_sy = np.zeros(self.fingers)
        self.e_bar_sx = np.zeros(self.fingers)
        self.e_bar_sy = np.zeros(self.fingers)

    def reset(self, force: float, images: Sequence[tuple[np.ndarray | None, float | None]] = ()) -> None:
        """Start from ``force`` (N, the thumb's present command); each pad's present image,
        if given, becomes its slip reference (so an existing contact reads no slip)."""
        self.force = float(force)
        if self.law is not None:
            self.law.reset(self.force)
        for i, extractor in enumerate(self.extractors):
            pressure, stamp = images[i] if i < len(images) else (None, None)
            extractor.reset(pressure)
            self._last_stamp[i] = stamp
            if pressure is not None:
                self.normal_force[i] = float(np.sum(pressure) * extractor.taxel_area)
        self.e_sx[:] = self.e_sy[:] = self.e_bar_sx[:] = self.e_bar_sy[:] = 0.0

    def update(self, images: Sequence[tuple[np.ndarray | None, float | None]], dt: float) -> float:
        """``images``: (pressure (86,) Pa, timestamp) per pad, the latest each driver holds;
        an image is fed to its extractor once, when its timestamp is new."""
        for i, (pressure, stamp) in enumerate(images):
            if pressure is None or stamp is None or stamp == self._last_stamp[i]:
                continue
            self._last_stamp[i] = stamp
            r = self.extractors[i].update(pressure)
            self.normal_force[i] = r.normal_force
            sx, sy, bx, by = r.e_sx, r.e_sy, r.e_bar_sx, r.e_bar_sy
            if self._swap:
                sx, sy, bx, by = sy, sx, by, bx
            self.e_sx[i], self.e_sy[i], self.e_bar_sx[i], self.e_bar_sy[i] = sx, sy, bx, by
        if self.law is None:
            return self.force
        if self.law_name == ADAPTIVE:
            self.force = self.law.update(self.normal_force, self.e_sx, self.e_sy, self.e_bar_sx, self.e_bar_sy, dt)
        else:
            self.force = self.law.update(self.normal_force, self.e_sx, self.e_sy, dt)
        return self.force

    @property
    def slip_term(self) -> float:
        """F_slip of eq. 16 in the last update (N per paper step; 0 for the constant force)."""
        return 0.0 if self.law is None else float(self.law.terms.slip)


@dataclass(frozen=True)
class FingerWiring:
    """One finger as the controller sees it: its devices, its kinematics and gains.

    ``joints``: the four servo-amp device names, base to tip; ``reduction``: motor shaft
    radians per joint radian for each (the amps report and take motor-side values);
    ``space``: eqs. 5-7 for this finger, its CNT frame with y along the grasp direction
    (into the object) and ``components`` the 4 controlled (y among them, index
    ``grasp_component``); ``nominal_inertia``: J_n per joint (joint side, kg m^2);
    ``sensor_sign``: +1 if the F/T board reports the fingertip's push on the object, -1 if
    it reports the load on the sensor (the push's reaction)."""

    name: str
    joints: tuple[str, ...]
    ft: str
    tactile: str
    space: ContactSpace
    nominal_inertia: tuple[float, ...]
    reduction: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    share: float = 1.0
    grasp_component: int = 1
    sensor_sign: float = 1.0
    torque_limit: tuple[float, ...] | None = None      # per joint, joint side, N m


class HandGraspController(Controller):
    """Eqs. 1-12 per finger over torque-mode amps; the grasp axis presses with the force
    `TactileGraspForce` decides.

    Phases, driven by the experiment between periods: activation holds every component in
    position mode where it is; `position_targets` (per finger, CNT (x, y, z, rx)) moves
    the fingertips (the approach and the first touch); `hold_force()` fades the grasp axis
    into force mode on share x the thumb force; `start_adapting()` lets the tactile slip
    update the thumb force from then on."""

    def __init__(self, fingers: Sequence[FingerWiring], grasp: TactileGraspForce, *,
                 g_dis: float = 140.0, crossfade_time: float = 0.1, k_vp=(30.0, 30.0, 30.0, 0.075),
                 k_pp=50.0, command_delay: int = 0, name: str = "tactile-adaptive-grasp"):
        self.name = name
        self.fingers = list(fingers)
        self.grasp = grasp
        self.k_pp, self.k_vp = float(k_pp), tuple(float(k) for k in np.broadcast_to(np.asarray(k_vp, float), (4,)))
        if len(self.fingers) != grasp.fingers:
            raise ValueError(f"{len(self.fingers)} fingers but {grasp.fingers} slip extractors")
        self.reads: dict[str, tuple[str, ...] | str] = {}
        self.writes: dict[str, str] = {}
        for f in self.fingers:
            for joint in f.joints:
                self.reads[joint] = ("position", "velocity")
                self.writes[joint] = "torque"
            self.reads[f.ft] = "wrench"
            self.reads[f.tactile] = ("pressure", "tactile_timestamp")
        # K_VP per component: N s/m on x, y, z; N m s/rad on the tilt (30 N s/m x (50 mm)^2).
        self._modes = [ForcePositionModes(4, k_pp=k_pp, k_vp=k_vp, force_limit=0.0, crossfade_time=crossfade_time,
                                          modes=Mode.POSITION) for _ in self.fingers]
        # Lock-step: a torque written in one period acts over that period (no command delay).
        self._dobs = [RobustAccelerationController(f.nominal_inertia, g_dis, torque_limit=f.torque_limit,
                                                   command_delay=command_delay) for f in self.fingers]
        self.position_targets = [np.zeros(4) for _ in self.fingers]
        self.adapting = False
        self.measured = [np.zeros(4) for _ in self.fingers]        # P_CNT per finger
        self.measured_force = np.zeros(len(self.fingers))          # grasp-axis force per finger (N)
        self._last_images = None

    # -- signals ------------------------------------------------------------------------
    @staticmethod
    def _joint_state(f: FingerWiring, inputs) -> tuple[np.ndarray, np.ndarray]:
        red = np.asarray(f.reduction, dtype=float)
        q = np.array([float(inputs[j]["position"]) for j in f.joints]) / red
        qd = np.array([float(inputs[j]["velocity"]) for j in f.joints]) / red
        return q, qd

    @staticmethod
    def _wrench(f: FingerWiring, inputs) -> np.ndarray:
        wrench = inputs[f.ft]["wrench"]
        if wrench is None:
            raise ValueError(f"no valid F/T sample from {f.ft} yet")
        return f.sensor_sign * np.asarray(wrench, dtype=float)

    def _images(self, inputs):
        return [(inputs[f.tactile]["pressure"], inputs[f.tactile]["tactile_timestamp"]) for f in self.fingers]

    # -- phases ---------------------------------------------------------------------------
    def hold_force(self) -> None:
        """Fade each grasp axis into force mode (eq. 8) on F_cmd = share x the thumb force:
        what the force-constrained mode does with its position command inside the object,
        without needing the command deep enough for K_VP K_PP x depth > F_max at every force."""
        for f, modes in zip(self.fingers, self._modes):
            new = [Mode.POSITION] * 4
            new[f.grasp_component] = Mode.FORCE
            modes.set_modes(new)

    def hold_position(self) -> None:
        """Every component back into position mode (cross-faded from where it is; set
        ``position_targets`` to the fingertips' present positions first), the grasp force no
        longer adapting: letting go."""
        self.adapting = False
        for i, modes in enumerate(self._modes):
            self.position_targets[i] = self.measured[i].copy()
            modes.set_modes([Mode.POSITION] * 4)

    def start_adapting(self) -> None:
        """From the next period on, F_cmd follows the tactile slip; the images held now are
        each pad's reference (a contact already there reads no slip)."""
        self.grasp.reset(self.grasp.force, self._last_images or ())
        self.adapting = True

    # -- the controller -----------------------------------------------------------------
    def on_activate(self, measured, handover) -> None:
        for i, f in enumerate(self.fingers):
            q, qd = self._joint_state(f, measured)
            f.space.reset(q)
            p, pd, force = f.space.update(q, qd, self._wrench(f, measured))
            self._modes[i].reset(p, pd, force)
            self.position_targets[i] = p.copy()
            self.measured[i] = p
            red = np.asarray(f.reduction, dtype=float)
            torque = np.array([float(handover.get(j, 0.0)) for j in f.joints]) * red
            self._dobs[i].reset(qd, torque)
            self.measured_force[i] = force[f.grasp_component]
        self._last_images = self._images(measured)

    def update(self, inputs, dt):
        self._last_images = self._images(inputs)
        if self.adapting:
            self.grasp.update(self._last_images, dt)
        out = {}
        for i, f in enumerate(self.fingers):
            q, qd = self._joint_state(f, inputs)
            p, pd, force = f.space.update(q, qd, self._wrench(f, inputs))
            self.measured[i] = p
            self.measured_force[i] = force[f.grasp_component]
            force_cmd = np.zeros(4)
            force_cmd[f.grasp_component] = f.share * self.grasp.force
            force_ref = self._modes[i].update(p, pd, force, dt, position_cmd=self.position_targets[i],
                                              force_cmd=force_cmd)                                       # eqs. 8-12
            acceleration = f.space.acceleration_reference(q, force_ref)                                # eq. 5
            torque = self._dobs[i].update(qd, acceleration, dt)                                        # eqs. 1-4
            for joint, tau, red in zip(f.joints, torque, f.reduction):
                out[joint] = float(tau) / red
        return out
