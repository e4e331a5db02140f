"""The third paper's grasp with the three-finger hand, as one procedure the loop runs
(Secs. III-A and IV-C): approach, contact, hold, then the tactile-adaptive grasp force.

`HandGraspProcedure` wraps a `HandGraspController` (paper3_tactile_adaptive.py) and moves
it through the phases by counting the loop's periods, so it runs the same in lock-step (the
experiment, handbus.experiments.tactile_adaptive_rig) and free-running (hand-daemon's
``grasp controller=tactile_adaptive_hand``), with nothing waiting between periods:

1. ``approach`` (position mode on every component, eqs. 9-10): each pad moves on a
   minimum-jerk path from where it hangs to ``APPROACH_GAP`` outside the object, the pad
   vertical (`pregrasp_posture`; the object's size and place are what the paper's vision
   gives: here parameters, the object standing on the palm axis);
2. ``press``: still in position mode, each pad's command goes through the surface by its
   share of the initial force over the loop's stiffness, so the pads touch slowly and hold
   the free-standing object centred between them like springs;
3. ``force``: the grasp axis fades into force mode on F_cmd = share x the initial thumb
   force (eq. 8; the force-constrained mode with its command inside the object is the same,
   Sec. II-D), until every tactile array has felt its pad pressing for ``FORCE_SETTLE_S``
   (``failed`` after ``FORCE_TIMEOUT_S``: the controller keeps holding in force mode, the
   caller decides);
4. ``adapting``: t = 0 of the paper's plots; F_CNTy^cmd follows the tactile slip (eqs. 13-22).

`release` (hand-daemon's ``release``) ends it from any phase: every component back in
position mode (cross-faded), the fingertips on a minimum-jerk path over ``APPROACH_S`` from
where they are to where they hung at activation (``release``), then held there
(``released``).

The pre-grasp posture family (`synergy`) keeps the pad vertical with flexions summing to
zero, its face ``gap`` outside the object's surface, solved by bisection. With the
fingers' force shares, the pads' normal forces sum to (1 + 1/cos 35 deg) F_thumb.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from handbus.controllers.catalog.paper3_hand_layout import FingerLayout, contact_space
from handbus.controllers.catalog.paper3_tactile_adaptive import LAWS, HandGraspController, TactileGraspForce
from handbus.controllers.catalog.roles import FINGER_FT, FINGER_JOINT, FINGER_TACTILE, DeviceRoles
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor
from handbus.controllers.runtime import Controller

#: The object's shapes the approach knows (parameter ``object_shape``: their index).
SHAPES = ("cylinder", "cube")
#: Approach: pads stop this far (m) outside the object's surface ...
APPROACH_GAP = 0.002
#: ... after this long (s), then rest this long before pressing.
APPROACH_S = 1.0
APPROACH_REST_S = 0.2
#: The grasp axis' position command then goes through the surface over this time (s) ...
PRESS_S = 0.6
#: ... and holds there this long, before the grasp axis fades into force mode and settles
#: for FORCE_SETTLE_S (s): then t = 0 of the paper's run.
PRESS_SETTLE_S = 0.3
FORCE_SETTLE_S = 0.3
FORCE_TIMEOUT_S = 3.0
#: "Pressing": a pad's tactile force at least this share of its part of the initial force.
TOUCH_SHARE = 0.2
#: The paper's position-loop gains (Sec. II-F): K_PP = 50 /s, K_VP = 30 N s/m on x, y, z and
#: 30 N s/m x (50 mm)^2 on the tilt about the flexion axis (paper3_modes' rotational rule),
#: kept at the bus's 9 ms period as wall-push keeps them.
K_PP = 50.0
K_VP = (30.0, 30.0, 30.0, 0.075)
#: The pad axis along which the load slips when lifting: pad y runs up the finger.
SLIP_AXIS = "y"

#: Share of flexion 1's angle that flexion 2 takes in the pre-grasp synergy (flexion 3 takes
#: the rest back so the pad stays vertical). Flexion 2 must stay clear of 0: there the
#: proximal and middle phalanges are aligned and eqs. 5-7 lose the fingertip's motion along
#: them (0.19 grasp axis, 0.98 vertical). The force loop's F_ref then settles in that
#: near-null space: with -0.2 (flexion 2 at -0.04 rad, weakest lever 1.0 mm) the thumb
#: delivered 80 % of F_CNTy^cmd and its tilt loop hunted at ~1 Hz. At 2.0, flexion 2 sits at
#: 0.2 rad, the weakest lever is 4.9 mm, and the force follows its command. Wall-push starts
#: at 0.5 rad for the same reason.
FLEX2_SHARE = 2.0
#: `pregrasp_posture` refuses a posture whose weakest lever (ContactSpace.weakest_lever) is
#: below this (m).
MIN_LEVER_M = 0.004

APPROACH, PRESS, FORCE, ADAPTING, FAILED = "approach", "press", "force", "adapting", "failed"
RELEASE, RELEASED = "release", "released"


def synergy(theta: float) -> np.ndarray:
    """The pre-grasp posture family: abduction 0, pad vertical."""
    q2 = FLEX2_SHARE * theta
    return np.array([0.0, theta, q2, -(theta + q2)])


def radial_distance(layout: FingerLayout, q: np.ndarray) -> float:
    """Distance (m) of the pad face centre from the palm axis, along the finger's own
    azimuth (negative once past the axis)."""
    p, _ = layout.kinematics.forward(q)
    return float(p[0] * math.cos(layout.azimuth) + p[1] * math.sin(layout.azimuth))


def pregrasp_posture(layout: FingerLayout, radius: float) -> np.ndarray:
    """The synergy posture whose pad face is ``radius`` (m) from the palm axis."""
    lo, hi = 0.0, 0.8
    if not radial_distance(layout, synergy(hi)) < radius < radial_distance(layout, synergy(lo)):
        raise ValueError(f"{layout.finger}: a pad {1e3 * radius:.1f} mm from the palm axis is out of "
                         f"the fingers' reach ({1e3 * radial_distance(layout, synergy(hi)):.1f}.."
                         f"{1e3 * radial_distance(layout, synergy(lo)):.1f} mm)")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if radial_distance(layout, synergy(mid)) > radius:
            lo = mid
        else:
            hi = mid
    q = synergy(0.5 * (lo + hi))
    lever = contact_space(layout, np.ones(len(q))).weakest_lever(q)     # J_n does not enter it
    if lever < MIN_LEVER_M:
        raise ValueError(f"{layout.finger}: the pre-grasp posture for a pad {1e3 * radius:.1f} mm from the palm "
                         f"axis, flexion 2 at {q[2]:.3f} rad, is near-singular (weakest lever "
                         f"{1e3 * lever:.1f} mm < {1e3 * MIN_LEVER_M:g} mm): bend flexion 2 further "
                         f"(FLEX2_SHARE {FLEX2_SHARE:g})")
    return q


def pregrasp_radius(layout: FingerLayout, shape: str, radius: float) -> float:
    """Where a pad stops, from the palm axis along its own azimuth: ``APPROACH_GAP`` outside a
    cylinder of ``radius``, or outside the face of a cube of half edge ``radius`` at the
    finger's side (the flat face is |cos(azimuth)| from the axis along the azimuth)."""
    if shape not in SHAPES:
        raise ValueError(f"object shape must be one of {', '.join(SHAPES)}, got {shape!r}")
    if shape == "cylinder":
        return radius + APPROACH_GAP
    return (radius + APPROACH_GAP) / abs(math.cos(layout.azimuth))


