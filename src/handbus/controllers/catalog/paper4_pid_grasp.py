"""The fourth paper's grasp-force PI-D on a velocity-mode two-finger gripper: eq. 10 gives
the command force, eq. 9 the motor torque, eq. 1 (the velocity-torque transformer) the
velocity command for the amplifier (handbus.controllers.laws.grasp_force_pid,
velocity_torque; the stability check is handbus.controllers.laws.stability.check_grasp_force_pid).

The paper's numbers are for its own hand; on the reference gripper (handbus.experiments.force_step
says how each constant is found):
- Jacobian (eq. 9): both fingertips ride on the one motor, each k2 m per motor radian along
  its grasp direction, so tau = 2 k2 lambda_c.
- lambda (eq. 11) is the mean of the fingertip boards' Fz; p_dot_g (eq. 10) is one fingertip's
  closing speed, k2 * motor speed.
- J_eff and B_eff (eq. 1), the transformer's virtual joint, are designed (`design_transformer`)
  so that k_gp = 0.1 is critically damped with 95 % of a step after DESIGN_SETTLING_S.

The drive-train constants are the rig's (`GripperConstants`), bound from its rig file's
``[gripper]`` by handbus.rig_binding (``DeviceRoles.properties["gripper_constants"]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handbus.controllers.catalog.roles import FINGER_FT, GRIPPER, DeviceRoles, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.force_servo import EQ7_B0, EQ7_B1
from handbus.controllers.laws.grasp_force_pid import GraspForcePID
from handbus.controllers.laws.stability import GraspAxisPlant, check_grasp_force_pid, grasp_pid_poles
from handbus.controllers.laws.velocity_torque import VelocityTorqueTransformer
from handbus.controllers.runtime import Controller

#: The design target for set 1 (k_gp = 0.1): 95 % of a step after this, critically damped
#: (the paper: "within one second" and no overshoot; 20 % margin).
DESIGN_SETTLING_S = 0.8
#: The paper's gain sets (Fig. 6): k_gp = 0.1 (set 1) and 0.3 (set 2), k_gi = 1e-5, k_gd = 0.25.
PAPER_K_GP = (0.1, 0.3)
PAPER_K_GI = 1e-5
PAPER_K_GD = 0.25


@dataclass(frozen=True)
class GripperConstants:
    """A two-finger gripper's drive train (the rig file's [gripper]), SI, motor side: k2 finger travel per motor
    radian (m/rad), Kx grasp force per motor radian after contact (N/rad), J_m/B_m motor inertia
    (kg m^2) and damping (N m s/rad), and where the fingers touch the object (motor rad from
    open; None when unknown: the approach then goes slowly all the way)."""

    k2: float
    kx: float
    motor_inertia: float
    motor_damping: float
    contact_angle: float | None = None

    def squeezed_velocity_servo(self) -> tuple[float, float]:
        """The amp's velocity loop with the fingers pressing the object: (DC gain, lag s).

        The amp runs the PI of eq. 7 (second paper): Kp = 99.16 J_m, Ki = 11919.6 J_m, over
        J_m w' = tau - B_m w. Squeezing adds the finger springs' torque k_s q, k_s = 2 k2 Kx, so
        the shaft follows w_r through (Kp s + Ki) / (J_m s^2 + (B_m + Kp) s + Ki + k_s): its speed
        falls behind a command that keeps squeezing, DC gain Ki / (Ki + k_s) (0.79 on the
        reference rig: measured 63 of the 80 N/rad), with the mean delay
        (B_m + Kp)/(Ki + k_s) - Kp/Ki (6.1 ms)."""
        kp, ki = EQ7_B1 * self.motor_inertia, EQ7_B0 * self.motor_inertia
        spring = 2.0 * self.k2 * self.kx
        return ki / (ki + spring), (self.motor_damping + kp) / (ki + spring) - kp / ki


@dataclass(frozen=True)
class TransformerDesign:
    """Eq. 1's virtual joint for our gripper (module docstring)."""

    effective_inertia: float     # J_eff, kg m^2
    effective_damping: float     # B_eff, N m s/rad
    motor_inertia: float         # J_m and B_m, for the report
    motor_damping: float


def grasp_axis_plant(c: GripperConstants) -> GraspAxisPlant:
    """Our gripper as `stability`'s one-joint grasp axis: lever 2 k2 (eq. 9 for both
    fingertips), the contact stiffness that gives the force per motor radian the amp really
    delivers (Kx times the squeezed servo's DC gain) and the squeezed servo's lag. The
    damping term then uses 2 k2 w for one fingertip's k2 w: negligible either way."""
    dc_gain, lag = c.squeezed_velocity_servo()
    return GraspAxisPlant(contact_stiffness=dc_gain * c.kx / (2.0 * c.k2), lever=2.0 * c.k2, velocity_lag=lag)


def design_transformer(c: GripperConstants, *, k_gp: float, period_s: float,
                       settling_s: float = DESIGN_SETTLING_S) -> TransformerDesign:
    """J_eff and B_eff that make the loop at ``k_gp`` (the paper's set 1) critically damped
    with 95 % of a step after ``settling_s``: a double pole at p = 4.74 / settling_s, i.e.
    tau_total s^2 + s + K with K = p/2 and tau_total = 1/(2p), where K = 2 k2 Kx' k_gp / B_eff
    (Kx' the force per commanded motor radian) and tau_total = J_eff/B_eff + the squeezed
    servo's lag + half a period (the hold). k_gi = 1e-5 moves nothing here (a pole at
    1 - 1e-7); `stability.grasp_pid_poles` checks the result with it."""
    dc_gain, lag = c.squeezed_velocity_servo()
    pole = 4.74 / settling_s
    loop_gain = pole / 2.0
    tau_total = 1.0 / (2.0 * pole)
    b_eff = 2.0 * c.k2 * dc_gain * c.kx * k_gp / loop_gain
    transformer_lag = tau_total - lag - 0.5 * period_s
    if transformer_lag <= 0.0:
        raise ValueError(f"a {settling_s:g} s critically damped step needs less lag than the amp's own "
                           f"{lag * 1e3:.1f} ms: ask for a longer settling time")
    return TransformerDesign(b_eff * transformer_lag, b_eff, c.motor_inertia, c.motor_damping)


