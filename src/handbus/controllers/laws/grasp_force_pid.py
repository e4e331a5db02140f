# Fourth paper (Contact Force Control of a Robotic Hand Using F/T Sensory Feedback with a Rigid Object), eqs. 8-12: lambda_c = k_gp*dLambda + k_gi*int(dLambda) - k_gd*p_dot, tau_g = -J^T(lambda_c L/|L|)
"""Grasp-force control along the thumb-to-index direction (fourth paper, section II.B).

For the controlled fingertip (the index in the paper) and the opposing one (the thumb):

    u        = L / |L|,  L = p_index - p_thumb        the grasp direction, thumb to index
    lambda   = u^T f_ext                               eq. 11: grasp force felt (N)
    lambda_c = k_gp dLambda + k_gi int(dLambda) dt - k_gd p_dot_g      eq. 10, dLambda = lambda_d - lambda
    tau_g    = -J^T (lambda_c u)                       eq. 9: joint torque (N m)
    tau      = tau_g + tau_c                           eq. 8

Sign conventions (the paper states none): f_ext is the force the object exerts on the
fingertip sensor, so pressing the object gives lambda > 0; -lambda_c u pushes the index
toward the thumb, so lambda_c > 0 closes the grasp; p_dot_g is the fingertip's closing speed
along the grasp direction, -u^T p_dot_index, so the damping term brakes closing. Swap the two
fingertips to control the thumb. The paper's gains: k_gp = 0.1 (within 1 s, no overshoot) or
0.3 (faster, overshoot), k_gi = 1e-5, k_gd = 0.25, at 250 Hz; units N/N, 1/s, N s/m.
tau then goes through the velocity-torque transformer (`velocity_torque`, eq. 1) to become
the joint velocity command.

Eq. 12, tau_c = (E - L L^+T) f_ext, is the tangential part of f_ext (L L^+ = u u^T); as
printed it is a force, so it is mapped to joints with J^T here and scaled by a compliance
gain k_c (ours). The paper leaves it out of its experiments, and so does the default k_c = 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import _checks

PAPER_KGP = 0.1
PAPER_KGP_FAST = 0.3
PAPER_KGI = 1e-5
PAPER_KGD = 0.25
PAPER_RATE_HZ = 250.0


def grasp_direction(fingertip, opposing_fingertip) -> np.ndarray:
    """u = (p_fingertip - p_opposing) / |...|: eq. 9's unit vector, thumb to index for the index."""
    p = _checks.finite_array("fingertip", fingertip, (3,))
    q = _checks.finite_array("opposing_fingertip", opposing_fingertip, (3,))
    span = p - q
    length = float(np.linalg.norm(span))
    if length < 1e-9:
        raise ValueError(f"fingertip and opposing_fingertip coincide at {p!r}: the grasp direction is undefined")
    return span / length


def grasp_force_along(direction: np.ndarray, external_force) -> float:
    """Eq. 11: lambda = u^T f_ext (N)."""
    return float(direction @ _checks.finite_array("external_force", external_force, (3,)))


def _jacobian(jacobian) -> np.ndarray:
    j = _checks.finite_array("jacobian", jacobian)
    if j.ndim != 2 or j.shape[0] != 3:
        raise ValueError(f"jacobian must be the 3 x n position Jacobian of the fingertip, got shape {j.shape}")
    return j


def grasp_torque(jacobian, direction: np.ndarray, command_force: float) -> np.ndarray:
    """Eq. 9: tau_g = -J^T (lambda_c u), N m per joint."""
    return -_jacobian(jacobian).T @ (command_force * direction)


def tangential_compliance_torque(jacobian, direction: np.ndarray, external_force, gain: float) -> np.ndarray:
    """Eq. 12 mapped to joints: k_c J^T (E - u u^T) f_ext."""
    f = _checks.finite_array("external_force", external_force, (3,))
    tangential = f - direction * float(direction @ f)
    return gain * (_jacobian(jacobian).T @ tangential)


class GraspForcePID:
    """Eq. 10, the scalar law: the command force lambda_c (N) along the grasp direction.

    The integral is kept already multiplied by k_gi (backward Euler), so a reset can set
    the command's starting value exactly and a gain change does not jump the output.
    """

    def __init__(self, k_gp: float = PAPER_KGP, k_gi: float = PAPER_KGI, k_gd: float = PAPER_KGD,
                 command_limit: float = math.inf):
        self.k_gp = _checks.non_negative("k_gp", k_gp)
        self.k_gi = _checks.non_negative("k_gi", k_gi, "1/s")
        self.k_gd = _checks.non_negative("k_gd", k_gd, "N s/m")
        if math.isnan(command_limit) or command_limit <= 0.0:
            raise ValueError(f"command_limit must be > 0 N (math.inf for none), got {command_limit!r}")
        self.command_limit = float(command_limit)
        self._integral = 0.0

    @property
    def integral_term(self) -> float:
        return self._integral

    def reset(self, integral_term: float = 0.0) -> None:
        """Start with k_gi*int(dLambda) = ``integral_term`` N (0: the command starts from the
        measured error and speed alone; the transformer's velocity carries the motion)."""
        self._integral = _checks.finite("integral_term", integral_term)

    def update(self, force_desired: float, force_measured: float, closing_speed: float, dt: float) -> float:
        desired = _checks.finite("force_desired", force_desired)
        measured = _checks.finite("force_measured", force_measured)
        speed = _checks.finite("closing_speed", closing_speed)
        dt = _checks.period(dt)
        error = desired - measured
        integral = self._integral + self.k_gi * error * dt
        unclipped = self.k_gp * error + integral - self.k_gd * speed
        command = min(max(unclipped, -self.command_limit), self.command_limit)
        # Conditional integration: no wind-up while the command sits in its limit.
        if command == unclipped or (error > 0.0) != (unclipped > 0.0):
            self._integral = integral
        return command


class GraspTorque(NamedTuple):
    torque: np.ndarray        # tau = tau_g + tau_c, N m per joint
    command_force: float      # lambda_c, N
    grasp_force: float        # lambda, N (eq. 11)
    direction: np.ndarray     # u


class GraspForceController:
    """Eqs. 8-12 for one fingertip: from positions, F/T and Jacobian to the joint torque."""

    def __init__(self, pid: GraspForcePID | None = None, tangential_compliance: float = 0.0):
        self.pid = pid if pid is not None else GraspForcePID()
        self.tangential_compliance = _checks.non_negative("tangential_compliance", tangential_compliance)

    def reset(self, integral_term: float = 0.0) -> None:
        self.pid.reset(integral_term)

    def update(self, force_desired: float, fingertip, opposing_fingertip, external_force,
               fingertip_velocity, jacobian, dt: float) -> GraspTorque:
        u = grasp_direction(fingertip, opposing_fingertip)
        velocity = _checks.finite_array("fingertip_velocity", fingertip_velocity, (3,))
        measured = grasp_force_along(u, external_force)
        closing_speed = -float(u @ velocity)
        command = self.pid.update(force_desired, measured, closing_speed, dt)
        torque = grasp_torque(jacobian, u, command)
        if self.tangential_compliance:
            torque = torque + tangential_compliance_torque(jacobian, u, external_force, self.tangential_compliance)
        return GraspTorque(torque, command, measured, u)
