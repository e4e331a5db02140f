"""`wall-push` (third paper, Figs. 9-10): one finger pushes a wall in the three control modes.

On the emulated three-finger hand (rigs/three_finger.toml) the thumb runs the third paper's
integrated force and position controller (Fig. 1) over its four torque-mode servo amps:
eqs. 6-7 turn the joint angles, speeds and the fingertip F/T wrench into the contact frame
(CNT: world axes, x along the wall normal, into the wall; origin at the fingertip's start),
eqs. 8-12 give the force reference F_ref of each CNT component in its mode, with the
cross-faded switching of Fig. 5, eq. 5 maps it through the Jacobian transpose to joint
accelerations, and the disturbance observer with robust acceleration control (eqs. 1-4) turns
those into the joint torques the amps apply (cyclic synchronous torque; the gear friction,
gravity and the wall's reaction are all disturbance to it).

The paper's timeline (Sec. II-F, Fig. 9): the thumb rests beside the wall; P_cmd (x) starts to
approach at t = 0.6 s and passes 2 mm through the wall position by t = 3.6 s (the wall is 8 mm
away: contact at t = 3.0 s); position mode until t = 2, force-constrained position mode (F_max)
until t = 6, force mode until t = 10 with a force step at t = 7.6 s. The other components
(y, z and the rotation about the flexion axis) stay in position mode throughout. The
comparison (Fig. 10) is the same approach in position mode only, switched to force mode at
t = 5.5 s. Before t = 0 the finger is moved from its power-on posture (straight, q = 0) to
the start posture by a joint-space acceleration controller over the same observer.

The loop runs at the rig's SYNC period, 9 ms (111 Hz), what the 1 Mbit/s bus carries for this
rig (rig file [clock], docs/rig_model.md), not the paper's 0.25 ms. The paper's gains are kept
(g_dis = 140 rad/s in its 120-160, K_PP = 50, K_VP = 30, K_PF = 1500 with paper3_modes' unit);
the sampled loop is checked stable on this finger before anything moves (paper3_stability,
the fingertip's mass along the wall normal, the 2000 N/m fingertip layer). The force step is
slower than the paper's 30 ms, and not because of the period: the finger's sampled loop without
gear friction (finger_step_model) steps in 28 ms at 9 ms as at 0.25 ms; the Table I gear
friction on joints that must turn through the soft layer stalls it (TIME_CONSTANT_BAND).

A third run, the reference, is the paper's own setting: the proposed modes on the same thumb,
controller and gear friction with the amps commanded every 1 ms (``reference_period_ms``; the
paper wrote its amps' current references directly, with no shared bus, so no bus budget applies)
and the stiffer fingertip that loop can hold (``reference_pad_stiffness``, 10 kN/m against the
CAN hand's 2000). Its step is the paper's 30 ms (the figures are at REFERENCE_PERIOD_MS): what
the 1 Mbit/s bus costs is the soft fingertip its 9 ms loop needs, not the controller.

``--param presliding_mrad`` > 0 runs the hand with the gear friction's presliding (world option
gear_friction="presliding", handbus.firmware_sim.world.gear_friction: the same 0.08 N m Coulomb level
reached over a presliding displacement theta_p at the joint) instead of MuJoCo's Coulomb
frictionloss (0, the default); docs/rig_model.md, "What sets the force step", has the runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.controllers.laws.paper3_disturbance_observer import (PAPER_G_DIS_RANGE_RAD_S, PAPER_PERIOD_S,
                                                          RobustAccelerationController, observer_gain,
                                                          stuck_ramp_rate)
from handbus.controllers.laws.paper3_kinematics import ContactSpace, FingerKinematics
from handbus.controllers.laws.paper3_modes import PAPER_K_PF, PAPER_K_PF_UNIT, PAPER_K_PP, PAPER_K_VP, ForcePositionModes, Mode
from handbus.controllers.laws.paper3_stability import check_force_position_modes, fingertip_mass, loop_poles
from handbus.controllers.runtime import BusBudgetError, Controller, ControlLoop, StepTicker
from handbus.experiments.base import (Check, Experiment, ExperimentContext, ExperimentError, ExperimentResult,
                                          Param)
from handbus.experiments.force_step import opened_rig
from handbus.rig_budget import rig_bus_budget
from handbus.firmware_sim.world.gear_friction import DEFAULT_DAMPING_RATIO
from handbus.rig_catalog import packaged_rig

NAME = "wall-push"
#: The three-finger rig file of the repository.
RIG_PATH = packaged_rig("three_finger")
FINGER = "thumb"
#: Start posture (abduction, flexion 1-3, rad): the pad faces the palm axis, tilted 34 deg up.
#: Away from the singular postures (flexion 2 = 0 aligns the proximal and middle phalanges: with
#: the pad's orientation held, the finger then cannot move along the pad) and 0.19 rad or more
#: inside every joint range for 12 mm along the pad normal.
START_POSTURE = (0.0, 0.3, 0.5, -0.2)
#: Joint-space move from power-on (q = 0) to the start posture before t = 0, and the hold.
POSTURE_MOVE_S = 0.8
POSTURE_HOLD_S = 0.2
#: Joint-space acceleration loop of that move: natural frequency (rad/s), critically damped.
POSTURE_OMEGA = 25.0

# -- the paper's times (Sec. II-F, Figs. 9-10), s -----------------------------------------
APPROACH_FROM_S = 0.6
APPROACH_TO_S = 3.6
COLLISION_S = 3.0
FCP_FROM_S = 2.0            # position -> force-constrained position
FORCE_FROM_S = 6.0          # force-constrained position -> force
STEP_AT_S = 7.6
END_S = 10.0
COMPARISON_FORCE_FROM_S = 5.5
COMPARISON_END_S = 6.2

#: The CNT components controlled (x, y, z, rotation about y: the flexion axis) and their index.
COMPONENTS = (0, 1, 2, 4)
NORMAL = 0
#: "In contact": measured normal force above this (N).
CONTACT_FORCE_N = 0.1
#: Fit window of the force step (s after the step).
STEP_FIT_S = 0.3
#: Mode switches "without jumps": per-tick change limits within SWITCH_WINDOW_S of a switch.
SWITCH_WINDOW_S = 0.2
MAX_FORCE_JUMP_N = 0.05
MAX_POSITION_JUMP_M = 0.2e-3
#: The observer's low-pass map (paper3_disturbance_observer): "integral" keeps the loop's
#: integral gain g_dis at 9 ms (g_dis T = 1.26). The exact pole map ("lowpass") integrates at
#: (1 - e^-1.26)/9 ms = 79.6 1/s instead of 140, and that gain is what drives the command
#: through the gear friction while the joints stick: the force step took 80 ms with it, 45 ms
#: with "integral" (docs/rig_model.md, "three-finger rig").
DOB_DISCRETISATION = "integral"
#: The paper's force step time constant (Fig. 9c) and the band accepted for the measured step
#: around it: 20-50 ms. What sets the measured 45 ms (finger_step_model, and runs of this
#: experiment with the emulator changed, docs/rig_model.md "What sets the force step"):
#: - not the loop period: the finger's sampled loop without gear friction steps in 27.6 ms at
#:   9 ms and 28.5 ms at the paper's 0.25 ms, and the emulated run at a 1 ms period (bus
#:   budget bypassed) measures 44.9 ms against 45.1 ms at 9 ms;
#: - not the wall: the plate is rigid (the fingertip point moves 0.5008 mm per N of force, the
#:   layer's 0.5000: the pad-wall contact gives under 0.001 mm per N), as the paper's metal
#:   plate; with friction on the wall (mu 0.8, frictionless here) the step measured 44 ms;
#: - g_dis moves it little (120 / 160 rad/s: 50 / 40 ms), the observer map "lowpass" 80 ms;
#: - the Table I gear friction does: with it off the emulated step takes 28 ms (ringing, no
#:   friction damps the position loops then). The normal push through eq. 5 (J^T) also tilts the
#:   pad (103 rad/s^2 against 9 m/s^2 per N); holding the tilt (its position loop, or the flat
#:   pad rocking back onto the wall) turns flex 3 back against its 0.08 N m (3.7 N of fingertip
#:   force when it reverses) and the force stalls until the observer has integrated through.
#:   The joints must move because the fingertip layer is soft (2000 N/m: 0.5 mm per N), which
#:   the 9 ms loop needs (the finger's loop is unstable from about 4000 N/m, finger_step_model).
#: So 20-50 ms is the honest band for the measured step on this finger with Table I's friction,
#: and the check also asks the frictionless loop model for the paper's 30 ms within +-30 %
#: (the spread of the paper's own g_dis range: 120-160 rad/s give 31-26 ms in that model).
PAPER_TIME_CONSTANT_S = 0.030
TIME_CONSTANT_BAND = (2.0 / 3.0, 5.0 / 3.0)
MODEL_TIME_CONSTANT_BAND = (0.7, 1.3)
#: Ringing after the step: the force's spread from where it first reaches RISE_SHARE of the step
#: to STEP_FIT_S after it, and its RMS about the command over RINGING_WINDOW_S after the step.
RISE_SHARE = 0.9
RINGING_WINDOW_S = (0.1, 0.3)
#: The reference run (the paper's direct bus, docs/rig_model.md "The force step on the paper's
#: direct bus"): the proposed modes once more on the same thumb, controller, gains, gear friction
#: and emulated firmware, with the servo amps commanded at a period CAN cannot carry for this
#: hand (the paper wrote its amps' current references directly, every 0.25 ms) and the stiffer
#: fingertip layer that period allows. At 9 ms the finger's loop is unstable on a layer above
#: about 4000 N/m, so the CAN hand has 2000 N/m, and there every newton of the step needs the
#: joints to turn 0.5 mm through Table I's 0.08 N m gear friction: the 45 ms of the CAN run. The
#: paper does not give its fingertip's stiffness. Measured, tau (fit) / time to 63 %:
#: - 1 ms, g_dis 140: 2000 N/m 44.9 / 56.6 ms (the CAN rig's step: the period is not the
#:   cause), 5000 N/m 37.0 / 43.8 ms, 10 000 N/m 31.3 / 34.9 ms, 30 000 N/m 24.0 / 41.1 ms;
#: - 10 000 N/m at the paper's 0.25 ms: 31.8 / 35.7 ms; at 1 ms with g_dis 120 / 160:
#:   35.3 / 44.9 ms and 28.2 / 30.9 ms.
#: The rise still pauses: flex 3 reverses 15-25 ms into it and flex 2 comes to rest against its
#: friction, and the force waits 15-35 ms at 1.0-1.2 N, near 63 % of the step (on the CAN rig
#: 60 ms at 1.23 N), so the time to 63 % moves with where that pause falls; the fitted tau is
#: the steadier figure and the one checked (30 ms +-30 %, as the CAN rig's check), with the
#: time to 63 % required to beat the CAN rig's.
REFERENCE_PERIOD_MS = 1.0
REFERENCE_PAD_STIFFNESS = 1e4
REFERENCE_BAND = (0.7, 1.3)
#: The layer's explicit spring on the pad carrier at the CAN rig's physics step (2000 N/m on 5 g
#: at 1 ms: omega h = 0.63): the reference run's physics step keeps it at or below this.
MAX_LAYER_STEP_PHASE = 0.65


# -- the finger, from the emulator's model (the rig's data sheet) ---------------------------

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
    def of(cls, world, finger: str = FINGER) -> "FingerSetup":
        if world is None or not callable(getattr(world, "hand_geometry", None)):
            raise ExperimentError("wall-push needs the emulated three-finger hand (its model is the finger's "
                                  "data sheet): run it with `handctl run wall-push`")
        g = world.hand_geometry()
        fg = g.fingers[finger]
        drives = [g.joints[j] for j in fg.joints]
        return cls(fg.joints, np.array([d.gear_ratio for d in drives]), np.array([d.joint_inertia for d in drives]),
                   np.array([d.joint_torque_limit for d in drives]), fg.link_lengths, fg.base_rotation,
                   fg.base_position, fg.tip_p_sensor, fg.pad_stiffness, fg.pad_damping)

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


# -- controllers ----------------------------------------------------------------------------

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

    def __init__(self, setup: FingerSetup, gains: Gains, *, force_limit: float, q, base_R_cnt, base_p_cnt, modes):
        super().__init__(setup, gains.g_dis)
        self.name = "force-position (third paper)"
        self.gains = gains
        self.space = ContactSpace(setup.kinematics(), setup.nominal_inertia, base_R_cnt=base_R_cnt,
                                  base_p_cnt=base_p_cnt, tip_p_sensor=setup.tip_p_sensor, components=COMPONENTS)
        limits = [force_limit, 1e3, 1e3, 1e3]       # only the normal is ever force-constrained
        self.k_vp = gains.k_vp_axes(setup.task_inertia(q))
        self.modes = ForcePositionModes(4, k_pp=gains.k_pp, k_vp=self.k_vp, k_pf=gains.k_pf,
                                        force_limit=limits, crossfade_time=gains.crossfade_s, modes=modes)
        self._initial_modes = modes
        self.reads = dict(self.reads, **{f"ft_{FINGER}": "wrench"})
        self.position_cmd = np.zeros(4)
        self.force_cmd = np.zeros(4)
        self.hold = np.zeros(4)
        self.position = self.velocity = self.force = self.force_ref = np.zeros(4)

    def _contact_state(self, inputs):
        q, qd = self._joint_state(inputs)
        reading = inputs[f"ft_{FINGER}"]["wrench"]
        if reading is None:
            raise ExperimentError(f"no valid sample from ft_{FINGER}: is its stream running?")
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


# -- the run --------------------------------------------------------------------------------

@dataclass
class Trace:
    label: str
    t: list[float] = field(default_factory=list)
    position_cmd: list[float] = field(default_factory=list)   # normal component, m (CNT)
    position: list[float] = field(default_factory=list)
    force: list[float] = field(default_factory=list)          # normal, N, from the F/T board
    force_true: list[float] = field(default_factory=list)     # the world's pad-wall normal force
    target: list[float] = field(default_factory=list)         # the faded force target of the normal
    force_cmd: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    tangential_error: list[float] = field(default_factory=list)  # |P - P_cmd| of y, z (m)
    torque: list[list[float]] = field(default_factory=list)
    position_all: list[list[float]] = field(default_factory=list)     # the four CNT components
    position_cmd_all: list[list[float]] = field(default_factory=list)
    force_all: list[list[float]] = field(default_factory=list)
    joints: list[list[float]] = field(default_factory=list)           # q (rad)
    switches: list[tuple[float, str]] = field(default_factory=list)
    wall_x: float = math.nan                 # the wall surface along the normal (m, CNT)
    k_vp: list[float] = field(default_factory=list)
    bits_per_period: float = math.nan        # measured on the bus over the timeline (exact stuffing)

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=float)


def _approach(t: float, travel: float) -> float:
    """P_cmd along the normal: 0 until 0.6 s, a ramp to ``travel`` at 3.6 s, then held."""
    s = (t - APPROACH_FROM_S) / (APPROACH_TO_S - APPROACH_FROM_S)
    return travel * min(1.0, max(0.0, s))


def _schedule(comparison: bool) -> list[tuple[float, Mode]]:
    if comparison:
        return [(COMPARISON_FORCE_FROM_S, Mode.FORCE)]
    return [(FCP_FROM_S, Mode.FORCE_CONSTRAINED_POSITION), (FORCE_FROM_S, Mode.FORCE)]


def _mode_at(plan: list[tuple[float, Mode]], t: float) -> Mode:
    """The normal component's mode at ``t``: the last switch of ``plan`` reached."""
    mode = Mode.POSITION
    for at, switched in plan:
        if t >= at - 1e-9:
            mode = switched
    return mode


