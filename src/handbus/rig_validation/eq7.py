"""The second paper's measured plant, eq. 7, solved in closed form for a velocity command step.

    Theta_m(s) / Omega_r(s) = (99.16 s + 11919.6) / (s (s^2 + 218.36 s + 11919.6))

(A Study of Human Grasping Ability..., eq. 7: servo amp + DC motor + harmonic drive, motor
position for a commanded motor velocity). So the velocity Omega_m = s Theta_m follows
G(s) = (b1 s + b0) / ((s - p1)(s - p2)). For a step of height W at t = 0, by partial
fractions of G(s) W / s and G(s) W / s^2:

    omega(t) = W (1 + sum_i r_i / p_i e^(p_i t))
    theta(t) = W (t + sum_i r_i / p_i^2 (e^(p_i t) - 1))

with r_i = (b1 p_i + b0) / (p_i - p_j) the residues of G at its poles (G(0) = 1). The poles
of eq. 7 are real and distinct (-110.00 and -108.36 1/s, i.e. almost critically damped).
"""

from __future__ import annotations

import numpy as np

#: eq. 7 numerator b1 s + b0 and denominator s^2 + a1 s + a0 of Omega_m / Omega_r.
B1, B0 = 99.16, 11919.6
A1, A0 = 218.36, 11919.6


def poles() -> tuple[complex, complex]:
    p1, p2 = np.roots([1.0, A1, A0]).astype(complex)
    if abs(p1 - p2) < 1e-9 * abs(p1):
        raise ValueError("eq. 7 closed form needs distinct poles")  # pragma: no cover - they are
    return complex(p1), complex(p2)


def step_response(t: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Motor velocity (rad/s) and angle (rad, from 0) of eq. 7 for a velocity command that
    steps from 0 to ``step`` rad/s at t = 0; t in s (t < 0 gives the plant at rest)."""
    t = np.asarray(t, dtype=float)
    tt = np.maximum(t, 0.0)
    p1, p2 = poles()
    omega = np.ones_like(tt, dtype=complex)
    theta = tt.astype(complex)
    for p, q in ((p1, p2), (p2, p1)):
        r = (B1 * p + B0) / (p - q)
        e = np.exp(p * tt)
        omega += r / p * e
        theta += r / p**2 * (e - 1.0)
    return step * omega.real, step * theta.real


def dc_gain() -> float:
    """Omega_m / Omega_r at s = 0 (1: the velocity loop has no steady-state error)."""
    return B0 / A0
