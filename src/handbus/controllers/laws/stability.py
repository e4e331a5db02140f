"""Stability checks the runtime calls before it lets a force loop run: discrete-time poles.

Each check models one loop as the runtime runs it, sampled at ``period``: every tick the
controller reads the measurement, updates, and writes its command, which the drive applies
from the next tick on (``delay_samples`` = 1, the lock-step SYNC cycle; 0 for an ideal
same-instant command). The command is held over each period (zero-order hold) and the
plant is integrated exactly over it, so the poles are those of the sampled loop, not of a
continuous approximation. Poles come from the closed-loop state matrix, built by stepping
the (linear) loop from each unit state; gains whose largest pole magnitude is not below
1 - ``margin`` raise UnstableGainsError with the numbers.

Force servo (first paper, Fig. 7; `force_servo`): velocity-mode driver as the first-order lag
k1/(tau s + 1) from commanded to actual shaft speed, shaft angle theta its integral, grasp
force F = k2 kx theta. Controller: the PI of `ForceServoPI` with backward-Euler integral.
(The setpoint weight changes zeros, not poles.)

Grasp-force PI-D (fourth paper, eqs. 1, 9-11; `grasp_force_pid`, `velocity_torque`): one
joint closing the fingertip on a rigid object along the grasp direction, fingertip travel
x = lever * q, contact force lambda = contact_stiffness * x (the F/T sensor and object in
series, held in contact), measured closing speed lever * q_dot. The controller is eq. 10, the
torque tau = lever * lambda_c (eq. 9 for one joint) and the transformer (eq. 1, exact ZOH)
whose output is the velocity command; the velocity servo follows it with a first-order lag
``velocity_lag`` (0: ideal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import _checks
from .force_servo import ForceServoPlant, critically_damped_gains


class UnstableGainsError(ValueError):
    """The gains make the sampled loop unstable (or not damped enough) on the stated plant."""


@dataclass(frozen=True)
class LoopPoles:
    poles: np.ndarray        # closed-loop poles in the z-plane
    period: float            # s

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.poles)))

    @property
    def damping_ratios(self) -> np.ndarray:
        """zeta of each pole mapped back by s = ln(z)/T (1 for a positive real pole, 0 on the
        unit circle; a pole at z = 0 is a pure delay, reported as 1)."""
        zeta = np.ones(len(self.poles))
        for i, z in enumerate(self.poles):
            if abs(z) < 1e-12:
                continue
            s = np.log(complex(z)) / self.period
            zeta[i] = -s.real / abs(s) if abs(s) > 0 else 0.0
        return zeta

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def _closed_loop_matrix(step: Callable[[np.ndarray], np.ndarray], size: int) -> np.ndarray:
    return np.column_stack([step(np.eye(size)[i]) for i in range(size)])


def _delay(delay_samples: int) -> int:
    if int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    return int(delay_samples)


def _lag_step(velocity: float, position: float, command: float, lag: float, gain: float, period: float):
    """Exact ZOH step of a first-order velocity lag gain/(lag s + 1) and its integral."""
    if lag == 0.0:
        return gain * command, position + period * gain * command
    a = math.exp(-period / lag)
    return (a * velocity + gain * (1.0 - a) * command,
            position + lag * (1.0 - a) * velocity + gain * (period - lag * (1.0 - a)) * command)


def force_servo_poles(kp: float, ki: float, period: float, plant: ForceServoPlant,
                      delay_samples: int = 1) -> LoopPoles:
    """Closed-loop poles of the sampled PI force servo on Fig. 7's plant."""
    kp = _checks.non_negative("kp", kp)
    ki = _checks.non_negative("ki", ki)
    period = _checks.positive("period", period, "s")
    delay = _delay(delay_samples)
    force_per_rad = plant.k2 * plant.kx

    # State: shaft speed, shaft angle, the ki-scaled integral (left out when ki = 0: an
    # unused integrator would show as a false pole at z = 1), then the commands in flight.
    integrating = ki > 0.0

    def step(x: np.ndarray) -> np.ndarray:
        w, theta = x[0], x[1]
        integral = x[2] if integrating else 0.0
        pending = list(x[2 + integrating:])
        error = -force_per_rad * theta            # reference 0: the loop's own dynamics
        integral = integral + ki * period * error
        command = kp * error + integral
        pending.append(command)
        applied = pending.pop(0)
        w, theta = _lag_step(w, theta, applied, plant.tau, plant.k1, period)
        return np.array([w, theta, *([integral] if integrating else []), *pending])

    return LoopPoles(np.linalg.eigvals(_closed_loop_matrix(step, 2 + integrating + delay)), period)


def _require(poles: LoopPoles, margin: float, min_damping: float | None, what: str, hint: str) -> LoopPoles:
    margin = _checks.in_range("margin", margin, 0.0, 1.0)
    radius = poles.spectral_radius
    if radius >= 1.0 - margin:
        raise UnstableGainsError(
            f"{what}: the sampled loop is unstable, largest closed-loop pole |z| = {radius:.4f} "
            f"(must be < {1.0 - margin:.4f}); poles {np.round(poles.poles, 4).tolist()}. {hint}")
    if min_damping is not None:
        zeta = float(np.min(poles.damping_ratios))
        if zeta < min_damping:
            raise UnstableGainsError(
                f"{what}: least damped closed-loop pole has zeta = {zeta:.3f}, below the "
                f"required {min_damping}; poles {np.round(poles.poles, 4).tolist()}. {hint}")
    return poles