async def run_trial(rig, world, setup: FingerSetup, gains: Gains, params: dict, *, comparison: bool,
                    progress=lambda fraction: None, bus_budget: bool = True) -> Trace:
    """Posture, then the timeline (the proposed modes, or position only for the comparison).
    ``bus_budget`` False: the loop does not check the rig's [bus] bit rate (the reference run
    on the paper's direct bus, which the virtual bus carries at any rate)."""
    period = rig.period_s
    travel, gap = params["travel_mm"] * 1e-3, params["wall_gap_mm"] * 1e-3
    world.place_object((0.12, 0.12, 0.05))        # the grasp object out of the way

    devices = {j: rig.servo(j) for j in setup.joints}
    devices[f"ft_{FINGER}"] = rig.ft(f"ft_{FINGER}")
    loop = ControlLoop(devices, StepTicker(rig.step, period), period,
                       bus_budget=rig_bus_budget(rig.spec, torque_commands=True) if bus_budget else None)
    posture = JointPosture(setup, START_POSTURE, g_dis=gains.g_dis)
    trace = Trace("position control (comparison)" if comparison else "proposed")
    try:
        loop.activate(posture)
        for _ in range(round((POSTURE_MOVE_S + POSTURE_HOLD_S) / period)):
            await loop.cycle()
            _alive(loop)
        # t = 0: the thumb rests beside the wall. The CNT frame is the pad's at this posture (as
        # measured by the encoders); the experimenter puts the plate `gap` ahead of the pad,
        # parallel to it (the world's truth of where the pad is).
        q = np.array([rig.servo(j).position for j in setup.joints]) / setup.gear_ratios
        cnt = setup.contact_frame(q)
        origin, pad_axes = world.pad_frame(FINGER)
        world.place_wall(origin + (gap + world.wall_half_thickness()) * pad_axes[:, 2], normal=-pad_axes[:, 2])
        ctl = FingerForcePosition(setup, gains, force_limit=params["f_max"], q=q, base_R_cnt=cnt,
                                  base_p_cnt=setup.kinematics().forward(q)[0], modes=Mode.POSITION)
        loop.switch(posture, ctl)
        trace.k_vp = list(ctl.k_vp)
        end = COMPARISON_END_S if comparison else END_S
        plan = _schedule(comparison)
        cycles = round(end / period)
        counters, syncs = rig.pump.counters, rig.sync_stats.syncs
        bits = counters.bits_in + counters.bits_out
        for k in range(cycles):
            t = k * period
            mode = _mode_at(plan, t)
            if ctl.modes.modes[NORMAL] != mode:
                ctl.set_modes([mode, Mode.POSITION, Mode.POSITION, Mode.POSITION])
                trace.switches.append((t, mode.name))
            ctl.position_cmd = ctl.hold.copy()
            ctl.position_cmd[NORMAL] += _approach(t, travel)
            force = params["f_max"] if (comparison or t < STEP_AT_S) else params["f_step"]
            ctl.force_cmd = np.array([force, 0.0, 0.0, 0.0])
            await loop.cycle()
            _alive(loop)
            trace.t.append(t)
            trace.position_cmd.append(float(ctl.position_cmd[NORMAL]))
            trace.position.append(float(ctl.position[NORMAL]))
            trace.force.append(float(ctl.force[NORMAL]))
            trace.force_true.append(world.contact_normal_force(FINGER))
            trace.target.append(float(ctl.modes.target[NORMAL]))
            trace.force_cmd.append(force)
            trace.mode.append(int(ctl.modes.modes[NORMAL]))
            trace.tangential_error.append(float(np.hypot(*(ctl.position[1:3] - ctl.position_cmd[1:3]))))
            trace.torque.append(ctl.torque.tolist())
            trace.position_all.append(ctl.position.tolist())
            trace.position_cmd_all.append(ctl.position_cmd.tolist())
            trace.force_all.append(ctl.force.tolist())
            trace.joints.append(ctl.q.tolist())
            if k % 50 == 0:
                progress(k / cycles)
        trace.bits_per_period = ((counters.bits_in + counters.bits_out - bits)
                                 / max(1, rig.sync_stats.syncs - syncs))
    finally:
        loop.close()
    trace.wall_x = gap
    return trace


