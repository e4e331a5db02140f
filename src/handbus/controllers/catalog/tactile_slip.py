"""The tactile slip contender: the third paper's eqs. 13-20 on a two-finger gripper. Both
pads' images go through the slip extractor (handbus.controllers.laws.paper3_slip_extractor,
eqs. 13-17) into the slip-adaptive grasp force (paper3_adaptive_grasp, eqs. 18-20, Table II on
two opposed fingers), tracked by the first paper's Fig. 7 PI force servo at setpoint weight 1 plus the
reference's rate fed forward (the law's reference is a ramp: see ``tracking_servo``).

The taxel layout is the tactile arrays' (the device layer knows it): the binder of the rig
gives it as ``DeviceRoles.properties["taxel_layout"]`` (a `TaxelLayout`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handbus.controllers.catalog.force_servo import SERVO_LIMIT_RAD_S, SERVO_PARAMS
from handbus.controllers.catalog.roles import FINGER_FT, FINGER_TACTILE, GRIPPER, DeviceRoles, RoleError, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, ParamSpec, RoleUse
from handbus.controllers.laws.force_servo import REFERENCE_RIG_PLANT, ForceServoPI, ForceServoPlant, critically_damped_gains
from handbus.controllers.laws.paper3_adaptive_grasp import TABLE_II, GraspForceParameters, SlipAdaptiveGraspForce
from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor
from handbus.controllers.laws.stability import check_force_servo
from handbus.controllers.runtime import Controller

#: Table II on two opposed fingers: the paper's per-finger mass and position gains for two.
TWO_FINGER_TABLE_II = GraspForceParameters(
    m=(1.875, 1.875), h_px=(0.055, 0.055), h_py=(0.055, 0.055),
    **{name: getattr(TABLE_II, name) for name in ("t_c", "c_sc", "g_s", "o_s", "h_slip", "c_sn", "g_sn", "o_sn",
                                                  "a_sn", "g_px", "g_py", "alpha", "c_o")})
#: The paper's initial grasp force (Fig. 13 starts there) and Table I's fingertip force.
TACTILE_INITIAL_N = 0.3
TACTILE_MAXIMUM_N = 4.0


def tracking_servo(params: dict, period_s: float, plant: ForceServoPlant = REFERENCE_RIG_PLANT) -> ForceServoPI:
    """Fig. 7's PI (critically damped gains at ``period_s``, as eq12-pi, unless kp/ki are
    given) with setpoint weight 1. The tactile law's reference is a ramp (eq. 14 adds an
    increment every step), tracked with the ramp's feedforward (TactileSlipGrasp.update). The
    weight 1/3 that keeps eq12-pi's steps from overshooting leaves F/F_r = p^2/(s+p)^2, a lag
    of 2/p = 78 ms behind a ramp at 2 ms: measured on the reference rig, the fingers reached
    the objects' minimum force 70 ms after the law asked for it, and 4 of 8 objects (seed 1)
    rode the table down its 30 mm first (docs/rig_model.md)."""
    gains = critically_damped_gains(plant, period_s, round(params.get("delay_periods") or 1))
    kp = gains.kp if params.get("kp") is None else params["kp"]
    ki = gains.ki if params.get("ki") is None else params["ki"]
    return ForceServoPI(kp, ki, 1.0, output_limit=SERVO_LIMIT_RAD_S)


@dataclass(frozen=True)
class TaxelLayout:
    """A tactile array's taxels: (row, col) and (x, y) m of each, the grid shape, one taxel's area (m^2)."""

    row_col: np.ndarray
    xy: np.ndarray
    shape: tuple[int, int]
    area: float


class TactileSlipGrasp(Controller):
    """Third paper, eqs. 13-20 on a two-finger gripper: both pads' images through the slip
    extractor into the slip-adaptive grasp force, tracked by the Fig. 7 PI servo plus the
    reference's rate over the plant's gain (``plant``: w_ff = dF_r/dt / G, the shaft speed
    that turns the force at that rate on Fig. 7's integrating plant). The paper tracks F_ref
    with its DOB force mode (Fig. 1); this is that tracking on a velocity-mode amp."""

    def __init__(self, servo, hand: TwoFingerGripper, layout: TaxelLayout,
                 params: GraspForceParameters = TWO_FINGER_TABLE_II, *,
                 initial_force: float = TACTILE_INITIAL_N, maximum_force: float = TACTILE_MAXIMUM_N,
                 plant: ForceServoPlant = REFERENCE_RIG_PLANT):
        if len(hand.tactile) != 2:
            raise RoleError(f"the tactile contender needs a tactile array on each of the two fingertips, got "
                            f"{list(hand.tactile)}")
        self.name = "tactile slip-adaptive"
        self.hand, self.layout, self.plant = hand, layout, plant
        self.pads = hand.tactile
        self.reads = {**hand.ft_reads(), **{pad: ("pressure", "tactile_timestamp") for pad in self.pads}}
        self.writes = {hand.gripper: "velocity"}
        self.servo = servo
        self.law = SlipAdaptiveGraspForce(params, minimum_force=initial_force, maximum_force=maximum_force)
        self.extractors = [SlipExtractor(layout.row_col, layout.xy, layout.shape, taxel_area=layout.area)
                           for _ in self.pads]
        self.initial_force = initial_force
        self._stamps: list[float | None] = [None] * len(self.pads)
        self.normal_force = np.zeros(len(self.pads))
        # the law's axes: x = pad y (gravity), y = pad x
        self.e_sx, self.e_sy, self.e_bar_sx, self.e_bar_sy = (np.zeros(len(self.pads)) for _ in range(4))
        self.reference = initial_force
        self.command = 0.0

    def _grasp_force(self, inputs) -> float:
        return self.hand.per_finger(inputs)[1]

    def on_activate(self, measured, handover) -> None:
        self.law.reset(self.initial_force)
        self.reference = self.initial_force
        for i, pad in enumerate(self.pads):
            pressure, stamp = measured[pad]["pressure"], measured[pad]["tactile_timestamp"]
            self.extractors[i].reset(pressure)      # the present contact reads no slip
            self._stamps[i] = stamp
            if pressure is not None:
                self.normal_force[i] = float(np.sum(pressure) * self.layout.area)
        self.command = float(handover.get(self.hand.gripper, 0.0))
        self.servo.reset(self._grasp_force(measured), self.command)

    def _new_images(self, inputs) -> None:
        for i, pad in enumerate(self.pads):
            pressure, stamp = inputs[pad]["pressure"], inputs[pad]["tactile_timestamp"]
            if pressure is None or stamp is None or stamp == self._stamps[i]:
                continue        # between images (38.8 Hz) the last slip values stand
            self._stamps[i] = stamp
            r = self.extractors[i].update(pressure)
            self.normal_force[i] = r.normal_force
            self.e_sx[i], self.e_sy[i], self.e_bar_sx[i], self.e_bar_sy[i] = r.e_sy, r.e_sx, r.e_bar_sy, r.e_bar_sx

    def update(self, inputs, dt):
        self._new_images(inputs)
        previous = self.reference
        self.reference = self.law.update(self.normal_force, self.e_sx, self.e_sy, self.e_bar_sx, self.e_bar_sy, dt)
        feedforward = (self.reference - previous) / dt / self.plant.loop_gain
        limit = self.servo.output_limit
        command = self.servo.update(self.reference, self._grasp_force(inputs), dt) + feedforward
        self.command = float(min(limit, max(-limit, command)))
        return {self.hand.gripper: self.command}

    def check_stability(self, period_s: float) -> None:
        check_force_servo(self.servo.kp, self.servo.ki, period_s, self.plant)


def _build(roles: DeviceRoles, params: dict, period_s: float) -> TactileSlipGrasp:
    layout = roles.properties["taxel_layout"]
    plant = roles.properties["force_servo_plant"]       # the rig file's [gripper] (rig_binding)
    ctl = TactileSlipGrasp(tracking_servo(params, period_s, plant), TwoFingerGripper.of(roles, tactile=True), layout,
                           initial_force=params["initial_force"], maximum_force=params["maximum_force"], plant=plant)
    ctl.name = "tactile_slip"
    return ctl


ENTRY = Entry(
    name="tactile_slip",
    paper="third paper, eqs. 13-20 (Table II) over the first paper's Fig. 7 PI",
    summary="tactile slip extractor -> slip-adaptive grasp force -> PI force servo, on both fingertip pads",
    params=(ParamSpec("initial_force", TACTILE_INITIAL_N, "N", "grasp force the law starts from (paper: 0.3 N)",
                      0.05, 5.0),
            ParamSpec("maximum_force", TACTILE_MAXIMUM_N, "N", "most the law asks for (Table I: 4 N)", 0.5, 10.0),
            *SERVO_PARAMS),
    roles=(RoleUse(GRIPPER, 1, (), "velocity"), RoleUse(FINGER_FT, 2, ("wrench",)),
           RoleUse(FINGER_TACTILE, 2, ("pressure", "tactile_timestamp"))),
    factory=_build,
    needs=("taxel_layout", "force_servo_plant"),
)