def minimum_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class HandGraspProcedure(Controller):
    """The phases of the module docstring around ``hand`` (its reads, writes and name).

    ``layout``: the fingers' FingerLayout by name (paper3_hand_layout.hand_layout);
    ``object_radius``: m, the cylinder's radius or the cube's half edge, standing on the palm
    axis; ``period_s``: the loop's period, which the phases count in. ``phase`` says where it
    is; ``touched`` is True from ``adapting`` on (what hand-daemon's grasp waits for)."""

    def __init__(self, hand: HandGraspController, layout: Mapping[str, FingerLayout], *, object_radius: float,
                 object_shape: str, period_s: float):
        self.hand = hand
        self.name = hand.name
        self.reads, self.writes = hand.reads, hand.writes
        self.initial_force = hand.grasp.initial_force
        self.period_s = float(period_s)
        # the posture first: an object out of the fingers' reach is refused before anything moves
        self.goal_postures = [pregrasp_posture(layout[f.name], pregrasp_radius(layout[f.name], object_shape,
                                                                               object_radius))
                              for f in hand.fingers]
        self.goal: list[np.ndarray] = []
        thumb = layout[hand.fingers[0].name]
        # The press depth: the pad's share of the initial force over the position loop's
        # stiffness, K_PP K_VP in series with the pad layer.
        self.press_stiffness = 1.0 / (1.0 / (hand.k_pp * hand.k_vp[1]) + 1.0 / thumb.pad_stiffness)
        self._ticks = {APPROACH: (round(APPROACH_S / period_s), round(APPROACH_REST_S / period_s)),
                       PRESS: (round(PRESS_S / period_s), round(PRESS_SETTLE_S / period_s))}
        self.phase = APPROACH
        self.felt = [0.0] * len(hand.fingers)        # N per pad, from its latest tactile image
        self._start: Sequence[np.ndarray] = []
        self._release_from: Sequence[np.ndarray] = []
        self._k = 0
        self._settled = 0

    @property
    def touched(self) -> bool:
        return self.phase == ADAPTING

    @property
    def released(self) -> bool:
        return self.phase == RELEASED

    def release(self) -> float:
        """Let go (see the module docstring); the time (s) the fingertips take to open."""
        self._release_from = [p.copy() for p in self.hand.measured]
        self.hand.hold_position()
        self.phase, self._k = RELEASE, 0
        return self._ticks[APPROACH][0] * self.period_s

    def on_activate(self, measured, handover) -> None:
        self.hand.on_activate(measured, handover)
        self._start = [p.copy() for p in self.hand.position_targets]
        # after the activation: eq. 7's rotation is taken from the orientation it resets to
        self.goal = [f.space.position(q) for f, q in zip(self.hand.fingers, self.goal_postures)]
        self.phase, self._k, self._settled = APPROACH, 0, 0

    def update(self, inputs, dt):
        if self.phase == APPROACH:
            self._approach()
        elif self.phase == PRESS:
            self._press()
        elif self.phase == FORCE and self._k > 0:
            self._feel(inputs)          # the images the last period's force brought
        elif self.phase == RELEASE:
            self._open()
        out = self.hand.update(inputs, dt)
        self._k += 1
        if self.phase in (APPROACH, PRESS) and self._k >= sum(self._ticks[self.phase]):
            self._next()
        elif self.phase == RELEASE and self._k >= self._ticks[APPROACH][0]:
            self.phase = RELEASED
        return out

    def check_stability(self, period_s: float) -> str | None:
        return self.hand.check_stability(period_s)

    # -- the phases ---------------------------------------------------------------------------
    def _approach(self) -> None:
        s = minimum_jerk((self._k + 1) / self._ticks[APPROACH][0])
        self.hand.position_targets = [a + (b - a) * s for a, b in zip(self._start, self.goal)]

    def _press(self) -> None:
        s = minimum_jerk((self._k + 1) / self._ticks[PRESS][0])
        for i, (g, f) in enumerate(zip(self.goal, self.hand.fingers)):
            surface = g[1] + APPROACH_GAP
            target = g.copy()
            target[1] = g[1] + s * (surface + f.share * self.initial_force / self.press_stiffness - g[1])
            self.hand.position_targets[i] = target

    def _open(self) -> None:
        s = minimum_jerk((self._k + 1) / self._ticks[APPROACH][0])
        self.hand.position_targets = [a + (b - a) * s for a, b in zip(self._release_from, self._start)]

    def _next(self) -> None:
        self._k = 0
        if self.phase == APPROACH:
            self.phase = PRESS
        else:
            self.phase = FORCE
            self.hand.hold_force()

    def _feel(self, inputs) -> None:
        """Every pad pressing with TOUCH_SHARE of its share for FORCE_SETTLE_S: adapt from this
        period on (the images lag the contact by up to a frame period and 15 segments)."""
        for i, f in enumerate(self.hand.fingers):
            pressure = inputs[f.tactile]["pressure"]
            area = self.hand.grasp.extractors[i].taxel_area
            self.felt[i] = 0.0 if pressure is None else float(np.sum(pressure)) * area
        pressing = all(felt >= TOUCH_SHARE * f.share * self.initial_force
                       for felt, f in zip(self.felt, self.hand.fingers))
        self._settled = self._settled + 1 if pressing else 0
        if self._settled * self.period_s >= FORCE_SETTLE_S:
            self.hand.start_adapting()
            self.phase = ADAPTING
        elif self._k >= round(FORCE_TIMEOUT_S / self.period_s):
            self.phase = FAILED

    def failure(self) -> str:
        return (f"the tactile arrays did not all feel the initial grasp force within {FORCE_TIMEOUT_S:g} s "
                f"(felt {', '.join(f'{f:.2f}' for f in self.felt)} N)")


