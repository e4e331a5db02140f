# Fourth paper (Contact Force Control of a Robotic Hand Using F/T Sensory Feedback with a Rigid Object), eq. 1: q_dot = tau / (J_eff s + B_eff)
"""The fourth paper's velocity-torque transformer: a velocity-mode hand driven by torques.

The controller computes a joint torque tau (N m) and the hand only takes joint velocity
commands, so tau is passed through the virtual joint dynamics J_eff q_ddot + B_eff q_dot = tau
with J_eff = J_m N^2 and B_eff = B_m N^2 (motor inertia kg m^2 and damping N m s/rad seen
through the harmonic drive's ratio N). A constant torque settles to q_dot = tau / B_eff with
time constant J_eff / B_eff.

Discretised exactly for a torque held over each period (zero-order hold, the way the loop
applies it): with a = exp(-B_eff dt / J_eff)

    q_dot[k+1] = a q_dot[k] + (1 - a) / B_eff * tau[k]        (B_eff > 0)
    q_dot[k+1] = q_dot[k] + dt / J_eff * tau[k]               (B_eff = 0: a pure inertia)

so the result does not depend on the loop rate (a 250 Hz loop and a 1 kHz loop agree at
common instants) and is stable for any dt. Parameters and torques may be scalars (one joint)
or arrays (one entry per joint, broadcast together).
"""

from __future__ import annotations

import numpy as np

from . import _checks


def _per_joint(name: str, value, *, allow_zero: bool) -> np.ndarray:
    array = _checks.finite_array(name, value)
    bad = array < 0.0 if allow_zero else array <= 0.0
    if np.any(bad):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'} for every joint, got {array!r}")
    return array


class VelocityTorqueTransformer:
    """Eq. 1, one state per joint: the commanded joint velocity (rad/s)."""

    def __init__(self, motor_inertia, motor_damping, gear_ratio):
        j_m = _per_joint("motor_inertia (J_m, kg m^2)", motor_inertia, allow_zero=False)
        b_m = _per_joint("motor_damping (B_m, N m s/rad)", motor_damping, allow_zero=True)
        ratio = _per_joint("gear_ratio (N)", gear_ratio, allow_zero=False)
        try:
            j_m, b_m, ratio = np.broadcast_arrays(j_m, b_m, ratio)
        except ValueError:
            raise ValueError(f"motor_inertia, motor_damping and gear_ratio have shapes {j_m.shape}, "
                             f"{b_m.shape}, {ratio.shape} that do not broadcast to one joint count") from None
        self.effective_inertia = j_m * ratio ** 2
        self.effective_damping = b_m * ratio ** 2
        self._velocity = np.zeros(self.effective_inertia.shape)

    @property
    def shape(self) -> tuple[int, ...]:
        return self._velocity.shape

    @property
    def velocity(self):
        return self._output(self._velocity)

    def reset(self, joint_velocity=0.0) -> None:
        """Start from the measured joint velocity (rad/s): no jump in the command."""
        velocity = _checks.finite_array("joint_velocity", joint_velocity)
        try:
            self._velocity = np.broadcast_to(velocity, self.shape).astype(float).copy()
        except ValueError:
            raise ValueError(f"joint_velocity has shape {velocity.shape}, the transformer has "
                             f"joint shape {self.shape}") from None

    def update(self, torque, dt: float):
        """The joint velocity command (rad/s) at the end of a period with ``torque`` (N m) held."""
        tau = _checks.finite_array("torque", torque)
        dt = _checks.period(dt)
        try:
            fits = np.broadcast_shapes(tau.shape, self.shape) == self.shape
        except ValueError:
            fits = False
        if not fits:
            raise ValueError(f"torque has shape {tau.shape}, the transformer has joint shape {self.shape}")
        j, b = self.effective_inertia, self.effective_damping
        rate = b * dt / j
        decay = np.exp(-rate)
        # (1 - a)/B_eff, written so that B_eff -> 0 tends smoothly to dt/J_eff.
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = np.where(b > 0.0, -np.expm1(-rate) / np.where(b > 0.0, b, 1.0), dt / j)
        self._velocity = decay * self._velocity + gain * tau
        return self._output(self._velocity)

    @staticmethod
    def _output(array: np.ndarray):
        return float(array) if array.shape == () else array.copy()
