"""One finger of the third paper's hand pressing with its force/position modes (Sec. II, Figs.
9-10): the wall-push experiment's finger as one procedure the loop runs, so hand-daemon can
run it (``press``) on any rig with the hand (entry ``finger_press``).

`FingerPress` counts the loop's periods through its phases:

1. ``posture``: a joint-space move to the start posture (paper3_force_position.START_POSTURE,
   the pad facing the palm axis), then a short hold (`JointPosture`);
2. ``press``: the contact planning frame taken at the posture reached (CNT x along the pad
   normal), `FingerForcePosition` takes over bumplessly and the normal goes into the
   force-constrained position mode (eqs. 8-12, cross-faded): its position command advances
   ``travel`` along the normal on a minimum-jerk path over ``press_s``, and whatever it meets
   is pressed with at most F_max;
3. ``pressing`` once the normal force has stayed at ``PRESSING_SHARE`` of F_max or more for
   ``PRESSING_S`` (``failed`` if the travel ends without that: nothing within reach);
4. `release`: the normal back to position mode and its command back to where the press
   started (``releasing``, then ``released``).
"""

from __future__ import annotations

import numpy as np

from handbus.controllers.catalog.paper3_force_position import (GAIN_PARAMS, NORMAL, POSTURE_MOVE_S, START_POSTURE,
                                                             FingerForcePosition, FingerSetup, Gains, JointPosture,
                                                             check_loop)
from handbus.controllers.catalog.paper3_hand_grasp import minimum_jerk
from handbus.controllers.catalog.paper3_hand_layout import FINGERS
from handbus.controllers.catalog.roles import FINGER_FT, FINGER_JOINT, DeviceRoles
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.paper3_modes import Mode
from handbus.controllers.runtime import Controller

#: The posture is held this long (s) before the press starts (the joints settle).
POSTURE_HOLD_S = 0.3
#: Pressing: the normal force at this share of F_max or more for PRESSING_S (s).
PRESSING_SHARE = 0.8
PRESSING_S = 0.2

POSTURE, PRESS, PRESSING, FAILED, RELEASE, RELEASED = ("posture", "press", "pressing", "failed", "releasing",
                                                       "released")


