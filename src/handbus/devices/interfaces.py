"""Typed, SI-unit views of the devices, the only thing controllers see.

Controllers type their inputs against these Protocols, never against a driver class, so a
controller runs unchanged on the real rig, the emulated one, or a test double. Nothing here
mentions a frame, a node id or a bus.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Faultable(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def faulted(self) -> bool: ...
    @property
    def fault(self) -> str | None: ...


@runtime_checkable
class MotorAxis(Faultable, Protocol):
    """A servo-amplified motor shaft: rad, rad/s, A, N*m."""

    @property
    def position(self) -> float: ...
    @property
    def velocity(self) -> float: ...
    @property
    def current(self) -> float: ...
    @property
    def torque(self) -> float: ...
    def command_velocity(self, rad_s: float) -> None: ...
    def command_torque(self, n_m: float) -> None: ...


@runtime_checkable
class WrenchReading(Protocol):
    @property
    def wrench(self) -> np.ndarray: ...      # (6,) Fx Fy Fz [N], Mx My Mz [N*m], tared
    @property
    def valid(self) -> bool: ...
    @property
    def timestamp(self) -> float: ...


@runtime_checkable
class ForceTorqueSensor(Faultable, Protocol):
    @property
    def latest_valid(self) -> WrenchReading | None: ...


@runtime_checkable
class PressureImage(Protocol):
    @property
    def pressure(self) -> np.ndarray: ...    # (86,) Pa, baseline subtracted
    @property
    def total_force(self) -> float: ...       # N
    @property
    def centre_of_pressure(self) -> tuple[float, float] | None: ...  # m, pad frame
    @property
    def timestamp(self) -> float: ...


@runtime_checkable
class TactileSensor(Faultable, Protocol):
    @property
    def latest(self) -> PressureImage | None: ...


@runtime_checkable
class LinearAxis(Faultable, Protocol):
    """The ball-screw table: m, m/s."""

    @property
    def position(self) -> float: ...
    @property
    def velocity(self) -> float: ...
    async def move_to(self, position_m: float, *, velocity: float, acceleration: float,
                      deceleration: float | None = None, wait: bool = True) -> None: ...
    async def move_down(self, acceleration: float, distance: float) -> None: ...