def _whole(params: dict, name: str) -> int:
    value = params[name]
    if value != int(value):
        raise ValueError(f"{name} must be a whole number, got {value:g}")
    return int(value)


def _build(roles: DeviceRoles, params: dict, period_s: float) -> HandGraspProcedure:
    for name in ("law", "object_shape", "cop_average_frames", "slip_average_frames"):
        _whole(params, name)
    wirings = roles.properties["finger_wirings"]
    taxels = roles.properties["taxel_layout"]
    extractors = [SlipExtractor(taxels.row_col, taxels.xy, taxels.shape, taxel_area=taxels.area,
                                cop_average_frames=int(params["cop_average_frames"]),
                                slip_average_frames=int(params["slip_average_frames"]),
                                length_unit=1e-3 * params["cop_unit"]) for _ in wirings]
    grasp = TactileGraspForce(LAWS[int(params["law"])], extractors, initial_force=params["initial_force"],
                              maximum_force=params["maximum_force"], slip_axis=SLIP_AXIS)
    hand = HandGraspController(wirings, grasp, g_dis=params["g_dis"], k_pp=K_PP, k_vp=K_VP,
                               name="tactile_adaptive_hand")
    return HandGraspProcedure(hand, roles.properties["hand_layout"], object_radius=params["object_radius"],
                              object_shape=SHAPES[int(params["object_shape"])], period_s=period_s)


