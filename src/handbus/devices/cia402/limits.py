"""Limits the drivers enforce on the host side, before anything is sent (SI units).

The drive enforces its own limits too (0x6073 max current, 0x607D software limits); these are
the rig's, usually tighter, and they are checked before a frame leaves the host.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from handbus.errors import ConfigError


def _check_positive(owner: str, **values: float | None) -> None:
    for field, value in values.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or value <= 0:
            raise ConfigError(f"{owner}.{field} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class DriveLimits:
    """Servo amplifier limits, on the MOTOR SHAFT.

    ``max_velocity`` rad/s, ``max_current`` A, ``max_torque`` N*m (None: derived from
    ``max_current * torque_constant`` if the constant is given), ``torque_constant`` N*m/A.
    """

    max_velocity: float
    max_current: float
    max_torque: float | None = None
    torque_constant: float | None = None

    def __post_init__(self):
        _check_positive("DriveLimits", max_velocity=self.max_velocity,
                        max_current=self.max_current, max_torque=self.max_torque,
                        torque_constant=self.torque_constant)

    def torque_limit(self) -> float | None:
        """The tightest torque bound: max_torque, and max_current * torque_constant if known."""
        bounds = [b for b in (self.max_torque,
                              None if self.torque_constant is None
                              else self.max_current * self.torque_constant) if b is not None]
        return min(bounds) if bounds else None


@dataclass(frozen=True)
class TableLimits:
    """Ball-screw table limits, at the CARRIAGE: positions m, velocity m/s, acceleration
    m/s^2 (both profile acceleration and deceleration), motor current A."""

    min_position: float
    max_position: float
    max_velocity: float
    max_acceleration: float
    max_current: float

    def __post_init__(self):
        for field in ("min_position", "max_position"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"TableLimits.{field} must be a finite number, got {value!r}")
        if not self.min_position < self.max_position:
            raise ConfigError(f"TableLimits: min_position {self.min_position} m must be below "
                              f"max_position {self.max_position} m")
        _check_positive("TableLimits", max_velocity=self.max_velocity,
                        max_acceleration=self.max_acceleration, max_current=self.max_current)
