"""The servo amplifier's inner velocity loop: PI with conditional-integration anti-windup.

Gains scale with the motor-side inertia J so that, on a plant J*w' = u - B*w with
B = 119.2*J (u the drive output, B*w the motor's back-EMF, see servo_amp.py), the closed
loop is the measured plant of the second paper (A Study of Human Grasping Ability..., eq. 7):

    Theta_m(s) / Omega_r(s) = (99.16 s + 11919.6) / (s (s^2 + 218.36 s + 11919.6))

since with u = Kp*e + Ki*int(e): Omega/Omega_r = (Kp s + Ki) / (J s^2 + (B + Kp) s + Ki),
i.e. Kp/J = 99.16 1/s, Ki/J = 11919.6 1/s^2 and (B + Kp)/J = 218.36 1/s.
"""

from __future__ import annotations

#: eq. 7 numerator: Kp/J (1/s) and Ki/J (1/s^2).
KP_PER_INERTIA = 99.16
KI_PER_INERTIA = 11919.6
#: eq. 7 denominator s coefficient minus Kp/J: the damping the plant must have, B/J (1/s).
DAMPING_PER_INERTIA = 218.36 - KP_PER_INERTIA


class VelocityLoop:
    def __init__(self, inertia: float):
        if inertia <= 0.0:
            raise ValueError(f"velocity loop needs the motor-side inertia J > 0 kg*m^2, got {inertia}")
        self.kp = KP_PER_INERTIA * inertia   # N*m per rad/s
        self.ki = KI_PER_INERTIA * inertia   # N*m per rad
        self.integral = 0.0                  # rad (integral of the velocity error)

    def reset(self, output: float = 0.0) -> None:
        """Forget the past; the integral term alone then gives ``output`` (N*m), so a restart
        at speed can begin from the back-EMF the motor needs instead of braking."""
        self.integral = output / self.ki

    def update(self, reference: float, measured: float, torque_limit: float, dt: float,
               offset: float = 0.0) -> tuple[float, bool]:
        """Drive output (N*m) for the next ``dt`` and whether it is clipped to
        ``offset +- torque_limit`` (the back-EMF term ``offset`` = B*w shifts the window the
        current limit allows, see servo_amp.py).

        Anti-windup: while the output is clipped the integral only moves in the direction
        that leads out of saturation, so a long current-limited acceleration does not
        wind it up and overshoot when the speed is reached.
        """
        error = reference - measured
        unclipped = self.kp * error + self.ki * self.integral
        lo, hi = offset - torque_limit, offset + torque_limit
        saturated = not lo <= unclipped <= hi
        if not saturated or error * (unclipped - offset) < 0.0:
            self.integral += error * dt
        # The integral term alone never needs more than the window (steady state inside it).
        bound = (abs(offset) + torque_limit) / self.ki
        self.integral = min(max(self.integral, -bound), bound)
        return min(max(unclipped, lo), hi), saturated
