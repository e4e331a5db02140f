"""The three-finger hand's constants as read from its model (hand_world.py): each joint's
drive train (JointDrive), each finger's geometry for the kinematics (FingerGeometry), and the
whole hand's (HandGeometry, what ``HandWorld.hand_geometry()`` returns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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
