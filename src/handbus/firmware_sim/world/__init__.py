"""The MuJoCo worlds the firmware emulators are bound to (see docs/rig_model.md)."""

from .hand_world import HandGeometry, HandWorld, JointDrive, world_class_for
from .tactile_projection import centre_of_pressure, pressure_from_contacts
from .world import GraspGeometry, PhysicsError, PreStepHook, World

__all__ = [
    "World",
    "HandWorld",
    "HandGeometry",
    "JointDrive",
    "world_class_for",
    "GraspGeometry",
    "PhysicsError",
    "PreStepHook",
    "pressure_from_contacts",
    "centre_of_pressure",
]