def _alive(loop: ControlLoop) -> None:
    if not loop.active:
        raise ExperimentError(f"the controller was stopped: {loop.events[-1].detail if loop.events else 'no reason given'}")


# -- evaluation -----------------------------------------------------------------------------

def _window(trace: Trace, a: float, b: float) -> np.ndarray:
    t = trace.array("t")
    return (t >= a - 1e-9) & (t < b - 1e-9)


def first_contact(trace: Trace) -> float:
    t, f = trace.array("t"), trace.array("force")
    idx = np.flatnonzero(f > CONTACT_FORCE_N)
    return float(t[idx[0]]) if idx.size else math.nan


@dataclass(frozen=True)
class StepFit:
    time_constant_s: float     # first-order fit F0 + (F1 - F0)(1 - j e^{-t/tau}) ... see fit_step
    jump: float                # share of the step reached in the first tick (the fit's j: 1 - j)
    t63_s: float               # first time the force passes 63.2 % of the step (interpolated)
    overshoot: float           # beyond the target, share of the step
    rms_residual_n: float


def fit_step(trace: Trace, at: float, before: float, after: float) -> StepFit:
    """Fit F(t) = after - (after - before) * c * exp(-t / tau) to the STEP_FIT_S after the
    step (t from the step; c < 1 allows the immediate jump a force loop has on a stiff
    contact, paper3_modes). scipy's curve_fit, started at the paper's 30 ms."""
    from scipy.optimize import curve_fit

    t, f = trace.array("t"), trace.array("force")
    sel = (t > at + 1e-9) & (t <= at + STEP_FIT_S + 1e-9)
    ts, fs = t[sel] - at, f[sel]
    size = after - before

    def model(x, tau, c):
        return after - size * c * np.exp(-x / tau)

    (tau, c), _ = curve_fit(model, ts, fs, p0=(PAPER_TIME_CONSTANT_S, 1.0), bounds=((1e-4, 0.0), (1.0, 2.0)))
    progress = np.concatenate([[0.0], (fs - before) / size])
    times = np.concatenate([[0.0], ts])
    above = np.flatnonzero(progress >= 1.0 - math.exp(-1.0))
    if above.size:
        i = above[0]
        x0, x1, y0, y1 = times[i - 1], times[i], progress[i - 1], progress[i]
        t63 = float(x0 + (1.0 - math.exp(-1.0) - y0) * (x1 - x0) / (y1 - y0)) if y1 != y0 else float(x1)
    else:
        t63 = math.nan
    residual = float(np.sqrt(np.mean((model(ts, tau, c) - fs) ** 2)))
    return StepFit(float(tau), float(1.0 - c), t63, max(0.0, float(np.max(progress)) - 1.0), residual)


def predicted_time_constants(setup: FingerSetup, gains: Gains, period_s: float) -> list[float]:
    """The slowest force-mode pole of paper3_stability's one-axis loop on the fingertip layer
    (s), for the normal's mass with the other components free and held."""
    out = []
    for mass in setup.checked_masses():
        case = loop_poles(mass=mass, nominal_mass=mass, g_dis=gains.g_dis, period=period_s,
                          kappa=gains.k_pf * PAPER_K_PF_UNIT, k_pp=gains.k_pp, k_vp=gains.k_vp, mode="force",
                          env_stiffness=setup.pad_stiffness, env_damping=setup.pad_damping, delay_samples=0,
                          dob_discretisation=DOB_DISCRETISATION)
        s = np.log(case.poles.astype(complex)) / period_s
        out.append(float(1.0 / np.min(-s.real)))
    return out


@dataclass(frozen=True)
class FingerStepModel:
    """The force step of the whole finger's sampled loop without gear friction (finger_step_model)."""

    fit: StepFit
    spectral_radius: float
    period_s: float
    times_s: np.ndarray          # after the step, the run's tick grid
    response: np.ndarray         # share of the step at those times


