"""Third paper (Adaptive Grasping by Multi Fingered Hand ...), eqs. 2-12: discrete-pole stability check of the DOB + force/position modes.

The loop is checked as the runtime runs it, on one axis of the contact frame: a fingertip of
(true) mass ``mass`` moving along the axis, driven by the disturbance observer of
`paper3_disturbance_observer` (nominal mass ``nominal_mass``, cutoff ``g_dis``) with the
acceleration reference a_ref = F_ref / nominal_mass (eq. 5 on one axis), F_ref from
`paper3_modes` (eqs. 8-12), sampled at ``period``. Every tick the controller reads
position, velocity and force, and issues a force that the drive applies from
``delay_samples`` ticks later (1: lock-step, a command written at one SYNC acts from the
next), held over the period (zero-order hold); the plant is integrated exactly over it.
In contact the environment is a spring ``env_stiffness`` (N/m) with a damper
``env_damping`` (N s/m) and the sensor reads its force; in free space nothing pushes back.

Cases, each a linear loop whose poles are those of its closed-loop state matrix:
- position in free space and in contact (force-constrained position below F_max is the same loop),
- force in contact (force-constrained position at F_max is the same loop); force mode in
  free space is not a regulator (the fingertip accelerates until it touches), not checked.
A gain set passes when every pole magnitude is below 1 - ``margin``.

For a multi-joint finger use `fingertip_mass` to get the mass along the axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _checks as checks
from .paper3_disturbance_observer import observer_gain
from .paper3_modes import PAPER_K_PF, PAPER_K_PF_UNIT, PAPER_K_PP, PAPER_K_VP


class Paper3UnstableGainsError(ValueError):
    """The gains make the sampled DOB + mode loop unstable on the stated fingertip."""


@dataclass(frozen=True)
class LoopCase:
    mode: str                   # "position" or "force"
    env_stiffness: float        # N/m, 0 = free space
    poles: np.ndarray           # z-plane

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.poles)))

    def describe(self, period: float) -> str:
        where = "free space" if self.env_stiffness == 0.0 else f"contact {self.env_stiffness:g} N/m"
        s = np.log(self.poles.astype(complex)) / period
        slowest = float(np.min(-s.real))
        return (f"{self.mode} mode, {where}: spectral radius {self.spectral_radius:.6f}, "
                f"slowest decay rate {slowest:.1f} 1/s")


def _expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = np.linalg.norm(matrix, ord=np.inf)
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = matrix / (2.0 ** squarings)
    result = np.eye(len(matrix))
    term = np.eye(len(matrix))
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _zoh(mass: float, stiffness: float, damping: float, period: float):
    """Exact discretisation of m x'' = u - k x - c x' with u held over ``period``."""
    augmented = np.zeros((3, 3))
    augmented[0, 1] = 1.0
    augmented[1, 0] = -stiffness / mass
    augmented[1, 1] = -damping / mass
    augmented[1, 2] = 1.0 / mass
    exp = _expm(augmented * period)
    return exp[:2, :2], exp[:2, 2]


def loop_poles(*, mass: float, nominal_mass: float, g_dis: float, period: float,
               kappa: float, k_pp: float, k_vp: float, mode: str,
               env_stiffness: float = 0.0, env_damping: float = 0.0,
               delay_samples: int = 1, dob_discretisation: str = "lowpass") -> LoopCase:
    """Closed-loop z-plane poles of one axis (see the module doc); ``dob_discretisation``
    is the observer's (paper3_disturbance_observer: "lowpass" or "integral")."""
    mass = checks.positive("mass", mass, "kg")
    nominal_mass = checks.positive("nominal_mass", nominal_mass, "kg")
    g_dis = checks.positive("g_dis", g_dis, "rad/s")
    period = checks.positive("period", period, "s")
    kappa = checks.positive("kappa", kappa)
    k_pp = checks.non_negative("k_pp", k_pp, "1/s")
    k_vp = checks.non_negative("k_vp", k_vp, "N s/m")
    stiffness = checks.non_negative("env_stiffness", env_stiffness, "N/m")
    damping = checks.non_negative("env_damping", env_damping, "N s/m")
    if mode not in ("position", "force"):
        raise ValueError(f"mode must be 'position' or 'force', got {mode!r}")
    if isinstance(delay_samples, bool) or not isinstance(delay_samples, int) or delay_samples < 0:
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    if mode == "force" and stiffness == 0.0:
        raise ValueError("force mode is only checked in contact: give env_stiffness > 0 N/m")

    phi, gamma = _zoh(mass, stiffness, damping, period)
    b = float(observer_gain(g_dis, period, dob_discretisation))
    d = delay_samples
    # state: x, v, v_prev, estimate, issued[k-1-d] .. issued[k-1]
    size = 4 + d + 1

    def step(state: np.ndarray) -> np.ndarray:
        x, v, v_prev, estimate = state[:4]
        issued = state[4:]
        force = stiffness * x + damping * v
        estimate = (1.0 - b) * estimate + b * (issued[0] - nominal_mass * (v - v_prev) / period)
        target = k_vp * (-k_pp * x - v) if mode == "position" else 0.0
        command = kappa * (target - force) + estimate     # nominal_mass * (F_ref / nominal_mass)
        history = np.append(issued[1:], command)
        applied = history[0] if d > 0 else command
        x_next, v_next = phi @ np.array([x, v]) + gamma * applied
        return np.concatenate([[x_next, v_next, v, estimate], history])

    matrix = np.column_stack([step(unit) for unit in np.eye(size)])
    return LoopCase(mode, stiffness, np.linalg.eigvals(matrix))


