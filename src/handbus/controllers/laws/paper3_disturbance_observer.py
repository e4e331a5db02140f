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

Discretisation (period dt, may vary per call). The pseudo-derivative s omega is the backward
difference of the sampled velocity and tau_applied the torque the drive applied over the last
period; the low-pass is one of two first-order maps with per-tick gain b (``discretisation``):

    tau_dis_hat[k] = (1 - b) tau_dis_hat[k-1]
                     + b (tau_applied[k-1 -> k] - J_n (omega[k] - omega[k-1]) / dt)

- "lowpass": b = 1 - exp(-g_dis dt), the filter's pole mapped exactly (unit DC gain). On the
  joint J omega' = tau + d with J = J_n a step in d is then estimated as exactly
  1 - exp(-g_dis t): time constant 1/g_dis.
- "integral": b = g_dis dt (needs g_dis dt < 2). In the loop, with tau = J_n a_ref +
  tau_dis_hat, the continuous eqs. 2-4 reduce to tau_dis_hat' = g_dis J_n (a_ref - omega'):
  the estimate is the integral of the acceleration error with gain g_dis J_n. "integral"
  samples that integral exactly; "lowpass" makes its gain (1 - exp(-g_dis dt))/dt per
  second instead of g_dis. The two agree when g_dis dt << 1 (the paper: 0.035, gain
  137.6 1/s for g_dis = 140), not at g_dis dt ~ 1: at 9 ms and g_dis = 140 rad/s
  "lowpass" integrates at 79.6 1/s, below the paper's whole 120-160 range.

Where this matters is a joint that does not move: a stuck gear (Coulomb friction inside its
band), a joint against a stop. There the "disturbance" is the reaction to the command itself
(omega' = 0, so tau_dis_hat tends to tau_applied), and the loop can only integrate through it:
the command ramps at the integral gain times J_n a_ref, g_dis J_n a_ref with "integral",
(1 - exp(-g_dis dt))/dt J_n a_ref with "lowpass" (`stuck_ramp_rate`). A step of d on a
moving joint is estimated with the pole 1 - b: 0.28 ("lowpass") or -0.26 ("integral", a
sign-alternating but faster decay) at g_dis dt = 1.26; with J != J_n the estimate loop's
pole is 1 - b J_n/J, stable for J > b J_n / 2.

tau_applied is the command issued ``command_delay`` ticks before, after the torque limit, so
saturation never winds the estimate up. ``command_delay`` is 1 for a drive that latches the
command at the next SYNC (a synchronous RPDO, transmission type 0-240) and 0 for one that
applies it on reception before the SYNC that advances its physics (the rigs here: RPDO2 is
event-driven, type 255).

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
#: The two maps of the observer's low-pass to a sampled loop (module doc).
DISCRETISATIONS = ("lowpass", "integral")


def observer_gain(g_dis, dt: float, discretisation: str = "lowpass"):
    """Per-tick gain b of the observer's low-pass (module doc): 1 - exp(-g_dis dt) for
    "lowpass", g_dis dt for "integral" (refused at g_dis dt >= 2: the estimate diverges)."""
    g_dis = np.asarray(g_dis, dtype=float)
    if discretisation == "lowpass":
        return 1.0 - np.exp(-g_dis * dt)
    if discretisation == "integral":
        b = g_dis * dt
        if np.any(b >= 2.0):
            raise ValueError(f"discretisation 'integral' needs g_dis * dt < 2, got g_dis "
                             f"{np.max(g_dis):g} rad/s at dt {dt * 1e3:g} ms ({np.max(b):.3g}): "
                             f"lower g_dis, shorten the period or use 'lowpass'")
        return b
    raise ValueError(f"discretisation must be one of {', '.join(DISCRETISATIONS)}, got {discretisation!r}")


def stuck_ramp_rate(g_dis, dt: float, discretisation: str = "lowpass"):
    """1/s: on a joint that does not move, the command grows by this times J_n a_ref per
    second (the integral gain of the estimate, module doc)."""
    return observer_gain(g_dis, dt, discretisation) / dt


class RobustAccelerationController:
    """Per-joint disturbance observer + acceleration controller: a_ref in, torque out.

    ``nominal_inertia`` J_n (kg m^2, one per joint), ``g_dis`` cutoff (rad/s, scalar or per
    joint), ``torque_limit`` (N m, optional: the command is clipped to +-limit and the DOB
    uses the clipped value), ``command_delay`` ticks between issuing a torque and the drive
    applying it (0 or more), ``discretisation`` of the low-pass: "lowpass" or "integral"
    (module doc; "integral" keeps the loop's integral gain g_dis at a long period).
    """

    def __init__(self, nominal_inertia, g_dis: float = 140.0, *, torque_limit=None,
                 command_delay: int = 0, discretisation: str = "lowpass"):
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
        if discretisation not in DISCRETISATIONS:
            raise ValueError(f"discretisation must be one of {', '.join(DISCRETISATIONS)}, got {discretisation!r}")
        self.discretisation = discretisation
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
        b = observer_gain(self.g_dis, dt, self.discretisation)
        applied = self._issued[0]
        nominal_torque = self.nominal_inertia * (velocity - self._velocity) / dt
        self._estimate = (1.0 - b) * self._estimate + b * (applied - nominal_torque)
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