class FingerPress(Controller):
    """The phases of the module docstring for the finger of ``setup`` (its F/T board ``ft``)."""

    def __init__(self, setup: FingerSetup, gains: Gains, *, ft: str, f_max: float, travel: float, press_s: float,
                 period_s: float):
        self.name = "finger_press"
        self.setup, self.gains, self.ft = setup, gains, ft
        self.f_max, self.travel = float(f_max), float(travel)
        self.period_s = float(period_s)
        self.posture = JointPosture(setup, START_POSTURE, g_dis=gains.g_dis)
        self.reads = {**self.posture.reads, ft: "wrench"}
        self.writes = dict(self.posture.writes)
        self._ticks = {POSTURE: round((POSTURE_MOVE_S + POSTURE_HOLD_S) / period_s),
                       PRESS: max(1, round(press_s / period_s))}
        self.modes: FingerForcePosition | None = None
        self.phase, self._k, self._pressing = POSTURE, 0, 0
        self.force = 0.0                       # N along the pad normal, the last period's
        self._release_from = 0.0

    # touched / released / release: the face HandGraspProcedure (paper3_hand_grasp.py) shows
    # hand-daemon too, which waits on them the same way for either.
    @property
    def touched(self) -> bool:
        return self.phase == PRESSING

    @property
    def released(self) -> bool:
        return self.phase == RELEASED

    def on_activate(self, measured, handover) -> None:
        self.posture.on_activate(measured, handover)
        self.modes, self.phase, self._k, self._pressing = None, POSTURE, 0, 0

    def update(self, inputs, dt):
        if self.phase == POSTURE:
            out = self.posture.update(inputs, dt)
            self._k += 1
            if self._k >= self._ticks[POSTURE]:
                self._take_over(inputs, out)
            return out
        ctl = self.modes
        ctl.position_cmd = ctl.hold.copy()
        ctl.position_cmd[NORMAL] += self._normal_command()
        ctl.force_cmd = np.array([self.f_max, 0.0, 0.0, 0.0])
        out = ctl.update(inputs, dt)
        self._k += 1
        self.force = float(ctl.force[NORMAL])
        if self.phase == PRESS:
            self._pressing = self._pressing + 1 if self.force >= PRESSING_SHARE * self.f_max else 0
            if self._pressing * self.period_s >= PRESSING_S:
                self.phase = PRESSING
            elif self._k >= self._ticks[PRESS] + round(PRESSING_S / self.period_s) + 1:
                self.phase = FAILED
        elif self.phase == RELEASE and self._k >= self._ticks[PRESS]:
            self.phase = RELEASED
        return out

    def _normal_command(self) -> float:
        """How far (m) the normal's command is ahead of where the press started."""
        s = minimum_jerk(self._k / self._ticks[PRESS])
        if self.phase == RELEASE:
            return self._release_from * (1.0 - s)
        if self.phase in (RELEASED,):
            return 0.0
        return self.travel * s if self.phase == PRESS else self.travel

    def _take_over(self, inputs, handed_over) -> None:
        q, _ = self.posture._joint_state(inputs)
        self.modes = FingerForcePosition(self.setup, self.gains, force_limit=self.f_max, q=q,
                                         base_R_cnt=self.setup.contact_frame(q),
                                         base_p_cnt=self.setup.kinematics().forward(q)[0], modes=Mode.POSITION,
                                         ft=self.ft)
        self.modes.on_activate(inputs, handed_over)
        self.modes.set_modes([Mode.FORCE_CONSTRAINED_POSITION, Mode.POSITION, Mode.POSITION, Mode.POSITION])
        self.phase, self._k = PRESS, 0

    def release(self) -> float:
        """Let go (see the module docstring); the time (s) it takes."""
        if self.modes is None:                 # still in the posture: nothing pressed yet
            self.phase = RELEASED
            return 0.0
        self._release_from = self._normal_command()
        self.modes.set_modes([Mode.POSITION] * 4)
        self.phase, self._k = RELEASE, 0
        return self._ticks[PRESS] * self.period_s

    def failure(self) -> str:
        return (f"the fingertip met nothing within {1e3 * self.travel:g} mm along its pad normal "
                f"(normal force {self.force:.2f} N, wanted {PRESSING_SHARE:g} x F_max = "
                f"{PRESSING_SHARE * self.f_max:.2f} N)")

    def check_stability(self, period_s: float) -> str | None:
        check_loop(self.setup, self.gains, period_s)
        return None


def _whole_finger(value: float) -> str:
    if value != int(value):
        raise ValueError(f"finger must be 0 (thumb), 1 (index) or 2 (middle), got {value:g}")
    return FINGERS[int(value)]


def _build(roles: DeviceRoles, params: dict, period_s: float) -> FingerPress:
    finger = _whole_finger(params["finger"])
    setups = roles.properties["finger_setups"]
    if finger not in setups:
        raise ValueError(f"the rig's hand has no finger '{finger}' (fingers: {', '.join(setups)})")
    return FingerPress(setups[finger], Gains.of(params), ft=f"ft_{finger}", f_max=params["f_max"],
                       travel=params["travel"], press_s=params["press_s"], period_s=period_s)


ENTRY = Entry(
    name="finger_press",
    paper="third paper, eqs. 1-12 (Fig. 1; Figs. 9-10): one finger's force-constrained position mode",
    summary="one finger to its start posture, then along its pad normal in the force-constrained position mode: "
            "whatever it meets is pressed with at most F_max (the wall-push experiment's finger)",
    params=(ParamSpec("finger", 0.0, "", "which finger: 0 thumb, 1 index, 2 middle", 0.0, 2.0),
            ParamSpec("f_max", 0.5, "N", "the force limit F_max on the pad normal", 0.1, 4.0),
            ParamSpec("travel", 0.012, "m", "how far the position command goes along the pad normal", 0.001, 0.03),
            ParamSpec("press_s", 3.0, "s", "how long the command takes for that travel (slow, as the paper's "
                      "approach: the impact stays near F_max)", 0.1, 10.0),
            *GAIN_PARAMS),
    roles=(RoleUse(FINGER_JOINT, 0, ("position", "velocity"), "torque"), RoleUse(FINGER_FT, 0, ("wrench",))),
    factory=_build,
    kind="press",
    needs=("finger_setups",),
)
