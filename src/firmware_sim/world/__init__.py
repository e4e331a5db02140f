"""The MuJoCo world the firmware emulators are bound to (see docs/rig_model.md)."""

from .tactile_projection import centre_of_pressure, pressure_from_contacts
from .world import GraspGeometry, PhysicsError, PreStepHook, World

__all__ = [
    "World",
    "GraspGeometry",
    "PhysicsError",
    "PreStepHook",
    "pressure_from_contacts",
    "centre_of_pressure",
]