def finger_step_model(setup: FingerSetup, gains: Gains, period_s: float, *, q=START_POSTURE,
                      pad_stiffness: float | None = None) -> FingerStepModel:
    """The force step as run here, on the whole finger, linearised and without gear friction.

    Unlike the one-axis loop of paper3_stability (a single mass: its two cases bracket the
    finger at 16 and 76 ms), this is the four joints: each joint the nominal inertia J_n the
    observer assumes (MuJoCo's mass matrix at the start posture has it on the diagonal within
    7 %; with the full matrix instead the fitted step differs by 0.1 ms), the fingertip layer
    (``pad_stiffness``, the finger's damping) between the fingertip point and the rigid wall
    along CNT x (a point contact: no moment about the fingertip point; the flat pad rocks on
    its edges), integrated exactly over the period with the torque held. The controller as
    FingerForcePosition runs it at ``q``: eqs. 6-7 (linearised: P = J_s q), the normal in
    force mode (eq. 8), y, z and the tilt in position mode (eqs. 9-10, K_VP per component),
    eq. 5, the observer of eqs. 2-4 with DOB_DISCRETISATION, lock-step (the command acts over
    the period after the reading).
    The unit step's response is fitted as the run's (fit_step).

    What it shows (docs/rig_model.md): at 9 ms this loop steps in about 28 ms, as at the
    paper's 0.25 ms; the period is not what slows the emulated step, the gear friction is."""
    from scipy.linalg import expm

    q = np.asarray(q, dtype=float)
    k = setup.pad_stiffness if pad_stiffness is None else float(pad_stiffness)
    c = setup.pad_damping
    cnt = setup.contact_frame(q)
    rotate = np.zeros((6, 6))
    rotate[:3, :3] = rotate[3:, 3:] = cnt.T
    jac = (rotate @ setup.kinematics().jacobian(q))[list(COMPONENTS)]
    normal = jac[NORMAL]
    inertia = setup.nominal_inertia
    n = inertia.size
    k_vp = np.array(gains.k_vp_axes(setup.task_inertia(q)))
    kappa = gains.k_pf * PAPER_K_PF_UNIT
    b = float(observer_gain(gains.g_dis, period_s, DOB_DISCRETISATION))
    # plant J_n q'' = tau - J_x^T (k x + c x'), x = J_x q; the torque held over the period
    a = np.zeros((3 * n, 3 * n))
    a[:n, n:2 * n] = np.eye(n)
    a[n:2 * n, :n] = -np.outer(normal, normal) * k / inertia[:, None]
    a[n:2 * n, n:2 * n] = -np.outer(normal, normal) * c / inertia[:, None]
    a[n:2 * n, 2 * n:] = np.diag(1.0 / inertia)
    exp = expm(a * period_s)
    phi, gamma = exp[:2 * n, :2 * n], exp[:2 * n, 2 * n:]

    def tick(state: np.ndarray, force_cmd: float) -> tuple[np.ndarray, float]:
        # state: q, q', q' of the tick before, the observer's estimate, the torque last issued
        qs, qd, qd_prev, estimate, issued = np.split(state, 5)
        p, pd = jac @ qs, jac @ qd
        force = k * p[NORMAL] + c * pd[NORMAL]
        target = k_vp * (gains.k_pp * -p - pd)                       # eqs. 10, 12 (P_cmd = 0)
        target[NORMAL] = force_cmd                                    # eq. 8
        measured = np.zeros(len(COMPONENTS))
        measured[NORMAL] = force
        a_ref = jac.T @ (kappa * (target - measured)) / inertia       # eq. 5
        estimate = (1.0 - b) * estimate + b * (issued - inertia * (qd - qd_prev) / period_s)
        torque = inertia * a_ref + estimate
        moved = phi @ np.concatenate([qs, qd]) + gamma @ torque
        return np.concatenate([moved[:n], moved[n:], qd, estimate, torque]), force

    size = 5 * n
    matrix = np.column_stack([tick(unit, 0.0)[0] for unit in np.eye(size)])
    radius = float(np.max(np.abs(np.linalg.eigvals(matrix))))
    # the response on the run's tick grid: the first tick at or after the step issues the command
    first = math.ceil(STEP_AT_S / period_s - 1e-9) * period_s
    ticks = int(math.ceil((STEP_AT_S + STEP_FIT_S - first) / period_s)) + 1
    trace = Trace("finger model")
    state = np.zeros(size)
    for i in range(-3, ticks):
        force = 0.0
        if i >= 0:
            state, force = tick(state, 1.0)
        trace.t.append(first + i * period_s)
        trace.force.append(force)
    times = trace.array("t") - STEP_AT_S
    return FingerStepModel(fit_step(trace, STEP_AT_S, 0.0, 1.0), radius, period_s, times, trace.array("force"))


def step_ringing(trace: Trace, at: float, before: float, after: float) -> dict:
    """How much the force rings after the step (N): its least and largest value from the first
    tick at RISE_SHARE of the step to STEP_FIT_S after it, the RMS about ``after`` over
    RINGING_WINDOW_S, and the peak-to-peak of the settled force (1 s after the step to END_S,
    the stick-slip ripple)."""
    t, f = trace.array("t"), trace.array("force")
    after_step = (t > at + 1e-9) & (t <= at + STEP_FIT_S + 1e-9)
    risen = np.flatnonzero(after_step & (f >= before + RISE_SHARE * (after - before)))
    spread = f[risen[0]:np.flatnonzero(after_step)[-1] + 1] if risen.size else np.array([math.nan])
    late = f[_window(trace, at + RINGING_WINDOW_S[0], at + RINGING_WINDOW_S[1])]
    settled = f[_window(trace, at + 1.0, END_S)]
    return {"min_after_rise_N": float(np.min(spread)), "max_after_rise_N": float(np.max(spread)),
            "rms_about_command_N": float(np.sqrt(np.mean((late - after) ** 2))),
            "rms_window_s": list(RINGING_WINDOW_S),
            "settled_peak_to_peak_N": float(np.ptp(settled)),
            "contact_lost_ticks": contact_lost_ticks(trace)}


def contact_lost_ticks(trace: Trace) -> int:
    """Ticks from 0.2 s after the first contact to the end at which the world's pad-wall force
    is below CONTACT_FORCE_N: the pad bouncing off the wall (it is pressed throughout)."""
    t, truth = trace.array("t"), trace.array("force_true")
    contact = first_contact(trace)
    if not math.isfinite(contact):
        return 0
    return int(np.count_nonzero((t >= contact + 0.2) & (truth < CONTACT_FORCE_N)))


def max_tick_change(trace: Trace, name: str, at: float) -> float:
    sel = _window(trace, at - SWITCH_WINDOW_S, at + SWITCH_WINDOW_S)
    values = trace.array(name)[sel]
    return float(np.max(np.abs(np.diff(values)))) if values.size > 1 else math.nan


def _friction_note(params: dict) -> str:
    """Why the measured step is slower than the frictionless loop, for the check's criterion."""
    if params.get("presliding_mrad", 0.0) > 0.0:
        return (f"the 0.08 N m gear friction with {params['presliding_mrad']:g} mrad presliding still loads the joints "
                f"that turn 0.5 mm per N on the soft layer")
    return ("the 0.08 N m gear friction stalls the rise once (the joints must turn 0.5 mm per N on the soft layer; "
            "same at 1 ms)")


