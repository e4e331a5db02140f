"""Third paper (Adaptive Grasping by Multi Fingered Hand ...), eqs. 1-4: disturbance observer and robust acceleration control.

The joint is a torque-mode drive (CiA 402 cyclic synchronous torque): the law outputs a
torque in N*m, so the paper's current path (I_ref = J_n/K_n a_ref, I_cmp = tau_dis_hat/K_n,
eq. 4) is written in torque: K_n I_a is the commanded torque and

    tau_ref = J_n a_ref + tau_dis_hat                               (eqs. 2, 4, Fig. 2)
    tau_dis_hat = g_dis/(s + g_dis) (tau_applied - J_n s omega)      (eq. 2, first line)

Everything the nominal model J_n omega' = tau does not explain is the disturbance (eq. 1):
inertia error, torque-constant error, Coulomb and viscous friction, gravity, and the
reaction force of a contact. Below g_dis it is cancelled, so the joint follows a_ref as a
pure nominal inertia. Eq. 3 (tau_dis_hat = g_dis/(s + K_t/K_n g_dis) tau_dis) is the same
loop seen from the true torque constant; with the amp's torque constant as the nominal one
(K_t = K_n, the torque mode) it is the first-order low-pass g_dis/(s + g_dis).

Discretisation (period dt, may vary per call): the low-pass pole is mapped exactly,
a = exp(-g_dis dt), unit DC gain, and the pseudo-derivative s omega is the backward
difference of the sampled velocity:

    tau_dis_hat[k] = a tau_dis_hat[k-1]
                     + (1 - a) (tau_applied[k-1 -> k] - J_n (omega[k] - omega[k-1]) / dt)

For a constant period this is algebraically the paper's second line of eq. 2 (the
velocity form, no explicit derivative) with its gain g_dis J_n discretised as
J_n (1 - a) / (a dt); on the joint J omega' = tau + d with J = J_n the estimate of a step
in d then converges as exactly a^k = exp(-g_dis t): time constant 1/g_dis.
tau_applied is the torque the drive actually applied over the last period: the command
issued ``command_delay`` ticks before (1 in lock-step: a command written at one SYNC acts
from the next), after the torque limit, so saturation never winds the estimate up.

The paper's velocity omega_hat comes from the encoder through a pseudo-differentiator with
cutoff g_pd; the servo amps here report velocity, and `PseudoDifferentiator` is provided for
drives that report only position.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from . import _checks as checks

#: The paper's sampling time (Table I): 0.25 ms.
PAPER_PERIOD_S = 0.25e-3
#: The paper's range for the disturbance-observer cutoff (Sec. II-F): 120-160 rad/s.
PAPER_G_DIS_RANGE_RAD_S = (120.0, 160.0)


class RobustAccelerationController:
    """Per-joint disturbance observer + acceleration controller: a_ref in, torque out.

    ``nominal_inertia`` J_n (kg m^2, one per joint), ``g_dis`` cutoff (rad/s, scalar or per
    joint), ``torque_limit`` (N m, optional: the command is clipped to +-limit and the DOB
    uses the clipped value), ``command_delay`` ticks between issuing a torque and the drive
    applying it (0 or more).
    """

    def __init__(self, nominal_inertia, g_dis: float = 140.0, *, torque_limit=None,
                 command_delay: int = 0):
        self.nominal_inertia = np.atleast_1d(checks.array("nominal_inertia", nominal_inertia))
        if self.nominal_inertia.ndim != 1 or np.any(self.nominal_inertia <= 0.0):
            raise ValueError(f"nominal_inertia must be > 0 kg m^2 for every joint, got "
                             f"{self.nominal_inertia.tolist()}")
        n = self.nominal_inertia.size
        self.g_dis = checks.per_axis("g_dis", g_dis, n, minimum=0.0, strict=True, unit="rad/s")
        self.torque_limit = None if torque_limit is None else checks.per_axis(
            "torque_limit", torque_limit, n, minimum=0.0, strict=True, unit="N m")
        if isinstance(command_delay, bool) or not isinstance(command_delay, int) or command_delay < 0:
            raise ValueError(f"command_delay must be a whole number of ticks >= 0, got {command_delay!r}")
        self.command_delay = command_delay
        self.reset(np.zeros(n))

    @property
    def joints(self) -> int:
        return self.nominal_inertia.size

    def reset(self, velocity, torque=0.0) -> None:
        """Activate from the measured joint ``velocity`` (rad/s) and the ``torque`` the drive
        applies now (N m, e.g. its last command): the estimate starts as that torque, so the
        first command with a_ref = 0 is the torque already applied (no jump)."""
        n = self.joints
        self._velocity = checks.per_axis("velocity", velocity, n)
        torque = checks.per_axis("torque", torque, n)
        self._estimate = torque.copy()
        self._issued = deque([torque.copy() for _ in range(self.command_delay + 1)],
                             maxlen=self.command_delay + 1)

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """tau_dis_hat (N m): what the nominal model does not explain, low-passed."""
        return self._estimate.copy()

    @property
    def last_command(self) -> np.ndarray:
        return self._issued[-1].copy()

    def update(self, velocity, acceleration_ref, dt: float) -> np.ndarray:
        """One tick: measured joint ``velocity`` (rad/s), ``acceleration_ref`` (rad/s^2)
        -> torque command (N m)."""
        dt = checks.period(dt)
        n = self.joints
        velocity = checks.per_axis("velocity", velocity, n)
        acceleration_ref = checks.per_axis("acceleration_ref", acceleration_ref, n)
        a = np.exp(-self.g_dis * dt)
        applied = self._issued[0]
        nominal_torque = self.nominal_inertia * (velocity - self._velocity) / dt
        self._estimate = a * self._estimate + (1.0 - a) * (applied - nominal_torque)
        self._velocity = velocity
        torque = self.nominal_inertia * acceleration_ref + self._estimate
        if self.torque_limit is not None:
            torque = np.clip(torque, -self.torque_limit, self.torque_limit)
        self._issued.append(torque)
        return torque.copy()


class PseudoDifferentiator:
    """omega_hat = g_pd s/(s + g_pd) theta (the paper's velocity from the motor angle):
    backward difference through a first-order low-pass with its pole mapped exactly."""

    def __init__(self, g_pd: float, joints: int = 1):
        self.g_pd = checks.positive("g_pd", g_pd, "rad/s")
        if not isinstance(joints, int) or joints < 1:
            raise ValueError(f"joints must be a whole number >= 1, got {joints!r}")
        self.joints = joints
        self.reset(np.zeros(joints))

    def reset(self, position, velocity=0.0) -> None:
        """Start from the measured ``position`` (rad) and ``velocity`` (rad/s)."""
        self._position = checks.per_axis("position", position, self.joints)
        self._velocity = checks.per_axis("velocity", velocity, self.joints)

    def update(self, position, dt: float) -> np.ndarray:
        dt = checks.period(dt)
        position = checks.per_axis("position", position, self.joints)
        a = np.exp(-self.g_pd * dt)
        self._velocity = a * self._velocity + (1.0 - a) * (position - self._position) / dt
        self._position = position
        return self._velocity.copy()
