"""The drives' only view of the physics: small plant protocols, World adapters, numpy plants.

A drive firmware never touches the MuJoCo world directly; it reads and commands a plant:
- ``MotorPlant`` (servo amplifier): motor-side angle and speed, motor torque in, and the
  motor-side inertia the velocity-loop gains scale with;
- ``TablePlant`` (ball-screw table): table position/velocity in metres, and a position
  set-point with velocity and acceleration feed-forward out (the table's own servo follows).

``WorldMotor``/``WorldTable`` bind them to handbus.firmware_sim.world.World; ``NumpyMotorPlant`` /
``NumpyTablePlant`` are exact, dependency-free plants for unit tests and benchmarks. All
values SI: rad, rad/s, N*m, kg*m^2, m, m/s.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class MotorPlant(Protocol):
    #: Motor-side inertia J in kg*m^2 (rotor plus the load reflected through the gear).
    inertia: float

    def position(self) -> float:
        """Motor shaft angle, rad."""

    def velocity(self) -> float:
        """Motor shaft speed, rad/s."""

    def apply_torque(self, tau: float) -> None:
        """Motor torque in N*m, held until the next call."""


@runtime_checkable
class TablePlant(Protocol):
    def position(self) -> float:
        """Table position, m."""

    def velocity(self) -> float:
        """Table velocity, m/s."""

    def command(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        """Position set-point (m) with its feed-forward velocity (m/s) and acceleration
        (m/s^2), held until the next call."""


# ---- MuJoCo world adapters --------------------------------------------------------------

#: Order of the fields of World.grasp_geometry() when it is a plain tuple.
_GEOMETRY_FIELDS = ("k2", "gear_ratio", "pinion_radius", "J", "B", "Kx")


def geometry_value(geometry: Any, name: str) -> float:
    """One field of World.grasp_geometry(), whether it is a record or a plain tuple."""
    if hasattr(geometry, name):
        return float(getattr(geometry, name))
    if isinstance(geometry, dict) and name in geometry:
        return float(geometry[name])
    return float(geometry[_GEOMETRY_FIELDS.index(name)])


class WorldMotor:
    """A motor bound to one joint of the MuJoCo world.

    ``reduction`` is motor radians per joint radian: 1.0 when the joint is the motor rotor,
    the harmonic-drive ratio when the joint is the gear output (torque is scaled by the
    same factor, an ideal gear). ``inertia`` (motor side) defaults to World.grasp_geometry().J,
    ``gear_ratio`` (reported in 0x6091) to its gear_ratio, ``damping`` (the back-EMF, motor
    side) to its B.
    """

    def __init__(self, world, joint: str, *, reduction: float = 1.0, inertia: float | None = None,
                 gear_ratio: float | None = None, damping: float | None = None):
        self.world = world
        self.joint = joint
        self.reduction = float(reduction)
        geometry = world.grasp_geometry() if inertia is None or gear_ratio is None else None
        self.inertia = float(inertia) if inertia is not None else geometry_value(geometry, "J")
        # The plant's viscous damping is the motor's back-EMF (Kt*Ke/R): the amplifier needs it
        # to tell winding current from drive output (servo_amp.py). ``damping`` (N*m*s/rad,
        # motor side) for a rig whose motors are not the reference gripper's one motor.
        self.damping = (float(damping) if damping is not None
                        else geometry_value(world.grasp_geometry(), "B"))
        self.gear_ratio = float(gear_ratio) if gear_ratio is not None else geometry_value(geometry, "gear_ratio")

    def position(self) -> float:
        return self.world.joint_position(self.joint) * self.reduction

    def velocity(self) -> float:
        return self.world.joint_velocity(self.joint) * self.reduction

    def apply_torque(self, tau: float) -> None:
        self.world.set_joint_torque(self.joint, tau * self.reduction)


class WorldTable:
    """The world's ball-screw table (its own position servo follows the set-point)."""

    def __init__(self, world):
        self.world = world

    def position(self) -> float:
        return self.world.table_position()

    def velocity(self) -> float:
        return self.world.table_velocity()

    def command(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        self.world.set_table_target(position, velocity, acceleration)


# ---- numpy plants -----------------------------------------------------------------------

class NumpyMotorPlant:
    """J*w' = tau + tau_ext - B*w, integrated exactly over each step (zero-order hold on the
    torque), so a test sees the continuous-time plant sampled, not an integrator's error."""

    def __init__(self, inertia: float, damping: float, *, gear_ratio: float | None = None,
                 position: float = 0.0, velocity: float = 0.0):
        if inertia <= 0.0 or damping < 0.0:
            raise ValueError(f"motor plant needs inertia > 0 and damping >= 0, got J={inertia}, B={damping}")
        self.inertia = float(inertia)
        self.damping = float(damping)
        if gear_ratio is not None:
            self.gear_ratio = float(gear_ratio)
        self.theta = float(position)
        self.omega = float(velocity)
        self.torque = 0.0           # last torque the drive applied
        self.external_torque = 0.0  # load / disturbance torque (tests set it)
        self.time = 0.0

    def position(self) -> float:
        return self.theta

    def velocity(self) -> float:
        return self.omega

    def apply_torque(self, tau: float) -> None:
        self.torque = float(tau)

    def step(self, dt: float) -> None:
        tau = self.torque + self.external_torque
        j, b = self.inertia, self.damping
        if b == 0.0:
            self.theta += self.omega * dt + 0.5 * tau / j * dt * dt
            self.omega += tau / j * dt
        else:
            w_inf = tau / b
            decay = float(np.exp(-b / j * dt))
            self.theta += w_inf * dt + (self.omega - w_inf) * (j / b) * (1.0 - decay)
            self.omega = w_inf + (self.omega - w_inf) * decay
        self.time += dt


class NumpyTablePlant:
    """A table whose position servo is ideal: it is where it was last commanded."""

    def __init__(self, position: float = 0.0):
        self._position = float(position)
        self._velocity = 0.0
        self.acceleration = 0.0  # last feed-forward acceleration commanded, m/s^2
        self.commands = 0

    def position(self) -> float:
        return self._position

    def velocity(self) -> float:
        return self._velocity

    def command(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        if not (math.isfinite(position) and math.isfinite(velocity) and math.isfinite(acceleration)):
            raise ValueError(f"table command must be finite, got {position}, {velocity}, {acceleration}")
        self._position, self._velocity = float(position), float(velocity)
        self.acceleration = float(acceleration)
        self.commands += 1