def evaluate(proposed: Trace, comparison: Trace, setup: FingerSetup, gains: Gains, params: dict,
             period_s: float) -> tuple[list[Check], dict]:
    f_max, f_step = params["f_max"], params["f_step"]
    impact = float(np.max(proposed.array("force")[_window(proposed, FCP_FROM_S, FORCE_FROM_S)]))
    impact_cmp = float(np.max(comparison.array("force")[_window(comparison, FCP_FROM_S, COMPARISON_FORCE_FROM_S)]))
    impact_true = float(np.max(proposed.array("force_true")[_window(proposed, FCP_FROM_S, FORCE_FROM_S)]))
    impact_cmp_true = float(np.max(comparison.array("force_true")[_window(comparison, FCP_FROM_S,
                                                                          COMPARISON_FORCE_FROM_S)]))
    contact, contact_cmp = first_contact(proposed), first_contact(comparison)
    held = proposed.array("force")[_window(proposed, 4.5, FORCE_FROM_S)]
    settled = proposed.array("force")[_window(proposed, STEP_AT_S + 1.0, END_S)]
    fit = fit_step(proposed, STEP_AT_S, f_max, f_step)
    predicted = predicted_time_constants(setup, gains, period_s)
    model = finger_step_model(setup, gains, period_s)
    model_paper_rate = finger_step_model(setup, gains, PAPER_PERIOD_S)
    lo, hi = (b * PAPER_TIME_CONSTANT_S for b in TIME_CONSTANT_BAND)
    model_lo, model_hi = (b * PAPER_TIME_CONSTANT_S for b in MODEL_TIME_CONSTANT_BAND)
    switch_times = [t for t, _ in proposed.switches]
    jumps = {f"{at:g} s": {"force_N": max_tick_change(proposed, "force", at),
                           "force_target_N": max_tick_change(proposed, "target", at),
                           "position_m": max_tick_change(proposed, "position", at)}
             for at in (FCP_FROM_S, FORCE_FROM_S)}
    worst_force_jump = max(max(j["force_N"], j["force_target_N"]) for j in jumps.values())
    worst_position_jump = max(j["position_m"] for j in jumps.values())
    checks = [
        Check("contact at the paper's collision time (t = 3.0 s)",
              abs(contact - COLLISION_S) <= 0.15 and abs(contact_cmp - COLLISION_S) <= 0.15,
              f"{contact:.3f} s (proposed), {contact_cmp:.3f} s (position control)",
              f"within 0.15 s of {COLLISION_S:g} s (force > {CONTACT_FORCE_N:g} N)"),
        Check("small impact force against the position-control comparison",
              impact <= 1.5 * f_max and impact <= 0.5 * impact_cmp,
              f"peak {impact:.3f} N (proposed) vs {impact_cmp:.3f} N (position control)",
              f"<= 1.5 F_max = {1.5 * f_max:.2f} N and <= half the comparison's peak"),
        Check("force-constrained position holds F_max against the wall",
              abs(float(np.mean(held)) - f_max) <= 0.05 * f_max,
              f"{float(np.mean(held)):.4f} N (mean 4.5-6 s)", f"F_max = {f_max:g} N within 5 %"),
        Check("force mode follows the commanded step",
              abs(float(np.mean(settled)) - f_step) <= 0.05 * f_step,
              f"{float(np.mean(settled)):.4f} N (mean {STEP_AT_S + 1:g}-{END_S:g} s)", f"{f_step:g} N within 5 %"),
        Check("force step time constant on the 1 Mbit/s CAN rig (9 ms loop, soft fingertip)",
              lo <= fit.time_constant_s <= hi and model_lo <= model.fit.time_constant_s <= model_hi,
              f"tau = {1e3 * fit.time_constant_s:.1f} ms (fit), 63 % after {1e3 * fit.t63_s:.1f} ms; the finger's loop "
              f"without gear friction {1e3 * model.fit.time_constant_s:.1f} ms at {1e3 * period_s:g} ms "
              f"({1e3 * model_paper_rate.fit.time_constant_s:.1f} ms at the paper's {1e3 * PAPER_PERIOD_S:g} ms)",
              f"measured {1e3 * lo:.0f}-{1e3 * hi:.0f} ms: {_friction_note(params)}; loop model "
              f"{1e3 * model_lo:.0f}-{1e3 * model_hi:.0f} ms (30 ms +-30 %)"),
        Check("mode switches at the paper's times (t = 2 and 6 s)",
              len(switch_times) == 2 and all(abs(a - b) <= period_s for a, b in zip(switch_times,
                                                                                   (FCP_FROM_S, FORCE_FROM_S))),
              ", ".join(f"{t:.3f} s {m}" for t, m in proposed.switches), "2 s and 6 s, within one period"),
        Check("no jumps at the mode switches",
              worst_force_jump <= MAX_FORCE_JUMP_N and worst_position_jump <= MAX_POSITION_JUMP_M,
              f"largest per-tick change within +-{SWITCH_WINDOW_S:g} s: force {worst_force_jump:.4f} N, "
              f"position {1e3 * worst_position_jump:.4f} mm",
              f"force <= {MAX_FORCE_JUMP_N:g} N, position <= {1e3 * MAX_POSITION_JUMP_M:g} mm per tick"),
    ]
    metrics = {
        "impact_peak_N": {"proposed": impact, "position_control": impact_cmp,
                          "proposed_world_truth": impact_true, "position_control_world_truth": impact_cmp_true},
        "first_contact_s": {"proposed": contact, "position_control": contact_cmp},
        "force_constrained_mean_N": float(np.mean(held)),
        "force_mode_mean_N": float(np.mean(settled)),
        "force_step": {"at_s": STEP_AT_S, "from_N": f_max, "to_N": f_step,
                       "time_constant_s": fit.time_constant_s, "first_tick_jump_share": fit.jump,
                       "t63_s": fit.t63_s, "overshoot_share": fit.overshoot, "fit_rms_residual_N": fit.rms_residual_n,
                       "loop_model_time_constant_s": {"other_components_free": predicted[0],
                                                      "other_components_held": predicted[1]},
                       "finger_model_no_gear_friction": {
                           "time_constant_s": model.fit.time_constant_s, "t63_s": model.fit.t63_s,
                           "overshoot_share": model.fit.overshoot, "spectral_radius": model.spectral_radius,
                           "paper_period_time_constant_s": model_paper_rate.fit.time_constant_s,
                           "paper_period_t63_s": model_paper_rate.fit.t63_s},
                       "rigid_contact_formula_s": (1 + gains.k_pf * PAPER_K_PF_UNIT)
                                                  / (gains.k_pf * PAPER_K_PF_UNIT * gains.g_dis),
                       "ringing": step_ringing(proposed, STEP_AT_S, f_max, f_step)},
        "switches": [{"t_s": t, "to": m} for t, m in proposed.switches],
        "switch_jumps": jumps,
        "max_tangential_error_m": float(np.max(proposed.array("tangential_error")[_window(proposed, 0.0, END_S)])),
        "fingertip_mass_along_normal_kg": list(setup.checked_masses()),
        "k_vp_per_component": proposed.k_vp,
        "nominal_joint_inertia_kg_m2": dict(zip(setup.joints, setup.nominal_inertia.tolist())),
        "observer": {"discretisation": DOB_DISCRETISATION,
                     "stuck_joint_ramp_rate_per_s": float(stuck_ramp_rate(gains.g_dis, period_s, DOB_DISCRETISATION)),
                     "stuck_joint_ramp_rate_lowpass_per_s": float(stuck_ramp_rate(gains.g_dis, period_s, "lowpass"))},
        "gains": {"g_dis_rad_s": gains.g_dis, "paper_g_dis_range_rad_s": list(PAPER_G_DIS_RANGE_RAD_S),
                  "g_dis_times_period": gains.g_dis * period_s, "k_pp": gains.k_pp, "k_vp": gains.k_vp, "k_pf": gains.k_pf,
                  "kappa": gains.k_pf * PAPER_K_PF_UNIT, "crossfade_s": gains.crossfade_s},
        "wall_gap_m": proposed.wall_x, "travel_m": params["travel_mm"] * 1e-3,
    }
    return checks, metrics


# -- the reference run on the paper's direct bus ---------------------------------------------

def reference_world_options(params: dict) -> dict:
    """The hand's world for the reference run: the CAN run's options (gear friction, pads),
    the fingertip layer at ``reference_pad_stiffness`` and the physics step the stiffer layer
    needs at the reference period (reference_physics_dt)."""
    from handbus.firmware_sim.world import HandWorld

    stiffness = params["reference_pad_stiffness"]
    finger = HandWorld.packaged(pad_stiffness=stiffness).grasp_geometry().fingers[FINGER]
    return dict(world_options(params), pad_stiffness=stiffness,
                physics_dt=reference_physics_dt(params["reference_period_ms"] * 1e-3, finger))


