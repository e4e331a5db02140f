# First paper (Control of Grasp Forces for Robotic Hands Based on Human Capabilities), Fig. 7: PI grasp-force servo over the velocity-mode amplifier
"""The PI force servo of the first paper's Fig. 7, and its gains from the plant.

Plant (Fig. 7): the motor driver in velocity mode is a first-order lag from the commanded
shaft speed w_r to the shaft speed w, k1/(tau s + 1); the shaft angle drives the finger by
x = k2 * theta (m/rad); the finger stiffness gives the grasp force F = kx * x (N/m). From
w_r to F:

    F(s) / W_r(s) = G / (s (tau s + 1)),    G = k1 k2 kx   (N/rad; the second paper's Kx)

On the reference rig eq. 7 of the second paper is that driver: its velocity loop
(99.16 s + 11919.6) / (s^2 + 218.36 s + 11919.6) has DC gain 1 (k1 = 1) and, matched by the
first moment of its impulse response (the same mean delay), tau = (218.36 - 99.16) / 11919.6
= 10.0 ms. k2 = 2.0e-4 m/rad and kx = 4.0e5 N/m give G = 80 N/rad, the second paper's Kx.

Controller: w_r = kp (b F_r - F) + ki * integral(F_r - F) dt, a PI with setpoint weight b
(b = 1 is the textbook PI). The closed-loop characteristic polynomial is

    tau s^3 + s^2 + G kp s + G ki = 0.

Proportional only (ki = 0), tau s^2 + s + G kp has a double real root, critical damping, at
    kp = 1 / (4 tau G)                 (0.3125 on the reference rig; the second paper chose 0.25,
                                        a little below it: overdamped, poles -27.6 and -72.4 1/s)
With the integral the paper adds "to remove steady-state errors due to friction", the
critically damped choice is all three roots together at s = -p: matching
tau (s + p)^3 = tau s^3 + 3 tau p s^2 + 3 tau p^2 s + tau p^3 term by term gives
    p = 1 / (3 tau),   kp = 1 / (3 tau G),   ki = 1 / (27 tau^2 G).
The setpoint path has the zero of the PI, F/F_r = G (b kp s + ki) / (tau (s + p)^3). With b = 1
that zero sits at -p/3, slower than the poles, and the step overshoots; in fact any
error-driven PI on this integrating plant overshoots a step (the loop is type 2, so the
integral of the error over the step response is zero and the error has to change sign).
b = ki / (kp p) = 1/3 puts the zero on one of the poles, leaving F/F_r = p^2 / (s + p)^2:
critically damped, no overshoot, 95 % in 4.74/p = 142 ms on the reference rig. Load
disturbances (friction) see the full triple pole whatever b is.

Sampled at period T, the loop also sees the zero-order hold (half a period) and the command
delay (one period in lock-step: the drive applies at the next SYNC what was computed at this
one) as extra lag. Given ``period``, the design therefore uses tau + (delay + 1/2) T in place
of tau, a first-order approximation of both that keeps the dominant discrete poles real
within 1 %: on the reference rig at T = 2 ms, poles 0.904 and 0.960 +- 0.006j (with tau
alone 0.932 +- 0.048j, zeta 0.80); at T = 10 ms 0.63 and 0.903 +- 0.010j (with tau alone
0.818 +- 0.343j, zeta 0.29). `stability.force_servo_poles` gives the discrete poles for
any gains and T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from . import _checks

#: Second paper, eq. 7: Theta_m/Omega_r = (B1 s + B0) / (s (s^2 + A1 s + A0)).
EQ7_B1, EQ7_B0, EQ7_A1, EQ7_A0 = 99.16, 11919.6, 218.36, 11919.6
#: The first-order lag with eq. 7's DC gain and mean delay: (A1 - B1) / A0 = 10.0 ms.
EQ7_LAG_TAU = (EQ7_A1 - EQ7_B1) / EQ7_A0
#: The second paper's force gain, rad/s of commanded motor speed per N of force error.
PAPER_KP = 0.25


@dataclass(frozen=True)
class ForceServoPlant:
    """Fig. 7's plant: lag ``tau`` (s), velocity gain ``k1`` (shaft rad/s per commanded rad/s),
    ``k2`` finger travel per shaft angle (m/rad), ``kx`` finger stiffness (N/m)."""

    tau: float
    k1: float
    k2: float
    kx: float

    def __post_init__(self):
        _checks.positive("tau", self.tau, "s")
        _checks.positive("k1", self.k1)
        _checks.positive("k2", self.k2, "m/rad")
        _checks.positive("kx", self.kx, "N/m")

    @property
    def loop_gain(self) -> float:
        """G = k1 k2 kx (N/rad): force per radian of commanded shaft travel."""
        return self.k1 * self.k2 * self.kx


#: The reference rig (first paper's hand, second paper's eq. 7 and Kx = 80 N/rad).
REFERENCE_RIG_PLANT = ForceServoPlant(tau=EQ7_LAG_TAU, k1=1.0, k2=2.0e-4, kx=4.0e5)


class ForceServoGains(NamedTuple):
    kp: float               # (rad/s) per N
    ki: float               # (rad/s) per (N s)
    setpoint_weight: float  # b: the share of the reference in the proportional term


def critical_proportional_gain(plant: ForceServoPlant) -> float:
    """kp for a critically damped proportional-only servo: 1 / (4 tau G)."""
    return 1.0 / (4.0 * plant.tau * plant.loop_gain)


def critically_damped_gains(plant: ForceServoPlant, period: float = 0.0,
                            delay_samples: int = 1) -> ForceServoGains:
    """PI gains with all three closed-loop poles at -1/(3 tau), and the setpoint weight 1/3
    that leaves a critically damped p^2/(s+p)^2 reference response (module docstring).
    With ``period`` > 0 the hold and ``delay_samples`` periods of command delay are added to
    tau first: tau + (delay_samples + 1/2) * period."""
    period = _checks.non_negative("period", period, "s")
    if int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    tau = plant.tau + (delay_samples + 0.5) * period if period > 0.0 else plant.tau
    p = 1.0 / (3.0 * tau)
    kp = 1.0 / (3.0 * tau * plant.loop_gain)
    ki = 1.0 / (27.0 * tau ** 2 * plant.loop_gain)
    return ForceServoGains(kp=kp, ki=ki, setpoint_weight=ki / (kp * p))


class ForceServoPI:
    """w_r = kp (b F_r - F) + ki * integral(F_r - F) dt, in rad/s of commanded motor speed.

    The integral is kept already multiplied by ki (so reset can place it exactly) and
    integrated by backward Euler (this period's error counts in this period's command).
    With ``output_limit`` the command is clipped and the integral stops growing while it
    would push further into the limit (conditional integration: no wind-up).
    """

    def __init__(self, kp: float, ki: float, setpoint_weight: float = 1.0,
                 output_limit: float = math.inf):
        self.kp = _checks.non_negative("kp", kp, "(rad/s)/N")
        self.ki = _checks.non_negative("ki", ki, "(rad/s)/(N s)")
        self.setpoint_weight = _checks.in_range("setpoint_weight", setpoint_weight, 0.0, 1.0)
        if math.isnan(output_limit) or output_limit <= 0.0:
            raise ValueError(f"output_limit must be > 0 rad/s (math.inf for none), got {output_limit!r}")
        self.output_limit = float(output_limit)
        self._integral = 0.0

    @classmethod
    def critically_damped(cls, plant: ForceServoPlant, period: float = 0.0, delay_samples: int = 1,
                          output_limit: float = math.inf) -> "ForceServoPI":
        return cls(*critically_damped_gains(plant, period, delay_samples), output_limit=output_limit)

    @property
    def integral_term(self) -> float:
        return self._integral

    def reset(self, measured_force: float, command: float = 0.0) -> None:
        """Take over with the grasp force at ``measured_force`` and the amp at ``command``
        rad/s: the first update with F_r = F gives exactly ``command`` (bumpless)."""
        force = _checks.finite("measured_force", measured_force)
        command = _checks.finite("command", command)
        if abs(command) > self.output_limit:
            raise ValueError(f"command {command} rad/s is outside output_limit {self.output_limit} rad/s")
        self._integral = command + self.kp * (1.0 - self.setpoint_weight) * force

    def update(self, force_reference: float, measured_force: float, dt: float) -> float:
        """The velocity command (rad/s) for this period."""
        reference = _checks.finite("force_reference", force_reference)
        force = _checks.finite("measured_force", measured_force)
        dt = _checks.period(dt)
        error = reference - force
        proportional = self.kp * (self.setpoint_weight * reference - force)
        integral = self._integral + self.ki * error * dt
        unclipped = proportional + integral
        command = min(max(unclipped, -self.output_limit), self.output_limit)
        pushing_into_limit = command != unclipped and (error > 0.0) == (unclipped > 0.0)
        if not pushing_into_limit:
            self._integral = integral
        return command
