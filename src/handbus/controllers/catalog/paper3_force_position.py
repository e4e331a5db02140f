"""The third paper's integrated force and position control (Sec. II, Fig. 1) on one finger of
the three-finger hand, and the joint-space posture move that brings the finger to its start
(handbus.experiments.wall_push reproduces Figs. 9-10 with them).

Every tick of `FingerForcePosition`: eqs. 6-7 (ContactSpace) -> eqs. 8-12 (ForcePositionModes)
-> eq. 5 -> eqs. 1-4 (RobustAccelerationController) -> joint torques for the torque-mode amps.
Its stability check is paper3_stability's cases on the pad normal (`check_loop`).

The finger's constants (`FingerSetup`: gear ratios, nominal inertias, torque limits, link
lengths, the fingertip layer) are the hand's: from the emulator's model (its data sheet) via
``FingerSetup.of(world)``; the rig file does not carry a finger's geometry yet, so the catalog
entry (``force_position_finger``) needs them as ``DeviceRoles.properties["finger_setup"]``
(bound from the rig file's ``[hand]`` and the drives by handbus.rig_binding.finger_setup),
with the contact frame the scenario sets (``"contact_frame"``: q, base_R_cnt, base_p_cnt and
the finger's F/T board ft).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from handbus.controllers.catalog.roles import FINGER_FT, FINGER_JOINT, DeviceRoles
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.paper3_disturbance_observer import RobustAccelerationController
from handbus.controllers.laws.paper3_kinematics import ContactSpace, FingerKinematics
from handbus.controllers.laws.paper3_modes import PAPER_K_PF, PAPER_K_PP, PAPER_K_VP, ForcePositionModes, Mode
from handbus.controllers.laws.paper3_stability import check_force_position_modes, fingertip_mass
from handbus.controllers.runtime import Controller

#: Start posture (abduction, flexion 1-3, rad): the pad faces the palm axis, tilted 34 deg up.
#: Away from the singular postures (flexion 2 = 0 aligns the proximal and middle phalanges: with
#: the pad's orientation held, the finger then cannot move along the pad) and 0.19 rad or more
#: inside every joint range for 12 mm along the pad normal. The stability check's posture.
START_POSTURE = (0.0, 0.3, 0.5, -0.2)
#: Joint-space move from power-on (q = 0) to the start posture.
POSTURE_MOVE_S = 0.8
#: Joint-space acceleration loop of that move: natural frequency (rad/s), critically damped.
POSTURE_OMEGA = 25.0
#: The CNT components controlled (x, y, z, rotation about y: the flexion axis) and their index.
COMPONENTS = (0, 1, 2, 4)
NORMAL = 0
#: The observer's low-pass map (paper3_disturbance_observer): "integral" keeps the loop's
#: integral gain g_dis at 9 ms (g_dis T = 1.26). The exact pole map ("lowpass") integrates at
#: (1 - e^-1.26)/9 ms = 79.6 1/s instead of 140, and that gain is what drives the command
#: through the gear friction while the joints stick: the force step took 80 ms with it, 45 ms
#: with "integral" (docs/rig_model.md, "three-finger rig").
DOB_DISCRETISATION = "integral"


@dataclass(frozen=True)
class FingerSetup:
    """One finger's constants (SI, joint side unless named): joints base to tip, gear ratios,
    nominal inertias J_n (the observer's), joint torque limits, kinematics, fingertip layer."""

    joints: tuple[str, ...]
    gear_ratios: np.ndarray
    nominal_inertia: np.ndarray
    torque_limit: np.ndarray
    link_lengths: tuple[float, float, float]
    base_rotation: np.ndarray
    base_position: np.ndarray
    tip_p_sensor: np.ndarray
    pad_stiffness: float
    pad_damping: float

    @classmethod
    def of_hand(cls, geometry, joints, nominal_inertia, gear_ratios, torque_limit) -> "FingerSetup":
        """From one finger of a hand's geometry (the rig file's ``[hand.fingers.<name>]``,
        rig_hand.HandFinger, or the emulator's FingerGeometry: link lengths, base, F/T origin,
        pad layer) and its drive train per joint, base to tip (gear ratio, nominal inertia
        J_n and torque limit at the joint)."""
        return cls(tuple(joints), np.asarray(gear_ratios, dtype=float), np.asarray(nominal_inertia, dtype=float),
                   np.asarray(torque_limit, dtype=float), tuple(geometry.link_lengths),
                   np.asarray(geometry.base_rotation, dtype=float), np.asarray(geometry.base_position, dtype=float),
                   np.asarray(geometry.tip_p_sensor, dtype=float), float(geometry.pad_stiffness),
                   float(geometry.pad_damping))

    @classmethod
    def of(cls, world, finger: str = "thumb") -> "FingerSetup":
        """From the emulator's model of the three-finger hand (its data sheet; a rig's own is
        bound from its rig file's ``[hand]`` by handbus.rig_binding.finger_setup)."""
        if world is None or not callable(getattr(world, "hand_geometry", None)):
            raise ValueError("the finger's constants come from the emulated three-finger hand (its model is the "
                             "finger's data sheet): run it with `handctl run wall-push`")
        g = world.hand_geometry()
        fg = g.fingers[finger]
        drives = [g.joints[j] for j in fg.joints]
        return cls.of_hand(fg, fg.joints, [d.joint_inertia for d in drives], [d.gear_ratio for d in drives],
                           [d.joint_torque_limit for d in drives])

    def with_pad_stiffness(self, stiffness: float) -> "FingerSetup":
        """The same finger on a fingertip layer of ``stiffness`` N/m, its damping scaled by
        sqrt(k / k_0): the same tip mass, so the same damping ratio (as the emulator's world
        option pad_stiffness does)."""
        scale = math.sqrt(float(stiffness) / self.pad_stiffness)
        return dataclasses.replace(self, pad_stiffness=float(stiffness), pad_damping=self.pad_damping * scale)

    def kinematics(self) -> FingerKinematics:
        return FingerKinematics(self.link_lengths, self.base_rotation, self.base_position)

    def contact_frame(self, q=START_POSTURE) -> np.ndarray:
        """The CNT frame at posture ``q`` (columns, world): x the pad normal (out of the pad,
        the push direction), y the flexion axis, z = x cross y (along the pad, in the
        finger's plane). Component 4 (rotation about CNT y) is then the pad's tilt."""
        rotation = self.kinematics().forward(q)[1]
        x = rotation @ np.array([0.0, 0.0, -1.0])
        y = rotation[:, 1]
        return np.column_stack([x, y, np.cross(x, y)])

    def normal_mass(self, q=START_POSTURE) -> float:
        """The fingertip's mass along the pad normal with the nominal inertias, the other
        components free (paper3_stability.fingertip_mass): the lightest it can be."""
        return fingertip_mass(self.kinematics().jacobian(q), self.nominal_inertia, self.contact_frame(q)[:, 0])

    def task_inertia(self, q=START_POSTURE) -> np.ndarray:
        """Diagonal of the CNT-space inertia (J_s J_n^-1 J_s^T)^-1 of the four controlled
        components (kg, and kg m^2 for the rotation), J_s the Jacobian rows of COMPONENTS in the
        CNT frame at ``q``: each component's inertia with the other three held."""
        cnt = self.contact_frame(q)
        rotate = np.zeros((6, 6))
        rotate[:3, :3] = rotate[3:, 3:] = cnt.T
        rows = (rotate @ self.kinematics().jacobian(q))[list(COMPONENTS)]
        mobility = rows @ np.diag(1.0 / self.nominal_inertia) @ rows.T
        return np.diag(np.linalg.inv(mobility))

    def checked_masses(self, q=START_POSTURE) -> tuple[float, float]:
        """The normal's mass with the other components free and held: the range the
        stability check covers (the position loops hold them, not rigidly)."""
        return self.normal_mass(q), float(self.task_inertia(q)[NORMAL])


@dataclass(frozen=True)
class Gains:
    g_dis: float = 140.0
    k_pp: float = PAPER_K_PP
    k_vp: float = PAPER_K_VP
    k_pf: float = PAPER_K_PF
    crossfade_s: float = 0.1

    @classmethod
    def of(cls, params: dict) -> "Gains":
        return cls(params["g_dis"], params["k_pp"], params["k_vp"], params["k_pf"], params["crossfade_s"])

    def k_vp_axes(self, task_inertia) -> list[float]:
        """K_VP per CNT component: the paper's on the normal, scaled on the others by their
        inertia over the normal's, so that every position loop has the normal's bandwidth
        (the paper gives one K_VP; with it, holding the pad's tilt on this finger would be a
        2 s loop: the rotation needs 0.003 kg m^2 against K_VP's 30 N s/m)."""
        inertia = np.asarray(task_inertia, dtype=float)
        return (self.k_vp * inertia / inertia[NORMAL]).tolist()


def check_loop(setup: FingerSetup, gains: Gains, period_s: float) -> list:
    """paper3_stability's cases on the wall normal (lock-step: no command delay), for the
    normal's mass with the other components free and held."""
    cases = []
    for mass in setup.checked_masses():
        cases += check_force_position_modes(mass=mass, g_dis=gains.g_dis, period=period_s,
                                            env_stiffness=setup.pad_stiffness, env_damping=setup.pad_damping,
                                            k_pp=gains.k_pp, k_vp=gains.k_vp, k_pf=gains.k_pf, delay_samples=0,
                                            dob_discretisation=DOB_DISCRETISATION)
    return cases


class _FingerJoints(Controller):
    """Shared plumbing: the four servos of a finger, motor side on the wire, joint side here."""

    def __init__(self, setup: FingerSetup, g_dis: float):
        self.setup = setup
        self.dob = RobustAccelerationController(setup.nominal_inertia, g_dis, torque_limit=setup.torque_limit,
                                                discretisation=DOB_DISCRETISATION)
        self.reads = {j: ("position", "velocity") for j in setup.joints}
        self.writes = {j: "torque" for j in setup.joints}
        self.torque = np.zeros(len(setup.joints))        # joint torques last commanded (N m)

    def _joint_state(self, inputs) -> tuple[np.ndarray, np.ndarray]:
        n = self.setup.gear_ratios
        q = np.array([inputs[j]["position"] for j in self.setup.joints]) / n
        qd = np.array([inputs[j]["velocity"] for j in self.setup.joints]) / n
        return q, qd

    def _start_dob(self, measured, handover) -> None:
        _, qd = self._joint_state(measured)
        applied = np.array([handover.get(j, 0.0) for j in self.setup.joints]) * self.setup.gear_ratios
        self.dob.reset(qd, applied)

    def _commands(self, torque: np.ndarray) -> dict[str, float]:
        self.torque = torque
        return {j: float(t / n) for j, t, n in zip(self.setup.joints, torque, self.setup.gear_ratios)}


class JointPosture(_FingerJoints):
    """Joint-space move to ``target`` (rad) along a quintic over ``move_s``, then hold: the
    acceleration reference omega^2 (q_d - q) + 2 omega (qd_d - qd) + qdd_d through the
    disturbance observer (third paper eqs. 2-4 in joint space)."""

    def __init__(self, setup: FingerSetup, target, *, g_dis: float, move_s: float = POSTURE_MOVE_S,
                 omega: float = POSTURE_OMEGA):
        super().__init__(setup, g_dis)
        self.name = "joint posture"
        self.target = np.asarray(target, dtype=float)
        self.move_s, self.omega = move_s, omega
        self.start = np.zeros_like(self.target)
        self.elapsed = 0.0

    def on_activate(self, measured, handover) -> None:
        self.start, _ = self._joint_state(measured)
        self.elapsed = 0.0
        self._start_dob(measured, handover)

    def update(self, inputs, dt: float):
        q, qd = self._joint_state(inputs)
        self.elapsed += dt
        s = min(1.0, self.elapsed / self.move_s)
        shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        rate = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / self.move_s if s < 1.0 else 0.0
        accel = (60 * s - 180 * s ** 2 + 120 * s ** 3) / self.move_s ** 2 if s < 1.0 else 0.0
        span = self.target - self.start
        w = self.omega
        a_ref = w * w * (self.start + shape * span - q) + 2.0 * w * (rate * span - qd) + accel * span
        return self._commands(self.dob.update(qd, a_ref, dt))


class FingerForcePosition(_FingerJoints):
    """The third paper's integrated force and position controller (Fig. 1) on one finger.

    Every tick: eqs. 6-7 (ContactSpace) -> eqs. 8-12 (ForcePositionModes) -> eq. 5 -> eqs. 1-4
    (RobustAccelerationController). The experiment sets ``position_cmd`` / ``force_cmd``
    (CNT, the four components) and switches modes with `set_modes`."""

    def __init__(self, setup: FingerSetup, gains: Gains, *, force_limit: float, q, base_R_cnt, base_p_cnt, modes,
                 ft: str):
        super().__init__(setup, gains.g_dis)
        self.ft = ft
        self.name = "force-position (third paper)"
        self.gains = gains
        self.space = ContactSpace(setup.kinematics(), setup.nominal_inertia, base_R_cnt=base_R_cnt,
                                  base_p_cnt=base_p_cnt, tip_p_sensor=setup.tip_p_sensor, components=COMPONENTS)
        limits = [force_limit, 1e3, 1e3, 1e3]       # only the normal is ever force-constrained
        self.k_vp = gains.k_vp_axes(setup.task_inertia(q))
        self.modes = ForcePositionModes(4, k_pp=gains.k_pp, k_vp=self.k_vp, k_pf=gains.k_pf,
                                        force_limit=limits, crossfade_time=gains.crossfade_s, modes=modes)
        self._initial_modes = modes
        self.reads = dict(self.reads, **{ft: "wrench"})
        self.position_cmd = np.zeros(4)
        self.force_cmd = np.zeros(4)
        self.hold = np.zeros(4)
        self.position = self.velocity = self.force = self.force_ref = np.zeros(4)

    def _contact_state(self, inputs):
        q, qd = self._joint_state(inputs)
        reading = inputs[self.ft]["wrench"]
        if reading is None:
            raise ValueError(f"no valid sample from {self.ft}: is its stream running?")
        # The board reports the load on the sensor (a push reads Fz > 0); eq. 6 takes the
        # fingertip's push on the world, its reaction.
        return q, qd, self.space.update(q, qd, -np.asarray(reading, dtype=float))

    def on_activate(self, measured, handover) -> None:
        q, _ = self._joint_state(measured)
        # the fingertip's present orientation is the rotational reference (its component reads
        # 0 here; eq. 7's rotation vector is only well defined near its reference)
        self.space.reset(q)
        _, _, (p, pd, f) = self._contact_state(measured)
        self.modes.reset(p, pd, f, modes=self._initial_modes)
        self.hold = p.copy()
        self.position_cmd = p.copy()
        self._start_dob(measured, handover)

    def set_modes(self, modes) -> None:
        self.modes.set_modes(modes)

    def update(self, inputs, dt: float):
        q, qd, (p, pd, f) = self._contact_state(inputs)
        self.q = q
        self.position, self.velocity, self.force = p, pd, f
        self.force_ref = self.modes.update(p, pd, f, dt, position_cmd=self.position_cmd, force_cmd=self.force_cmd)
        a_ref = self.space.acceleration_reference(q, self.force_ref)         # eq. 5
        return self._commands(self.dob.update(qd, a_ref, dt))              # eqs. 1-4

    def check_stability(self, period_s: float) -> str | None:
        check_loop(self.setup, self.gains, period_s)
        return None


def _build(roles: DeviceRoles, params: dict, period_s: float) -> FingerForcePosition:
    setup: FingerSetup = roles.properties["finger_setup"]
    frame = roles.properties["contact_frame"]
    gains = Gains(params["g_dis"], params["k_pp"], params["k_vp"], params["k_pf"], params["crossfade_s"])
    ft = frame["ft"]             # the finger's own F/T board (one of the finger_ft role's)
    ctl = FingerForcePosition(setup, gains, force_limit=params["f_max"], q=frame["q"], base_R_cnt=frame["base_R_cnt"],
                              base_p_cnt=frame["base_p_cnt"], modes=Mode.POSITION, ft=ft)
    ctl.name = "force_position_finger"
    return ctl


#: The force/position loop's parameters (`Gains`), for every entry built on it.
GAIN_PARAMS = (
    ParamSpec("g_dis", 140.0, "rad/s", "disturbance observer cut-off (paper: 120-160 rad/s)", 10.0, 2000.0),
    ParamSpec("k_pp", PAPER_K_PP, "1/s", "eq. 9 position gain K_PP", 0.0, 1e4),
    ParamSpec("k_vp", PAPER_K_VP, "N s/m", "eq. 9 velocity gain K_VP on the normal", 0.0, 1e4),
    ParamSpec("k_pf", PAPER_K_PF, "", "eq. 8 force gain K_PF", 0.0, 1e4),
    ParamSpec("crossfade_s", 0.1, "s", "mode switch cross-fade (no jumps)", 0.0, 2.0),
)

ENTRY = Entry(
    name="force_position_finger",
    paper="third paper, eqs. 1-12 (Fig. 1; Figs. 9-10)",
    summary="one finger's contact-space force/position modes (position, force-constrained position, force) "
            "through eq. 5 and the disturbance observer, torque-mode joints",
    params=(ParamSpec("f_max", 2.0, "N", "force-constrained position mode: the force limit F_max on the normal",
                      0.1, 20.0),
            *GAIN_PARAMS),
    roles=(RoleUse(FINGER_JOINT, 0, ("position", "velocity"), "torque"), RoleUse(FINGER_FT, 0, ("wrench",))),
    factory=_build,
    kind="finger",
    needs=("finger_setup", "contact_frame"),
)
