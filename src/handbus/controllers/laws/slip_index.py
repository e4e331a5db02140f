# First paper (Control of Grasp Forces for Robotic Hands Based on Human Capabilities), eq. 11: V = f - mu*F, dV = df - mu*dF
"""Slip index of the first paper (the second paper's eqs. 5-6 are the same with F_i, N_i).

V says how far a finger is from the edge of slip (V = 0 at the edge, negative when safe);
dV says whether the forces move it toward the edge (dV > 0) and how fast. f is the friction
(tangential) force at the finger and F the grasp (normal) force, both in N, both as the same
finger feels them. dV is the change over the paper's sample period (10 ms by default), taken
over that time window whatever the loop rate (see `_window`). f/F, which reaches mu as the
finger starts to slip (eq. 10), is returned too since the paper plots it next to dV.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from . import _checks
from ._window import WindowedChange

#: The first paper's A/D sample period: dV (and df in eq. 12) is the change over this.
PAPER_SAMPLE_PERIOD = 0.010


class SlipState(NamedTuple):
    v: float            # V = f - mu*F (N); >= 0 at or past the edge of slip
    dv: float           # change of V over the window (N); > 0: moving toward the edge
    friction_ratio: float  # f/F (NaN while F <= 0)


class SlipIndex:
    """Eq. 11 for one finger: V and dV from the measured friction and grasp forces."""

    def __init__(self, mu: float, window: float = PAPER_SAMPLE_PERIOD):
        self.mu = _checks.positive("mu", mu)
        self._dv = WindowedChange(window)

    @property
    def window(self) -> float:
        return self._dv.window

    def reset(self, friction_force: float, grasp_force: float) -> None:
        """Start from the measured forces: the first update sees dV = 0 if they have not moved."""
        f = _checks.finite("friction_force", friction_force)
        F = _checks.finite("grasp_force", grasp_force)
        self._dv.reset(f - self.mu * F)

    def update(self, friction_force: float, grasp_force: float, dt: float) -> SlipState:
        f = _checks.finite("friction_force", friction_force)
        F = _checks.finite("grasp_force", grasp_force)
        dt = _checks.period(dt)
        v = f - self.mu * F
        # V is linear in f and F, so its change over the window is df - mu*dF exactly.
        dv = self._dv.update(v, dt)
        ratio = f / F if F > 0.0 else math.nan
        return SlipState(v, dv, ratio)