def predicted_loop(c: GripperConstants, j_eff: float, b_eff: float, *, k_gp: float, k_gi: float, k_gd: float,
                   period_s: float) -> dict:
    """The sampled loop's least damping ratio and its slowest time constant (integral pole
    left out), from `stability.grasp_pid_poles` with no command delay (lock-step: the command
    goes out before the SYNC that starts the period it acts in)."""
    poles = grasp_pid_poles(k_gp, 0.0, k_gd, period_s, j_eff, b_eff, grasp_axis_plant(c), delay_samples=0)
    slowest = max(abs(z) for z in poles.poles)
    with_integral = grasp_pid_poles(k_gp, k_gi, k_gd, period_s, j_eff, b_eff, grasp_axis_plant(c), delay_samples=0)
    return {"least_damping_ratio": round(float(np.min(poles.damping_ratios)), 3),
            "slowest_time_constant_s": round(-period_s / math.log(slowest), 4) if 0 < slowest < 1 else math.inf,
            "stable_with_k_gi": bool(with_integral.stable)}


class GraspForceStep(Controller):
    """Fourth paper, eqs. 10, 9, 1 on a two-finger gripper: reads the fingertips' F/T and the
    motor speed, writes the gripper's velocity command. ``desired`` (N) is set from outside."""

    def __init__(self, constants: GripperConstants, design: TransformerDesign, *, k_gp: float,
                 k_gi: float, k_gd: float, desired: float, hand: TwoFingerGripper, name: str | None = None):
        self.constants = constants
        self.design = design
        self.pid = GraspForcePID(k_gp, k_gi, k_gd)
        self.transformer = VelocityTorqueTransformer(design.effective_inertia, design.effective_damping, 1.0)
        self.desired = float(desired)
        self.hand = hand
        self.reads = {**hand.ft_reads(), hand.gripper: "velocity"}
        self.writes = {hand.gripper: "velocity"}
        if name:
            self.name = name
        self.grasp_force = math.nan      # lambda, eq. 11 (N)
        self.command_force = math.nan    # lambda_c, eq. 10 (N)
        self.torque = math.nan           # tau, eq. 9 (N m)
        self.command = math.nan          # q_dot, eq. 1 (rad/s at the motor)

    def on_activate(self, measured, handover) -> None:
        # Bumpless: the integral starts empty and the transformer at the command handed over
        # (or the measured motor speed), so the first command continues from the rig's state.
        self.pid.reset(0.0)
        g = self.hand.gripper
        self.transformer.reset(handover.get(g, measured[g]["velocity"]))

    def update(self, inputs, dt: float):
        k2 = self.constants.k2
        _, lam = self.hand.per_finger(inputs)
        closing_speed = k2 * float(inputs[self.hand.gripper]["velocity"])
        self.grasp_force = lam
        self.command_force = self.pid.update(self.desired, lam, closing_speed, dt)
        self.torque = 2.0 * k2 * self.command_force
        self.command = float(self.transformer.update(self.torque, dt))
        return {self.hand.gripper: self.command}

    def check_stability(self, period_s: float) -> str | None:
        check_grasp_force_pid(self.pid.k_gp, self.pid.k_gi, self.pid.k_gd, period_s, self.design.effective_inertia,
                              self.design.effective_damping, grasp_axis_plant(self.constants))
        return None


def _build(roles: DeviceRoles, params: dict, period_s: float) -> GraspForceStep:
    # the rig file's [gripper] (rig_binding); where the fingers touch is not known: the
    # approach then goes slowly all the way
    constants = roles.properties["gripper_constants"]
    design = design_transformer(constants, k_gp=PAPER_K_GP[0], period_s=period_s)
    return GraspForceStep(constants, design, k_gp=params["k_gp"], k_gi=params["k_gi"], k_gd=params["k_gd"],
                          desired=params["force"], hand=TwoFingerGripper.of(roles), name="pid_grasp")


ENTRY = Entry(
    name="pid_grasp",
    paper="fourth paper, eqs. 1, 9-11 (Fig. 6)",
    summary="grasp-force PI-D (eq. 10) through eq. 9 and the velocity-torque transformer (eq. 1) holding "
            "the desired force per finger",
    params=(ParamSpec("force", 4.5, "N", "desired grasp force per finger (Fig. 6: 0.5 and 4.5 N)", 0.1, 10.0),
            ParamSpec("k_gp", PAPER_K_GP[0], "", "eq. 10 proportional gain (paper set 1: 0.1, set 2: 0.3)", 0.0, 1.0),
            ParamSpec("k_gi", PAPER_K_GI, "1/s", "eq. 10 integral gain (paper: 1e-5)", 0.0, 1.0),
            ParamSpec("k_gd", PAPER_K_GD, "N s/m", "eq. 10 gain on the fingertip speed (paper: 0.25)", 0.0, 10.0)),
    roles=(RoleUse(GRIPPER, 1, ("velocity",), "velocity"), RoleUse(FINGER_FT, 2, ("wrench",))),
    factory=_build,
    needs=("gripper_constants",),
)