def fingertip_mass(jacobian, inertia, direction) -> float:
    """Mass (kg) the fingertip shows along the unit ``direction`` (base frame) when each
    joint is an independent inertia ``inertia`` (kg m^2, as the DOB makes it):
    1 / (n^T J_v diag(1/I) J_v^T n), J_v the linear rows of the 6 x n Jacobian."""
    jacobian = checks.array("jacobian", jacobian)
    inertia = checks.per_axis("inertia", inertia, jacobian.shape[1], minimum=0.0, strict=True)
    n = checks.array("direction", direction, (3,))
    n = n / np.linalg.norm(n)
    mobility = float(n @ jacobian[:3] @ np.diag(1.0 / inertia) @ jacobian[:3].T @ n)
    if mobility <= 0.0:
        raise ValueError("the finger cannot move along that direction in this posture (singular)")
    return 1.0 / mobility


def check_force_position_modes(*, mass: float, g_dis: float, period: float, env_stiffness,
                               nominal_mass: float | None = None,
                               k_pp: float = PAPER_K_PP, k_vp: float = PAPER_K_VP,
                               k_pf: float = PAPER_K_PF, k_pf_unit: float = PAPER_K_PF_UNIT,
                               env_damping: float = 0.0,
                               delay_samples: int = 1, margin: float = 0.0,
                               dob_discretisation: str = "lowpass") -> list[LoopCase]:
    """Every case of the module doc for each contact stiffness in ``env_stiffness`` (N/m,
    one value or several: the rig's contacts; there is no safe default, a stiffer contact
    needs a faster loop); raises Paper3UnstableGainsError naming the worst case (with its
    numbers) when any pole magnitude reaches 1 - ``margin``."""
    margin = checks.finite("margin", margin)
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must be within [0, 1), got {margin!r}")
    kappa = checks.positive("k_pf", k_pf) * checks.positive("k_pf_unit", k_pf_unit)
    stiffnesses = [checks.positive("env_stiffness", k, "N/m") for k in np.atleast_1d(env_stiffness)]
    common = dict(mass=mass, nominal_mass=mass if nominal_mass is None else nominal_mass,
                  g_dis=g_dis, period=period, kappa=kappa, k_pp=k_pp, k_vp=k_vp,
                  env_damping=env_damping, delay_samples=delay_samples,
                  dob_discretisation=dob_discretisation)
    cases = [loop_poles(mode="position", env_stiffness=0.0, **common)]
    for k in stiffnesses:
        cases.append(loop_poles(mode="position", env_stiffness=k, **common))
        cases.append(loop_poles(mode="force", env_stiffness=k, **common))
    worst = max(cases, key=lambda c: c.spectral_radius)
    if worst.spectral_radius >= 1.0 - margin:
        raise Paper3UnstableGainsError(
            f"unstable: g_dis {g_dis:g} rad/s, period {period * 1e3:g} ms, K_PP {k_pp:g}, "
            f"K_VP {k_vp:g}, K_PF {k_pf:g} (kappa {kappa:.4g}), fingertip mass {mass:g} kg: "
            f"{worst.describe(period)} (must be < {1.0 - margin:.6f}). Lower K_PF or g_dis, "
            f"or run the loop faster.")
    return cases
