"""The fifth paper's FLC2 fuzzy grasp on a velocity-mode two-finger gripper: the applied
grasp force and the slip rate in, a motor voltage out (handbus.controllers.laws.fuzzy.FLC2,
the paper's Table II rules, its Fig. 4 surface), the voltage scaled to the amp's velocity
command.

Mapping onto a gripper with F/T fingertips:
- applied force: the mean Fz of the fingertip boards (N);
- slip rate: max(0, d(sum of the boards' Fx)/dt) / (2 k_t) over the last SLIP_WINDOW samples
  (m/s), k_t the pads' shear stiffness (`FrictionSlipRate`): while an object slides the
  friction it passes to the pads rises by k_t per metre of shear on each;
- effort: ``speed_per_volt`` rad/s of motor speed per volt of FLC2's output.
"""

from __future__ import annotations

import math
from collections import deque

from handbus.controllers.catalog.roles import FINGER_FT, GRIPPER, DeviceRoles, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.fuzzy import FLC2
from handbus.controllers.runtime import Controller

#: The pads' shear stiffness k_t of the reference rig (N/m per pad), when no emulator model
#: gives it (docs/rig_model.md: 20 kN/m).
PAD_SHEAR_STIFFNESS = 2.0e4
#: df/dt over this many samples (10 ms at 2 ms). One F/T count is 0.0061 N, so a 1-count
#: step reads 0.6 N/s = 0.015 mm/s: far under FLC2's first slip set.
SLIP_WINDOW = 5


class FrictionSlipRate:
    """v = max(0, df/dt) / k, df/dt over the last ``window`` samples (m/s)."""

    def __init__(self, shear_stiffness: float, period_s: float, window: int = SLIP_WINDOW):
        if shear_stiffness <= 0:
            raise ValueError(f"shear_stiffness must be > 0 N/m, got {shear_stiffness!r}")
        self.stiffness = float(shear_stiffness)
        self.period_s = float(period_s)
        self._history: deque[float] = deque(maxlen=window + 1)

    def reset(self, friction: float) -> None:
        self._history.clear()
        self._history.append(float(friction))

    def update(self, friction: float) -> float:
        self._history.append(float(friction))
        if len(self._history) < 2:
            return 0.0
        rate = (self._history[-1] - self._history[0]) / ((len(self._history) - 1) * self.period_s)
        return max(0.0, rate) / self.stiffness


class FuzzySlipGrasp(Controller):
    """Fifth paper, FLC2 (Table II): grasp force and F/T slip rate in, motor speed out."""

    def __init__(self, flc: FLC2, slip: FrictionSlipRate, speed_per_volt: float, hand: TwoFingerGripper):
        self.hand = hand
        self.flc = flc
        self.slip = slip
        self.speed_per_volt = float(speed_per_volt)
        self.reads = hand.ft_reads()
        self.writes = {hand.gripper: "velocity"}
        self.force = math.nan          # N, mean Fz
        self.friction = math.nan       # N, sum of Fx
        self.slip_rate = math.nan      # m/s
        self.voltage = math.nan        # V, FLC2's output
        self.command = math.nan        # rad/s

    def _read(self, inputs) -> tuple[float, float]:
        f, F = self.hand.per_finger(inputs)
        return F, f * len(self.hand.ft)

    def on_activate(self, measured, handover) -> None:
        # The derivative starts from the friction measured now, not from zero.
        self.slip.reset(self._read(measured)[1])

    def update(self, inputs, dt: float):
        self.force, self.friction = self._read(inputs)
        self.slip_rate = self.slip.update(self.friction)
        self.voltage = self.flc.update(self.force, self.slip_rate, dt)
        self.command = self.speed_per_volt * self.voltage
        return {self.hand.gripper: self.command}


def _build(roles: DeviceRoles, params: dict, period_s: float) -> FuzzySlipGrasp:
    hand = TwoFingerGripper.of(roles)
    flc = FLC2(force_range=params["force_range"], slip_rate_range=params["slip_rate_range"])
    slip = FrictionSlipRate(len(hand.ft) * params["pad_shear_stiffness"], period_s)
    ctl = FuzzySlipGrasp(flc, slip, params["speed_per_volt"], hand)
    ctl.name = "fuzzy_slip"
    return ctl


ENTRY = Entry(
    name="fuzzy_slip",
    paper="fifth paper, FLC2 (Table II, Fig. 4)",
    summary="FLC2: applied force and F/T slip rate -> motor voltage -> velocity command; closes to half the force "
            "universe at no slip, harder while the object slips",
    params=(ParamSpec("force_range", 8.0, "N", "FLC2 applied-force universe (sets at 0, 1/4, 1/2, 3/4 of it; "
                      "holds at 1/2)", 0.5, 40.0),
            ParamSpec("slip_rate_range", 0.010, "m/s", "FLC2 slip-rate universe (the 'large' set's peak)", 1e-4, 1.0),
            ParamSpec("speed_per_volt", 0.05, "rad/s/V", "velocity command per volt of FLC2 output", 1e-3, 2.0),
            ParamSpec("pad_shear_stiffness", PAD_SHEAR_STIFFNESS, "N/m", "k_t of each pad: friction per metre of "
                      "slip (a property of the pads)", 1e2, 1e7)),
    roles=(RoleUse(GRIPPER, 1, (), "velocity"), RoleUse(FINGER_FT, 2, ("wrench",))),
    factory=_build,
)
