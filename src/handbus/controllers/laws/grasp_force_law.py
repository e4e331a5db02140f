# First paper (Control of Grasp Forces for Robotic Hands Based on Human Capabilities), eq. 12: F = (f + k*df)/mu + Fi
"""The first paper's grasp-force law: the human's rule, fitted and then run on the robot.

F is the reference grasp force per finger (N) for the force servo; f the friction force the
finger feels (the share of the object's weight it carries, N); df the change of f over the
paper's sample period, 10 ms. The paper's A/D sampled every 10 ms and df was the difference
of consecutive samples; here df = f(t) - f(t - 10 ms) over a time window (interpolated
between samples when the loop period does not divide 10 ms), so k keeps its meaning at any
loop rate and the sensor noise in df is the paper's, not multiplied up (see `_window`).

f/mu is the minimum force that holds the weight (F0 in the paper's figures); Fi is a contact
margin; k*df/mu the extra force in proportion to how fast the felt weight grows, which is
what happens when the object starts to slip or is accelerated.

The paper does not bound F. A negative reference (a grasp cannot pull) is clamped to 0 N;
the paper's experiments never get there (f >= 0 and df stays small against Fi*mu).
"""

from __future__ import annotations

from . import _checks
from ._window import WindowedChange
from .slip_index import PAPER_SAMPLE_PERIOD

#: Contact force and gain of the human fit (first paper, section 3.2).
HUMAN_CONTACT_FORCE = 0.5
#: Contact force of the robot experiment (first paper, Figs. 8-9).
ROBOT_CONTACT_FORCE = 1.0
#: The slip gain k of eq. 12, the same for the human fit and the robot.
SLIP_GAIN = 8.0


class GraspForceLaw:
    """Eq. 12: F = (f + k*df)/mu + Fi, with df over ``df_window`` seconds."""

    def __init__(self, mu: float, contact_force: float = ROBOT_CONTACT_FORCE,
                 slip_gain: float = SLIP_GAIN, df_window: float = PAPER_SAMPLE_PERIOD):
        self.mu = _checks.positive("mu", mu)
        self.contact_force = _checks.non_negative("contact_force (Fi)", contact_force, "N")
        self.slip_gain = _checks.non_negative("slip_gain (k)", slip_gain)
        self._df = WindowedChange(df_window)
        self.last_df = 0.0

    @property
    def df_window(self) -> float:
        return self._df.window

    def reset(self, friction_force: float) -> None:
        """Start from the measured friction force: df = 0 until it changes (bumpless)."""
        self._df.reset(_checks.finite("friction_force", friction_force))
        self.last_df = 0.0

    def reference(self, friction_force: float, df: float) -> float:
        """Eq. 12 itself, for a given f and df (N): the stateless part of the law."""
        f = _checks.finite("friction_force", friction_force)
        df = _checks.finite("df", df)
        force = (f + self.slip_gain * df) / self.mu + self.contact_force
        return max(force, 0.0)

    def update(self, friction_force: float, dt: float) -> float:
        """The reference grasp force (N) for the newest friction-force sample."""
        f = _checks.finite("friction_force", friction_force)
        dt = _checks.period(dt)
        self.last_df = self._df.update(f, dt)
        return self.reference(f, self.last_df)