def check_force_servo(kp: float, ki: float, period: float, plant: ForceServoPlant, *,
                      delay_samples: int = 1, margin: float = 0.0,
                      min_damping: float | None = None) -> LoopPoles:
    """The poles if the force servo is stable (and damped to ``min_damping``), else UnstableGainsError."""
    poles = force_servo_poles(kp, ki, period, plant, delay_samples)
    suggested = critically_damped_gains(plant, period, delay_samples)
    return _require(
        poles, margin, min_damping,
        f"force servo kp={kp} (rad/s)/N, ki={ki} (rad/s)/(N s) at period {period} s "
        f"(delay {delay_samples}) on tau={plant.tau:.4g} s, k1*k2*kx={plant.loop_gain:.4g} N/rad",
        f"Critically damped gains for this plant and period: kp={suggested.kp:.4g}, "
        f"ki={suggested.ki:.4g}, setpoint_weight={suggested.setpoint_weight:.3g}; "
        f"a shorter period (well under 3*tau = {3 * plant.tau:.3g} s) also helps.")


@dataclass(frozen=True)
class GraspAxisPlant:
    """The fourth paper's finger along its grasp direction, for `grasp_pid_poles`:
    ``contact_stiffness`` N/m (sensor and object in series), ``lever`` m of fingertip travel
    per joint radian, ``velocity_lag`` s of the joint velocity servo (0: ideal)."""

    contact_stiffness: float
    lever: float
    velocity_lag: float = 0.0

    def __post_init__(self):
        _checks.positive("contact_stiffness", self.contact_stiffness, "N/m")
        _checks.positive("lever", self.lever, "m/rad")
        _checks.non_negative("velocity_lag", self.velocity_lag, "s")


def grasp_pid_poles(k_gp: float, k_gi: float, k_gd: float, period: float,
                    effective_inertia: float, effective_damping: float, plant: GraspAxisPlant,
                    delay_samples: int = 1) -> LoopPoles:
    """Closed-loop poles of eq. 10 through eq. 1 on a velocity-servoed joint in contact."""
    k_gp = _checks.non_negative("k_gp", k_gp)
    k_gi = _checks.non_negative("k_gi", k_gi)
    k_gd = _checks.non_negative("k_gd", k_gd)
    period = _checks.positive("period", period, "s")
    j = _checks.positive("effective_inertia", effective_inertia, "kg m^2")
    b = _checks.non_negative("effective_damping", effective_damping, "N m s/rad")
    delay = _delay(delay_samples)
    decay = math.exp(-b * period / j)
    gain = -math.expm1(-b * period / j) / b if b > 0.0 else period / j
    stiffness, lever = plant.contact_stiffness, plant.lever

    # State: joint speed, joint angle (from the unloaded contact), transformer output, the
    # k_gi-scaled integral (left out when k_gi = 0), then the commands in flight.
    integrating = k_gi > 0.0

    def step(x: np.ndarray) -> np.ndarray:
        w, q, command = x[0], x[1], x[2]
        integral = x[3] if integrating else 0.0
        pending = list(x[3 + integrating:])
        error = -stiffness * lever * q
        integral = integral + k_gi * period * error
        command_force = k_gp * error + integral - k_gd * lever * w
        command = decay * command + gain * lever * command_force
        pending.append(command)
        applied = pending.pop(0)
        w, q = _lag_step(w, q, applied, plant.velocity_lag, 1.0, period)
        return np.array([w, q, command, *([integral] if integrating else []), *pending])

    return LoopPoles(np.linalg.eigvals(_closed_loop_matrix(step, 3 + integrating + delay)), period)


def check_grasp_force_pid(k_gp: float, k_gi: float, k_gd: float, period: float,
                          effective_inertia: float, effective_damping: float, plant: GraspAxisPlant, *,
                          delay_samples: int = 1, margin: float = 0.0,
                          min_damping: float | None = None) -> LoopPoles:
    """The poles if the grasp-force PI-D is stable (and damped to ``min_damping``), else UnstableGainsError."""
    poles = grasp_pid_poles(k_gp, k_gi, k_gd, period, effective_inertia, effective_damping, plant, delay_samples)
    return _require(
        poles, margin, min_damping,
        f"grasp-force PI-D k_gp={k_gp}, k_gi={k_gi}, k_gd={k_gd} at period {period} s "
        f"(delay {delay_samples}) with J_eff={effective_inertia:.4g}, B_eff={effective_damping:.4g} on "
        f"contact stiffness {plant.contact_stiffness:.4g} N/m, lever {plant.lever:.4g} m/rad",
        "Lower k_gp, raise k_gd or B_eff, or shorten the period.")
