"""The papers' control laws as plain objects: no bus, no devices, no asyncio.

Each law is a small class: parameters checked in the constructor (ValueError naming the
parameter), ``reset(measured state)`` so activation starts where the rig is (bumpless), and
``update(inputs..., dt) -> output``, deterministic, in SI units. The runtime reads the
devices, calls ``update`` and writes the commands; `stability` has the checks it runs on
gains before a loop starts.

First paper (Control of Grasp Forces for Robotic Hands Based on Human Capabilities):
    SlipIndex          eq. 11    V = f - mu F, dV = df - mu dF            slip_index
    GraspForceLaw      eq. 12    F = (f + k df)/mu + Fi                    grasp_force_law
    ForceServoPI       Fig. 7    PI force servo over the velocity-mode amp force_servo
Second paper (A Study of Human Grasping Ability and its Application to a Robot Hand):
    HandoverLaw        eq. 9     N = F/mu -/+ alpha, receiver-contact detection   handover
Fourth paper (Contact Force Control of a Robotic Hand Using F/T Sensory Feedback ...):
    VelocityTorqueTransformer  eq. 1      q_dot = tau / (J_eff s + B_eff)    velocity_torque
    GraspForcePID, GraspForceController  eqs. 8-12  grasp force along thumb-to-index   grasp_force_pid
Fifth paper (Fuzzy Logic Control for Grasping 3D Objects with Sliding Contacts):
    FLC1, FLC2         Tables I, III, centre-of-gravity defuzzification     fuzzy
The third paper's laws are in the paper3_* modules.
"""

from .force_servo import (REFERENCE_RIG_PLANT, ForceServoGains, ForceServoPI, ForceServoPlant,
                          critical_proportional_gain, critically_damped_gains)
from .fuzzy import FLC1, FLC2
from .grasp_force_law import GraspForceLaw
from .grasp_force_pid import GraspForceController, GraspForcePID
from .handover import HandoverLaw, Role, WeightChangeDetector
from .slip_index import SlipIndex
from .stability import (GraspAxisPlant, UnstableGainsError, check_force_servo, check_grasp_force_pid,
                        force_servo_poles, grasp_pid_poles)
from .velocity_torque import VelocityTorqueTransformer

__all__ = [
    "SlipIndex", "GraspForceLaw", "ForceServoPI", "ForceServoPlant", "ForceServoGains",
    "REFERENCE_RIG_PLANT", "critical_proportional_gain", "critically_damped_gains",
    "HandoverLaw", "Role", "WeightChangeDetector",
    "VelocityTorqueTransformer", "GraspForcePID", "GraspForceController",
    "FLC1", "FLC2",
    "UnstableGainsError", "check_force_servo", "check_grasp_force_pid", "force_servo_poles",
    "grasp_pid_poles", "GraspAxisPlant",
]