def reference_physics_dt(period_s: float, finger) -> float:
    """The largest whole fraction of ``period_s`` at which ``finger``'s layer spring-mass steps
    at most MAX_LAYER_STEP_PHASE (omega h) per physics step, as the CAN rig's does."""
    return period_s / max(1, math.ceil(finger.layer_step_phase(period_s) / MAX_LAYER_STEP_PHASE - 1e-9))


def evaluate_reference(trace: Trace, can_step: dict, setup: FingerSetup, gains: Gains, params: dict,
                       spec, physics_dt: float) -> tuple[Check, dict]:
    """The reference run's force step against the paper's 30 ms (REFERENCE_BAND on the fitted
    tau, as the CAN rig's check; the time to 63 % is reported beside it, and must beat the CAN
    rig's), with what the same frames would need of a bus."""
    period = params["reference_period_ms"] * 1e-3
    f_max, f_step = params["f_max"], params["f_step"]
    fit = fit_step(trace, STEP_AT_S, f_max, f_step)
    settled = float(np.mean(trace.array("force")[_window(trace, STEP_AT_S + 1.0, END_S)]))
    lo, hi = (b * PAPER_TIME_CONSTANT_S for b in REFERENCE_BAND)
    report = rig_bus_budget(spec, torque_commands=True).report(period)
    model = finger_step_model(setup, gains, period)
    check = Check(
        "force step time constant near the paper's 30 ms, on its direct bus (reference run)",
        lo <= fit.time_constant_s <= hi and fit.t63_s < can_step["t63_s"] and abs(settled - f_step) <= 0.05 * f_step,
        f"tau = {1e3 * fit.time_constant_s:.1f} ms (fit), 63 % after {1e3 * fit.t63_s:.1f} ms, settles at "
        f"{settled:.3f} N; {1e3 * period:g} ms loop, {setup.pad_stiffness:g} N/m fingertip (the CAN rig: "
        f"{1e3 * can_step['time_constant_s']:.1f} ms, 63 % after {1e3 * can_step['t63_s']:.1f} ms)",
        f"tau {1e3 * lo:.0f}-{1e3 * hi:.0f} ms (30 ms +-30 %), 63 % sooner than on the CAN rig, "
        f"{f_step:g} N within 5 %")
    metrics = {
        "period_s": period, "pad_stiffness_N_per_m": setup.pad_stiffness, "pad_damping_N_s_per_m": setup.pad_damping,
        "physics_dt_s": physics_dt,
        "time_constant_s": fit.time_constant_s, "t63_s": fit.t63_s, "first_tick_jump_share": fit.jump,
        "overshoot_share": fit.overshoot, "fit_rms_residual_N": fit.rms_residual_n,
        "force_mode_mean_N": settled,
        "force_constrained_mean_N": float(np.mean(trace.array("force")[_window(trace, 4.5, FORCE_FROM_S)])),
        "impact_peak_N": float(np.max(trace.array("force")[_window(trace, FCP_FROM_S, FORCE_FROM_S)])),
        "finger_model_no_gear_friction_time_constant_s": model.fit.time_constant_s,
        "finger_model_no_gear_friction_t63_s": model.fit.t63_s,
        "bits_per_period": report.total_bits, "bit_rate_needed": report.total_bits / period,
        "can_utilisation": report.utilisation, "measured_bus_bits_per_period": trace.bits_per_period,
        "ringing": step_ringing(trace, STEP_AT_S, f_max, f_step),
    }
    return check, metrics


def bus_budget_metrics(spec, period_s: float) -> dict:
    """The rig's frames at its period and at the paper's 0.25 ms (which must be refused)."""
    budget = rig_bus_budget(spec, torque_commands=True)
    rep = budget.report(period_s)
    paper = budget.report(0.25e-3)
    try:
        budget.check(0.25e-3)
        refusal = None
    except BusBudgetError as exc:
        refusal = str(exc)
    return {"period_s": period_s, "bits_per_period": rep.total_bits, "capacity_bits": rep.capacity_bits,
            "utilisation": rep.utilisation, "max_rate_hz": rep.max_rate_hz, "describe": rep.describe(),
            "paper_0.25ms_bits_per_period": paper.total_bits, "paper_0.25ms_utilisation": paper.utilisation,
            "paper_0.25ms_bit_rate_needed": paper.total_bits / 0.25e-3, "paper_0.25ms_refused": refusal}


# -- the figure -----------------------------------------------------------------------------

_MODE_COLOURS = {int(Mode.POSITION): "#dde8f6", int(Mode.FORCE_CONSTRAINED_POSITION): "#f8ecd4",
                 int(Mode.FORCE): "#e2f2df"}
_MODE_NAMES = {int(Mode.POSITION): "position", int(Mode.FORCE_CONSTRAINED_POSITION): "force-constrained position",
               int(Mode.FORCE): "force"}


def _shade_modes(ax, trace: Trace) -> None:
    t, mode = trace.array("t"), np.asarray(trace.mode)
    start = 0
    for i in range(1, len(mode) + 1):
        if i == len(mode) or mode[i] != mode[start]:
            ax.axvspan(t[start], t[i - 1] + (t[1] - t[0]), color=_MODE_COLOURS[int(mode[start])], lw=0, zorder=0)
            start = i


