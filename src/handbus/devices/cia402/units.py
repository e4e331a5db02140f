"""Wire units of the CiA 402 drives <-> SI, from the factor objects read at bring-up.

- rotary (servo amp, motor shaft): increments <-> rad, increments/s <-> rad/s, with
  0x608F encoder increments per motor revolution(s).
- linear (ball-screw table, carriage): increments <-> m via 0x608F (increments per motor
  revolution), 0x6091 gear ratio (motor revolutions per shaft revolution) and 0x6092 feed
  constant (um of feed per shaft revolution).
- per mille of 0x6075 rated current (mA) or 0x6076 rated torque (mN*m) <-> A or N*m.

To the wire values are rounded to the nearest integer; callers that enforce limits clamp
the integer against ``*_limit_raw`` (which rounds towards zero) so rounding can never take a
command past a limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from handbus.errors import ConfigError

TWO_PI = 2.0 * math.pi


def _positive(value: float, what: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{what} must be a positive number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Scale:
    """``factor`` SI units per increment (rad, m, A or N*m per wire unit)."""

    factor: float
    what: str = "value"

    def __post_init__(self):
        _positive(self.factor, f"scale of {self.what}")

    def to_si(self, raw: int) -> float:
        return raw * self.factor

    def to_raw(self, si: float) -> int:
        return round(si / self.factor)

    def limit_raw(self, si_limit: float) -> int:
        """Largest wire value whose SI value does not exceed ``si_limit`` (>= 0)."""
        # A relative 1e-9 of slack, so that a limit that is a whole number of units in
        # decimal (0.03 N*m = 600 per mille of 50 mN*m) is not lost to binary rounding.
        slack = 1.0 + 1e-9
        raw = math.floor(si_limit / self.factor * slack)
        while raw > 0 and raw * self.factor > si_limit * slack:
            raw -= 1
        return raw


def rotary_scale(encoder_increments: int, motor_revolutions: int = 1) -> Scale:
    """rad per increment of the motor shaft (0x608F:01 / 0x608F:02)."""
    inc = _positive(encoder_increments, "0x608F:01 encoder increments")
    revs = _positive(motor_revolutions, "0x608F:02 motor revolutions")
    return Scale(TWO_PI * revs / inc, "motor shaft angle (rad per increment)")


def linear_scale(encoder_increments: int, encoder_motor_revolutions: int,
                 gear_motor_revolutions: int, gear_shaft_revolutions: int,
                 feed_um: int, feed_shaft_revolutions: int) -> Scale:
    """m of carriage travel per increment: increments -> motor revs -> shaft revs -> feed."""
    motor_rev_per_inc = (_positive(encoder_motor_revolutions, "0x608F:02 motor revolutions")
                         / _positive(encoder_increments, "0x608F:01 encoder increments"))
    shaft_rev_per_motor_rev = (_positive(gear_shaft_revolutions, "0x6091:02 shaft revolutions")
                               / _positive(gear_motor_revolutions, "0x6091:01 motor revolutions"))
    m_per_shaft_rev = (_positive(feed_um, "0x6092:01 feed") * 1e-6
                       / _positive(feed_shaft_revolutions, "0x6092:02 shaft revolutions"))
    return Scale(motor_rev_per_inc * shaft_rev_per_motor_rev * m_per_shaft_rev,
                       "carriage position (m per increment)")


def per_mille_scale(rated_milli: int, what: str) -> Scale:
    """A (or N*m) per per-mille unit, from rated current in mA (or rated torque in mN*m)."""
    rated = _positive(rated_milli, f"rated {what} (0x6075/0x6076)") * 1e-3
    return Scale(rated / 1000.0, what)


@dataclass(frozen=True)
class DriveScaling:
    """Every conversion a drive needs; built by ``Cia402Drive.configure`` from its SDO reads.

    ``position`` converts positions (rad or m per increment); velocities use the same factor
    per second, accelerations per second squared.
    """

    position: Scale
    current: Scale
    torque: Scale