ENTRY = Entry(
    name="tactile_adaptive_hand",
    paper="third paper, eqs. 1-12 per finger and eqs. 13-22 (Figs. 12-14), the grasp of Secs. III-A and IV-C",
    summary="three fingers in torque mode approach the object, touch it and press with the force the tactile "
            "slip adapts (eqs. 14-20); the tangential components hold their line",
    params=(ParamSpec("law", 0.0, "", "grasp-force law: 0 adaptive (eqs. 14-20), 1 eqs. 21-22, 2 constant", 0.0, 2.0),
            ParamSpec("initial_force", 0.3, "N", "thumb grasp force the law starts from (paper: 0.3 N)", 0.05, 4.0),
            ParamSpec("maximum_force", 4.0, "N", "most the law asks for (Table I)", 0.5, 10.0),
            ParamSpec("g_dis", 140.0, "rad/s", "disturbance observer cut-off (eqs. 1-4)", 10.0, 2000.0),
            ParamSpec("cop_average_frames", 3.0, "images", "moving average of the centre of pressure before eq. 13",
                      1.0, 32.0),
            ParamSpec("slip_average_frames", 8.0, "images", "moving average of e_S that eq. 20 compares with h_p",
                      1.0, 32.0),
            ParamSpec("cop_unit", 3.0, "mm", "length unit of eq. 13 and Table II's thresholds (the taxel pitch)",
                      0.1, 10.0),
            ParamSpec("object_radius", 0.025, "m", "the object's radius (a cube: half its edge), standing on the "
                      "palm axis (the paper's vision gives it; the emulated cylinder is 25 mm)", 0.005, 0.06),
            ParamSpec("object_shape", 0.0, "", "0: a cylinder, 1: a cube with a face toward the thumb", 0.0, 1.0)),
    roles=(RoleUse(FINGER_JOINT, 12, ("position", "velocity"), "torque"), RoleUse(FINGER_FT, 3, ("wrench",)),
           RoleUse(FINGER_TACTILE, 3, ("pressure", "tactile_timestamp"))),
    factory=_build,
    needs=("finger_wirings", "hand_layout", "taxel_layout"),
)