def plot(proposed: Trace, comparison: Trace, fit: dict, params: dict, period_s: float, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(3, 2, figsize=(13.0, 10.5))
    for col, trace in enumerate((proposed, comparison)):
        t = trace.array("t")
        ax = axes[0, col]
        _shade_modes(ax, trace)
        ax.plot(t, 1e3 * trace.array("position_cmd"), "r--", lw=1.3, label="P_cmd (x, CNT)")
        ax.plot(t, 1e3 * trace.array("position"), "b-", lw=1.2, label="P (x, eq. 7)")
        ax.axhline(1e3 * trace.wall_x, color="k", lw=1.0, ls=":", label="wall surface")
        ax.set_ylabel("fingertip position x [mm]")
        ax.legend(loc="upper left", fontsize=8)
        ax = axes[1, col]
        _shade_modes(ax, trace)
        ax.plot(t, trace.array("force"), "b-", lw=1.2, label="F (x, F/T via eq. 6)")
        if col == 0:
            ax.plot(t, trace.array("target"), color="darkorange", lw=1.0, ls="--",
                    label="force target (cross-faded, eqs. 8-12)")
            ax.axhline(params["f_max"], color="gray", lw=0.9, ls=":", label=f"F_max = {params['f_max']:g} N")
        ax.set_ylabel("fingertip force x [N]")
        ax.set_xlabel("time [s]")
        ax.legend(loc="upper left", fontsize=8)
        for a in axes[:2, col]:
            a.set_xlim(0, t[-1] + period_s)
            a.grid(True, alpha=0.3)
    axes[0, 0].set_title("Fig. 9 (a) proposed: position")
    axes[1, 0].set_title("Fig. 9 (b) proposed: force (impact at t = 3.0 s, step at t = 7.6 s)")
    axes[0, 1].set_title("Fig. 10 (a) position control: position")
    axes[1, 1].set_title("Fig. 10 (b) position control: force (force mode from t = 5.5 s)")

    ax = axes[2, 0]
    t, f = proposed.array("t"), proposed.array("force")
    sel = (t >= STEP_AT_S - 0.05) & (t <= STEP_AT_S + 0.3)
    ax.plot(1e3 * (t[sel] - STEP_AT_S), f[sel], "bo-", ms=3.5, lw=1.0, label=f"F (every {1e3 * period_s:g} ms tick)")
    ax.step(1e3 * (t[sel] - STEP_AT_S), proposed.array("force_cmd")[sel], "r--", where="post", lw=1.2,
            label="F_cmd")
    x = np.linspace(0.0, 300.0, 200)
    tau, jump = fit["time_constant_s"], fit["first_tick_jump_share"]
    size = params["f_step"] - params["f_max"]
    ax.plot(x, params["f_step"] - size * (1 - jump) * np.exp(-x / (1e3 * tau)), color="green", lw=1.2,
            label=f"first-order fit: tau = {1e3 * tau:.1f} ms")
    model = params.get("finger_model")
    if model is not None:
        ax.plot(1e3 * model.times_s, params["f_max"] + size * model.response, color="gray", lw=1.0, ls="-.",
                label=f"finger loop model, no gear friction: tau = {1e3 * model.fit.time_constant_s:.1f} ms")
    reference, reference_fit = params.get("reference"), params.get("reference_fit")
    if reference is not None:
        rt, rf = reference.array("t"), reference.array("force")
        rsel = (rt >= STEP_AT_S - 0.05) & (rt <= STEP_AT_S + 0.3)
        ax.plot(1e3 * (rt[rsel] - STEP_AT_S), rf[rsel], color="purple", lw=1.3,
                label=f"paper's direct bus (reference: {1e3 * reference_fit['period_s']:g} ms, "
                      f"{reference_fit['pad_stiffness_N_per_m'] / 1e3:g} kN/m fingertip): "
                      f"tau = {1e3 * reference_fit['time_constant_s']:.1f} ms")
    if not params.get("presliding_mrad"):      # the Coulomb friction's stall (docs/rig_model.md)
        ax.annotate("stall: the distal joints reverse and stick\n(gear friction 0.08 N m per joint) until\n"
                    "the observer integrates through it", xy=(120, 1.27), xytext=(140, 0.64), fontsize=7.5,
                    arrowprops=dict(arrowstyle="->", lw=0.8))
    ax.set_xlim(-50, 300)
    ax.set_xlabel("time after the step at t = 7.6 s [ms]")
    ax.set_ylabel("fingertip force x [N]")
    ax.set_title("Fig. 9 (c) force step response (paper: tau about 30 ms)")
    ax.set_ylim(params["f_max"] - 0.75 * size, params["f_step"] + 0.5 * size)
    ax.legend(loc="lower right", fontsize=7)
    ax.grid(True, alpha=0.3)

    ax = axes[2, 1]
    ax.axis("off")
    handles = [Patch(color=c, label=f"{_MODE_NAMES[m]} mode") for m, c in _MODE_COLOURS.items()]
    ax.legend(handles=handles, loc="upper left", fontsize=9, title="control mode of the x component")
    ax.text(0.0, 0.55, params["summary"], fontsize=9, family="monospace", va="top", transform=ax.transAxes)
    fig.suptitle(f"wall-push (third paper, Figs. 9-10): the thumb of the emulated three-finger hand\n"
                 f"DOB + robust acceleration control in torque mode (eqs. 1-7), modes of eqs. 8-12, "
                 f"{1e3 * period_s:g} ms loop (what 1 Mbit/s CAN carries)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# -- the experiment -------------------------------------------------------------------------

def _period(params: dict) -> float:
    return params["period_ms"] * 1e-3


def world_options(params: dict) -> dict:
    """The hand's world options from the params: presliding_mrad 0 keeps the model's Coulomb
    frictionloss, > 0 the presliding model with that theta_p; dome_pads 1 the domed pad face
    (one contact point: a flat pad touches the wall at its edges and rocks between them)."""
    options = {"pad_face": "dome"} if params.get("dome_pads", 0.0) else {}
    theta_mrad = params.get("presliding_mrad", 0.0)
    if theta_mrad:
        options.update(gear_friction="presliding", presliding_rad=theta_mrad * 1e-3,
                       presliding_damping_ratio=params.get("presliding_damping_ratio", DEFAULT_DAMPING_RATIO))
    return options


def gear_friction_metrics(world, params: dict) -> dict:
    """Which gear friction the run had (the hand's finger joints)."""
    model = getattr(world, "gear_friction", None)
    if model is None:
        return {"model": "coulomb (MuJoCo frictionloss)", "presliding_mrad": params.get("presliding_mrad", 0.0)}
    return {"model": "presliding (LuGre bristle, no Stribeck)", "presliding_mrad": 1e3 * model.presliding_rad,
            "damping_ratio": model.damping_ratio, "coulomb_N_m": sorted(set(model.coulomb.tolist())),
            "stiffness_N_m_per_rad": dict(zip(model.joints, model.stiffness.tolist())),
            "bristle_damping_N_m_s_per_rad": dict(zip(model.joints, model.damping.tolist()))}


def validate(params: dict[str, float]) -> None:
    """Before anything moves: the forces in order, the period on the bus, the gains stable."""
    from handbus.errors import ConfigError
    from handbus.rig_file import load_rig
    from handbus.firmware_sim.world import HandWorld

    if not params["f_step"] > params["f_max"]:
        raise ValueError(f"--param f_step ({params['f_step']:g} N) must be above f_max ({params['f_max']:g} N): "
                         f"the force step goes up from F_max")
    if not params["travel_mm"] > params["wall_gap_mm"]:
        raise ValueError(f"--param travel_mm ({params['travel_mm']:g}) must exceed wall_gap_mm "
                         f"({params['wall_gap_mm']:g}): P_cmd goes through the wall")
    period = _period(params)
    spec = load_rig(RIG_PATH)
    try:
        rig_bus_budget(spec, torque_commands=True).check(period)
    except BusBudgetError as exc:
        raise ValueError(f"--param period_ms {params['period_ms']:g}: {exc}") from None
    steps = period / spec.sim.physics_dt
    if abs(steps - round(steps)) > 1e-6:
        raise ValueError(f"--param period_ms {params['period_ms']:g} is not a whole number of the "
                         f"{spec.sim.physics_dt * 1e3:g} ms physics steps")
    setup = FingerSetup.of(HandWorld.packaged())
    if params.get("presliding_mrad", 0.0) > 0.0:
        try:            # the presliding model refuses a theta_p its explicit update cannot take
            HandWorld.packaged(physics_dt=spec.sim.physics_dt, **world_options(params))
        except ConfigError as exc:
            raise ValueError(f"--param presliding_mrad {params['presliding_mrad']:g}, presliding_damping_ratio "
                             f"{params['presliding_damping_ratio']:g}: {exc}") from None
    reference = FingerSetup.of(HandWorld.packaged(pad_stiffness=params["reference_pad_stiffness"]))
    for where, finger, ms in (("", setup, params["period_ms"]),
                              (f" (reference run, {params['reference_pad_stiffness']:g} N/m fingertip)", reference,
                               params["reference_period_ms"])):
        try:
            check_loop(finger, Gains.of(params), ms * 1e-3)
        except ValueError as exc:
            raise ValueError(f"gains g_dis {params['g_dis']:g}, k_pp {params['k_pp']:g}, k_vp {params['k_vp']:g}, "
                             f"k_pf {params['k_pf']:g} at {ms:g} ms{where}: {exc}") from None


async def run(ctx: ExperimentContext, params: dict[str, float]) -> ExperimentResult:
    from handbus.protocol.cia402 import Mode as DriveMode

    period = _period(params)
    gains = Gains.of(params)
    traces: list[Trace] = []
    simulated = 0.0
    reference_options = reference_world_options(params)
    # (label, comparison, on the CAN rig, period, world options, share of the wall time at the
    # start and end: the reference run's short ticks take most of it)
    trials = (("proposed modes", False, True, period, world_options(params), 0.0, 0.15),
              ("position control (comparison)", True, True, period, world_options(params), 0.15, 0.25),
              ("paper's direct bus (reference)", False, False, params["reference_period_ms"] * 1e-3,
               reference_options, 0.25, 1.0))
    for label, comparison, on_can, trial_period, options, start, end in trials:
        ctx.progress(f"{label}: bringing the rig up", start)
        async with opened_rig(ctx, rig_path=RIG_PATH, period_s=trial_period, world_options=options) as opened:
            rig, world = opened.rig, opened.world
            trial_setup = FingerSetup.of(world)
            if on_can:
                setup, friction, can_spec = trial_setup, gear_friction_metrics(world, params), rig.spec
            else:
                reference_setup = trial_setup          # the stiffer fingertip's finger
            await _prepare(rig, trial_setup, DriveMode.CYCLIC_SYNC_TORQUE)
            traces.append(await run_trial(
                rig, world, trial_setup, gains, params, comparison=comparison, bus_budget=on_can,
                progress=lambda f, label=label, a=start, b=end: ctx.progress(label, a + (b - a) * f)))
            simulated += world.time
    ctx.progress("evaluating", 0.99)
    proposed, comparison, reference = traces
    checks, metrics = evaluate(proposed, comparison, setup, gains, params, period)
    reference_check, metrics["reference_direct_bus"] = evaluate_reference(
        reference, metrics["force_step"], reference_setup, gains, params, can_spec, reference_options["physics_dt"])
    checks.insert(next(i for i, c in enumerate(checks) if c.name.startswith("force step")) + 1, reference_check)
    budget = bus_budget_metrics(can_spec, period)
    checks.insert(0, Check("bus budget: the rig's period fits 1 Mbit/s, the paper's 0.25 ms does not",
                           budget["utilisation"] <= 0.9 and budget["paper_0.25ms_refused"] is not None,
                           f"{budget['bits_per_period']:.0f} of {budget['capacity_bits']:.0f} bits per "
                           f"{1e3 * period:g} ms ({100 * budget['utilisation']:.1f} %); 0.25 ms needs "
                           f"{budget['paper_0.25ms_bit_rate_needed'] / 1e6:.1f} Mbit/s",
                           "<= 90 % of the bit rate (BusBudget); 0.25 ms refused"))
    metrics["bus_budget"] = budget
    metrics["gear_friction"] = friction
    metrics["measured_bus_bits_per_period"] = proposed.bits_per_period
    fit, ref = metrics["force_step"], metrics["reference_direct_bus"]
    imp = metrics["impact_peak_N"]
    summary = "\n".join([
        f"loop period      {1e3 * period:g} ms ({1 / period:.0f} Hz); bus {100 * budget['utilisation']:.1f} %",
        f"                 of 1 Mbit/s (paper's 0.25 ms: {budget['paper_0.25ms_bit_rate_needed'] / 1e6:.1f} Mbit/s)",
        f"g_dis            {gains.g_dis:g} rad/s, K_PP {gains.k_pp:g}, K_VP {gains.k_vp:g}, K_PF {gains.k_pf:g}",
        f"impact peak      {imp['proposed']:.2f} N proposed / {imp['position_control']:.2f} N position",
        f"first contact    {metrics['first_contact_s']['proposed']:.3f} s / "
        f"{metrics['first_contact_s']['position_control']:.3f} s",
        f"force step       {params['f_max']:g} -> {params['f_step']:g} N: tau {1e3 * fit['time_constant_s']:.1f} ms "
        f"(fit)",
        f"                 63 % at {1e3 * fit['t63_s']:.1f} ms; no gear friction (model) "
        f"{1e3 * fit['finger_model_no_gear_friction']['time_constant_s']:.1f} ms",
        f"direct bus       {1e3 * ref['period_s']:g} ms loop, {ref['pad_stiffness_N_per_m']:g} N/m fingertip: "
        f"tau {1e3 * ref['time_constant_s']:.1f} ms,",
        f"  (reference)    63 % at {1e3 * ref['t63_s']:.1f} ms; CAN would need {ref['bit_rate_needed'] / 1e6:.1f} Mbit/s",
        f"fingertip mass   {metrics['fingertip_mass_along_normal_kg'][0]:.2f}-"
        f"{metrics['fingertip_mass_along_normal_kg'][1]:.2f} kg along the pad normal",
        "gear friction    0.08 N m, " + ("Coulomb (MuJoCo frictionloss)" if "damping_ratio" not in friction else
                                          f"presliding {friction['presliding_mrad']:g} mrad, "
                                          f"zeta {friction['damping_ratio']:g}"),
    ])
    finger_model = finger_step_model(setup, gains, period)
    figure = plot(proposed, comparison, fit, dict(params, summary=summary, finger_model=finger_model,
                                                  reference=reference, reference_fit=metrics["reference_direct_bus"]),
                  period, Path(ctx.out_dir) / f"{NAME}.png")
    ctx.progress("done", 1.0)
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=float(simulated))


async def _prepare(rig, setup: FingerSetup, mode) -> None:
    """Tare every F/T board and baseline the tactile arrays with the fingers open, enable the
    finger's servos in cyclic synchronous torque (the others stay disabled)."""
    import asyncio

    async with rig.ticking():
        await asyncio.gather(*(rig.ft(n.name).tare(50, progress=False) for n in rig.spec.nodes_of("ft_board")))
        for joint in setup.joints:
            await rig.servo(joint).enable(mode)


EXPERIMENT = Experiment(
    name=NAME,
    paper="third paper, Figs. 9-10",
    summary="thumb pushes a wall: position, force-constrained position and force modes with cross-faded "
            "switching (eqs. 8-12) over the DOB in torque mode (eqs. 1-7); impact vs position control, "
            "force step time constant",
    params=(
        Param("f_max", 0.5, "N", "F_max of the force-constrained position mode (and the force command until the "
              "step)", exclusive_minimum=0.0, maximum=4.0),
        Param("f_step", 1.5, "N", "force command after the step at t = 7.6 s", exclusive_minimum=0.0, maximum=4.0),
        Param("g_dis", 140.0, "rad/s", "disturbance observer cutoff (paper: 120-160)", exclusive_minimum=0.0,
              maximum=1000.0),
        Param("k_pp", PAPER_K_PP, "1/s", "position gain K_PP (eqs. 10, 12)", minimum=0.0),
        Param("k_vp", PAPER_K_VP, "N s/m", "velocity gain K_VP (eqs. 10, 12)", minimum=0.0),
        Param("k_pf", PAPER_K_PF, "paper units", "force gain K_PF (eqs. 8-11; x 1/4800 in SI, paper3_modes)",
              exclusive_minimum=0.0),
        Param("crossfade_s", 0.1, "s", "cross-fade time of a mode switch (Fig. 5 SW1/SW2)", exclusive_minimum=0.0,
              maximum=1.0),
        Param("wall_gap_mm", 8.0, "mm", "wall surface ahead of the fingertip at t = 0 (contact at 3.0 s with the "
              "defaults)", exclusive_minimum=0.0, maximum=30.0),
        Param("travel_mm", 10.0, "mm", "P_cmd travel from t = 0.6 to 3.6 s (through the wall)",
              exclusive_minimum=0.0, maximum=40.0),
        Param("period_ms", 9.0, "ms", "control period = SYNC period (the rig's bus allows >= 8.83 ms)",
              minimum=0.25, maximum=20.0),
        Param("reference_period_ms", REFERENCE_PERIOD_MS, "ms", "control period of the reference run on the "
              "paper's direct bus (no bus budget: the paper's 0.25 ms takes about 4 times the wall time of 1 ms)",
              minimum=0.25, maximum=9.0),
        Param("reference_pad_stiffness", REFERENCE_PAD_STIFFNESS, "N/m", "fingertip layer of the reference run "
              "(the CAN rig's is 2000 N/m, what its 9 ms loop is stable on)", exclusive_minimum=0.0, maximum=1e6),
        Param("presliding_mrad", 0.0, "mrad", "gear friction's presliding displacement at the joint: 0 = MuJoCo's "
              "Coulomb frictionloss (Table I's 0.08 N m), > 0 = the presliding (LuGre) model with that theta_p",
              minimum=0.0, maximum=20.0),
        Param("presliding_damping_ratio", DEFAULT_DAMPING_RATIO, "", "bristle damping of the presliding model "
              "(damping ratio against the joint's armature; with presliding_mrad > 0 only)", minimum=0.0,
              maximum=2.0),
        Param("dome_pads", 0.0, "", "1 = domed pad faces (world option pad_face='dome'), 0 = the flat pads",
              minimum=0.0, maximum=1.0),
    ),
    run=run,
    validate=validate,
)

__all__ = ["EXPERIMENT", "FingerForcePosition", "JointPosture", "FingerSetup", "Gains", "fit_step"]
