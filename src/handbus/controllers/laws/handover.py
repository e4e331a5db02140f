# Second paper (A Study of Human Grasping Ability and its Application to a Robot Hand), eq. 9: N = F/mu -/+ alpha
"""Hand-over of an object between the robot and a person (second paper, section 5).

Eq. 9 sets each finger's grasp force N from the friction force F the finger feels (its
share of the object's weight): N = F/mu + alpha to hold or receive (alpha above the minimum
F/mu that holds the weight), N = F/mu - alpha for the giver, whose grip then falls just short
of the weight it carries so it lets the load slide over to the receiver: the giver releases
first and the receiver, feeling more weight, grasps harder. As the giver's felt weight falls
to mu*alpha its N reaches 0 and it has let go. The paper's values: alpha = 0.5 N, mu = 0.4.

The giver has to know when the receiver holds the object. People feel it as vibration or
as the weight changing; the paper's robot read the receiver's grasp sensor for simplicity.
Here the robot uses what it can measure itself, the change in the felt weight
(`WeightChangeDetector`): F low-pass filtered (first order, time constant 20 ms, enough to
average the F/T counts, 0.0061 N each, over ten samples at 500 Hz while a 0.2 kg object's
hand-over takes a few hundred ms), compared with the weight felt when the detector was reset;
a change of more than 0.1 N (5 % of a 0.2 kg object's weight, 16 F/T counts) either way
means the receiver touches it. The detection latches until the next reset. These three
numbers are ours: the paper gives none.

Assumed where the paper is silent: the giver holds with +alpha until contact is detected;
once its release has brought N to 0 it stays released (latched) so a later bump in the felt
weight cannot make it grasp again; N is never negative.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import NamedTuple

from . import _checks

#: The second paper's hand-over margin (N) and fingertip friction coefficient.
PAPER_ALPHA = 0.5
PAPER_MU = 0.4
#: Receiver-contact detector defaults (ours, see the module docstring).
CONTACT_THRESHOLD = 0.1
CONTACT_FILTER_TIME_CONSTANT = 0.020


class Role(str, Enum):
    GIVER = "giver"
    RECEIVER = "receiver"


class HandoverPhase(str, Enum):
    HOLDING = "holding"        # giver, before the receiver's contact: F/mu + alpha
    RELEASING = "releasing"    # giver, after it: F/mu - alpha
    RELEASED = "released"      # giver, N has reached 0: let go
    RECEIVING = "receiving"    # receiver: F/mu + alpha throughout


def handover_grasp_force(friction_force: float, mu: float, alpha: float, role: Role | str) -> float:
    """Eq. 9 alone: N = F/mu - alpha for the giver, F/mu + alpha for the receiver, >= 0 N."""
    f = _checks.finite("friction_force", friction_force)
    mu = _checks.positive("mu", mu)
    alpha = _checks.non_negative("alpha", alpha, "N")
    sign = -1.0 if Role(role) is Role.GIVER else 1.0
    return max(f / mu + sign * alpha, 0.0)


class WeightChangeDetector:
    """Latches True once the low-passed felt weight has moved more than ``threshold`` N
    from its value at reset. The filter is a first-order lag discretised exactly for a
    sample held over dt: y += (1 - exp(-dt/T)) (x - y)."""

    def __init__(self, threshold: float = CONTACT_THRESHOLD,
                 time_constant: float = CONTACT_FILTER_TIME_CONSTANT):
        self.threshold = _checks.positive("threshold", threshold, "N")
        self.time_constant = _checks.positive("time_constant", time_constant, "s")
        self.baseline = 0.0
        self.filtered = 0.0
        self.detected = False

    def reset(self, felt_weight: float) -> None:
        self.baseline = self.filtered = _checks.finite("felt_weight", felt_weight)
        self.detected = False

    def update(self, felt_weight: float, dt: float) -> bool:
        x = _checks.finite("felt_weight", felt_weight)
        dt = _checks.period(dt)
        self.filtered += (1.0 - math.exp(-dt / self.time_constant)) * (x - self.filtered)
        if abs(self.filtered - self.baseline) > self.threshold:
            self.detected = True
        return self.detected


class HandoverCommand(NamedTuple):
    grasp_force: float        # N, the reference for this finger's force servo
    phase: HandoverPhase
    receiver_contact: bool    # the giver has felt the receiver (always False for a receiver)


class HandoverLaw:
    """One finger's grasp force through a hand-over, as giver or receiver."""

    def __init__(self, role: Role | str, mu: float = PAPER_MU, alpha: float = PAPER_ALPHA,
                 detector: WeightChangeDetector | None = None):
        try:
            self.role = Role(role)
        except ValueError:
            raise ValueError(f"role must be 'giver' or 'receiver', got {role!r}") from None
        self.mu = _checks.positive("mu", mu)
        self.alpha = _checks.non_negative("alpha", alpha, "N")
        self.detector = detector if detector is not None else WeightChangeDetector()
        self.phase = HandoverPhase.HOLDING if self.role is Role.GIVER else HandoverPhase.RECEIVING

    def reset(self, friction_force: float) -> None:
        """Start from the friction force felt now: it is the weight the detector compares with."""
        self.detector.reset(friction_force)
        self.phase = HandoverPhase.HOLDING if self.role is Role.GIVER else HandoverPhase.RECEIVING

    def update(self, friction_force: float, dt: float) -> HandoverCommand:
        f = _checks.finite("friction_force", friction_force)
        dt = _checks.period(dt)
        if self.role is Role.RECEIVER:
            return HandoverCommand(handover_grasp_force(f, self.mu, self.alpha, Role.RECEIVER),
                                   self.phase, False)
        contact = self.detector.update(f, dt)
        if self.phase is HandoverPhase.HOLDING and contact:
            self.phase = HandoverPhase.RELEASING
        if self.phase is HandoverPhase.HOLDING:
            force = handover_grasp_force(f, self.mu, self.alpha, Role.RECEIVER)
        elif self.phase is HandoverPhase.RELEASING:
            force = handover_grasp_force(f, self.mu, self.alpha, Role.GIVER)
            if force <= 0.0:
                self.phase = HandoverPhase.RELEASED
        else:
            force = 0.0
        return HandoverCommand(force, self.phase, contact)
