"""Third paper, eqs. 8-12: the three modes, their cross-faded switching, and the force loop
(with eqs. 2-7) on a numpy 4-joint finger pressing on a stiff surface.

Finger model (stated): the assumed 4-joint finger of `paper3_kinematics` at posture
q = (0, 0.5, 0.7, 0.5) rad, each joint an independent inertia (1, 1.25, 0.75, 0.4) x 1e-4 kg m^2
(reflected motor inertia dominates in a geared finger) with viscous friction 2e-3 N m s/rad
and a constant gravity torque; the observer's nominal inertia is 20 % low. The surface is a
horizontal plane under the fingertip, stiffness 2e4 N/m with 2 N s/m damping (a metal plate
behind a thin pad), pushing only when penetrated. The controller runs at the paper's
0.25 ms; the torque acts one tick after it is computed (lock-step).
"""

import numpy as np
import pytest

from handbus.controllers.laws.paper3_disturbance_observer import RobustAccelerationController
from handbus.controllers.laws.paper3_kinematics import ContactSpace, FingerKinematics
from handbus.controllers.laws.paper3_modes import (PAPER_K_PF_UNIT, ForcePositionModes, Mode)
from handbus.controllers.laws.paper3_stability import fingertip_mass

PERIOD = 0.25e-3
KAPPA = 1500.0 * PAPER_K_PF_UNIT
P, FCP, F = Mode.POSITION, Mode.FORCE_CONSTRAINED_POSITION, Mode.FORCE


# --- the equations, by hand -------------------------------------------------------------

def settled(modes_obj, *, position, velocity, force, **commands):
    """One update long enough to finish any fade (dt >= crossfade_time)."""
    return modes_obj.update(position, velocity, force, modes_obj.crossfade_time, **commands)


def test_eq9_10_position_mode_by_hand():
    law = ForcePositionModes(1, modes=P)
    law.reset([0.0], [0.0], [0.5])
    # F_pos = 30 (50 * 0.002 - 0.01) = 2.7 N; F_ref = kappa (2.7 - 0.5) = 0.3125 * 2.2
    out = settled(law, position=[0.0], velocity=[0.01], force=[0.5], position_cmd=[0.002])
    assert out == pytest.approx([0.6875])


def test_eq11_force_constrained_position_clips_at_f_max_by_hand():
    law = ForcePositionModes(3, modes=FCP, force_limit=1.0)
    law.reset(np.zeros(3), np.zeros(3), np.zeros(3))
    # F_pos = 2.7 N, -2.7 N, 0.6 N -> clipped 1.0, -1.0, 0.6; F = 0.5 on each
    out = settled(law, position=np.zeros(3), velocity=[0.01, -0.01, 0.0], force=[0.5] * 3,
                  position_cmd=[0.002, -0.002, 0.0004])
    assert out == pytest.approx(KAPPA * np.array([0.5, -1.5, 0.1]))


def test_eq8_force_mode_by_hand():
    law = ForcePositionModes(2, modes=F)
    law.reset(np.zeros(2), np.zeros(2), np.zeros(2))
    out = settled(law, position=[0.01, 0.0], velocity=[0.3, 0.0], force=[0.5, -0.2],
                  force_cmd=[1.2, 0.0])
    assert out == pytest.approx([0.21875, 0.0625])


def test_modes_are_selected_per_axis():
    law = ForcePositionModes(2, modes=[P, F])
    law.reset(np.zeros(2), np.zeros(2), np.zeros(2))
    out = settled(law, position=[0.0, 0.0], velocity=[0.0, 0.0], force=[0.0, 0.0],
                  position_cmd=[0.001, 0.001], force_cmd=[0.0, 0.4])
    assert out == pytest.approx(KAPPA * np.array([1.5, 0.4]))


def test_activation_holds_the_measured_state_not_a_stale_target():
    law = ForcePositionModes(1, modes=F)
    law.reset([0.0], [0.0], [0.0])
    settled(law, position=[0.0], velocity=[0.0], force=[0.0], force_cmd=[3.0])
    # re-activated later, pressing with 0.8 N at 0.02 m and no commands given
    law.reset([0.02], [0.0], [0.8])
    assert law.update([0.02], [0.0], [0.8], PERIOD) == pytest.approx([0.0])
    law.reset([0.02], [0.0], [0.8], modes=P)
    assert settled(law, position=[0.02], velocity=[0.0], force=[0.8]) == pytest.approx([-KAPPA * 0.8])


# --- bumpless switching -----------------------------------------------------------------

SWITCH_AT = 0.03


def switch_jump(dt, crossfade_time, new_mode=F, re_switch=None):
    """1-axis fingertip (50 g) moving to a position target 10 mm away in position mode,
    switched at 30 ms (F_pos is still well above F_max = 0.2 N and F_cmd = 1 N); returns
    the largest tick-to-tick change of the commanded acceleration F_ref/m around the
    switch and the largest elsewhere."""
    mass = 0.05
    law = ForcePositionModes(1, modes=P, crossfade_time=crossfade_time, force_limit=0.2)
    dob = RobustAccelerationController([mass], 140.0)
    law.reset([0.0], [0.0], [0.0])
    dob.reset([0.0])
    x = v = 0.0
    acc_cmd = []
    steps = int(round(0.2 / dt))
    for k in range(steps):
        if k == int(round(SWITCH_AT / dt)):
            law.set_modes([new_mode])
        if re_switch is not None and k == int(round((SWITCH_AT + re_switch[0]) / dt)):
            law.set_modes([re_switch[1]])
        f_ref = law.update([x], [v], [0.0], dt, position_cmd=[0.01], force_cmd=[1.0])
        a_ref = f_ref / mass
        acc_cmd.append(a_ref[0])
        tau = dob.update([v], a_ref, dt)[0]
        a = tau / mass
        x += v * dt + 0.5 * a * dt * dt
        v += a * dt
    jumps = np.abs(np.diff(acc_cmd))
    k_switch = int(round(SWITCH_AT / dt))
    near = slice(k_switch - 2, k_switch + 3)
    return jumps[near].max(), jumps.max()


@pytest.mark.parametrize("new_mode", [F, FCP])
def test_switch_is_continuous_the_jump_shrinks_with_the_period(new_mode):
    coarse, _ = switch_jump(0.5e-3, 0.1, new_mode)
    fine, _ = switch_jump(0.25e-3, 0.1, new_mode)
    hard_coarse, _ = switch_jump(0.5e-3, 0.5e-3, new_mode)
    hard_fine, _ = switch_jump(0.25e-3, 0.25e-3, new_mode)
    # a continuous command changes by O(dt) per tick; a hard switch jumps by the same step
    assert fine / coarse == pytest.approx(0.5, rel=0.15)
    assert hard_fine / hard_coarse == pytest.approx(1.0, rel=0.15)
    assert fine < 0.05 * hard_fine


def test_switch_back_in_the_middle_of_a_fade_is_still_continuous():
    _, coarse = switch_jump(0.5e-3, 0.1, F, re_switch=(0.04, P))
    _, fine = switch_jump(0.25e-3, 0.1, F, re_switch=(0.04, P))
    _, hard = switch_jump(0.25e-3, 0.25e-3, F, re_switch=(0.04, P))
    assert fine / coarse == pytest.approx(0.5, rel=0.15)
    assert fine < 0.05 * hard


def test_fade_reaches_the_new_mode_after_the_crossfade_time():
    law = ForcePositionModes(1, modes=P, crossfade_time=0.1)
    law.reset([0.0], [0.0], [0.0])
    settled(law, position=[0.0], velocity=[0.0], force=[0.0])
    law.set_modes([F])
    for _ in range(399):
        law.update([0.0], [0.0], [0.0], PERIOD, position_cmd=[0.001], force_cmd=[0.4])
    assert law.fading
    # 399 of 400 ticks: the target is 1/400 of the way from F_pos = 1.5 N to F_cmd = 0.4 N short
    assert law.target[0] == pytest.approx(0.4 + (1.5 - 0.4) / 400)
    law.update([0.0], [0.0], [0.0], PERIOD, position_cmd=[0.001], force_cmd=[0.4])
    assert not law.fading and law.target[0] == pytest.approx(0.4)


# --- on the finger: force step and impact -----------------------------------------------

class FingerOnSurface:
    """The stated finger + surface + DOB + eqs. 5-12 (see module doc)."""

    INERTIA = np.array([1e-4, 1.25e-4, 0.75e-4, 0.4e-4])
    Q0 = np.array([0.0, 0.5, 0.7, 0.5])
    STIFFNESS, DAMPING = 2e4, 2.0
    # CNT: x = base x, y = base -z (into the surface: the grasp axis of Fig. 6), z = base y
    BASE_R_CNT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

    def __init__(self, *, gap, modes, force_limit=0.5, substeps=2):
        self.kin = FingerKinematics()
        self.space = ContactSpace(self.kin, 0.8 * self.INERTIA, base_R_cnt=self.BASE_R_CNT,
                                  components=(0, 1, 2, 5))
        self.space.reset(self.Q0)      # rotational component measured from this posture
        # the paper's K_VP is for forces; the moment about the flexion axis gets it times
        # (50 mm)^2: the fingertip rotates like its mass 50 mm from the axis (operational-space
        # inertia of this posture: 0.13 kg along y, 3e-4 kg m^2 about the flexion axis)
        self.modes = ForcePositionModes(4, modes=modes, force_limit=force_limit,
                                        k_vp=[30.0, 30.0, 30.0, 30.0 * 0.05 ** 2])
        self.dob = RobustAccelerationController(0.8 * self.INERTIA, 140.0, command_delay=1)
        self.q, self.q_dot = self.Q0.copy(), np.zeros(4)
        self.surface_z = self.kin.forward(self.Q0)[0][2] - gap
        self.gravity = np.array([0.0, -0.03, -0.015, -0.004])
        self.substeps = substeps
        self.pending = np.zeros(4)
        p, v, f = self.space.update(self.q, self.q_dot, self.sensor_wrench())
        self.modes.reset(p, v, f)
        self.dob.reset(self.q_dot, -self.gravity)   # holding against gravity at activation
        self.pending = -self.gravity

    def contact_wrench(self, jac=None):
        p, _ = self.kin.forward(self.q)
        depth = self.surface_z - p[2]
        if depth <= 0.0:
            return np.zeros(6)
        jac = self.kin.jacobian(self.q) if jac is None else jac
        rate = -(jac @ self.q_dot)[2]
        push = max(0.0, self.STIFFNESS * depth + self.DAMPING * rate)
        return np.array([0.0, 0.0, -push, 0.0, 0.0, 0.0])   # what the tip exerts, base frame

    def sensor_wrench(self):
        _, rotation = self.kin.forward(self.q)
        w = self.contact_wrench()
        return np.concatenate([rotation.T @ w[:3], rotation.T @ w[3:]])

    def step(self, **commands):
        p, v, f = self.space.update(self.q, self.q_dot, self.sensor_wrench())
        f_ref = self.modes.update(p, v, f, PERIOD, **commands)
        torque = self.dob.update(self.q_dot, self.space.acceleration_reference(self.q, f_ref), PERIOD)
        applied, self.pending = self.pending, torque
        h = PERIOD / self.substeps
        for _ in range(self.substeps):
            jac = self.kin.jacobian(self.q)
            load = jac.T @ self.contact_wrench(jac)
            acc = (applied - load + self.gravity - 2e-3 * self.q_dot) / self.INERTIA
            self.q_dot = self.q_dot + acc * h
            self.q = self.q + self.q_dot * h
        return p, f, f_ref


def test_force_step_time_constant_near_the_papers_30_ms():
    rig = FingerOnSurface(gap=-0.0001, modes=[P, F, P, P])   # starts just touching
    hold = rig.space.position(rig.Q0)
    forces = []
    for k in range(int(0.6 / PERIOD)):
        f_cmd = 0.5 if k * PERIOD < 0.3 else 1.0
        _, f, _ = rig.step(position_cmd=hold, force_cmd=[0.0, f_cmd, 0.0, 0.0])
        forces.append(f[1])
    forces = np.array(forces)
    k_step = int(0.3 / PERIOD)
    assert forces[k_step - 1] == pytest.approx(0.5, abs=0.005)      # settled before the step
    response = forces[k_step:]
    assert response[-1] == pytest.approx(1.0, abs=0.005)            # the DOB leaves no error
    assert response.max() < 1.0 + 0.05                               # no overshoot to speak of
    remaining = (1.0 - response) / 0.5
    t = np.arange(response.size) * PERIOD
    window = (remaining < 0.6) & (remaining > 0.05)
    tau = -1.0 / np.polyfit(t[window], np.log(remaining[window]), 1)[0]
    assert tau == pytest.approx(0.030, rel=0.2)
    # the fingertip mass along the push, for the report: tens of grams
    m = fingertip_mass(rig.kin.jacobian(rig.Q0), 0.8 * rig.INERTIA, [0, 0, -1])
    assert 0.01 < m < 0.5


def approach_peak_force(modes):
    """Fingertip 0.5 mm above the surface, P_cmd moving into it at 5 mm/s for 0.3 s, so it
    ends 1 mm inside (the geometric error of Fig. 10): the peak and the last contact force."""
    rig = FingerOnSurface(gap=0.0005, modes=modes, force_limit=0.5)
    start = rig.space.position(rig.Q0)
    forces = []
    for k in range(int(0.7 / PERIOD)):
        t = min(k * PERIOD, 0.3)
        command = start + np.array([0.0, 0.005 * t, 0.0, 0.0])
        _, f, _ = rig.step(position_cmd=command, force_cmd=np.zeros(4))
        forces.append(f[1])
    return max(forces), forces[-1]


def test_force_constrained_position_limits_the_impact_where_position_control_does_not():
    peak_fcp, last_fcp = approach_peak_force([P, FCP, P, P])
    peak_pos, last_pos = approach_peak_force([P, P, P, P])
    assert last_fcp == pytest.approx(0.5, abs=0.01)        # settles on F_max (eq. 11)
    assert peak_fcp < 0.5 * 1.1                             # a small impact
    # position mode pushes the 1 mm geometric error with K_VP K_PP = 1500 N/m in series
    # with the surface: F = 1500 (0.001 - F / 2e4) -> F = 1.5 / 1.075 = 1.395 N
    assert last_pos == pytest.approx(1.395, rel=0.02)
    assert peak_pos > 2.5 * peak_fcp


# --- bad parameters ---------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, name", [
    (dict(k_pp=-50.0), "k_pp"), (dict(k_vp=-30.0), "k_vp"), (dict(k_pf=0.0), "k_pf"),
    (dict(k_pf=float("nan")), "k_pf"), (dict(k_pf_unit=-1.0), "k_pf_unit"),
    (dict(force_limit=-0.1), "force_limit"), (dict(crossfade_time=0.0), "crossfade_time"),
    (dict(modes=[P, F]), "modes"), (dict(modes=7), "modes"),
])
def test_bad_parameters_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ForcePositionModes(4, **kwargs)


def test_bad_inputs_are_named():
    law = ForcePositionModes(2)
    with pytest.raises(ValueError, match="force"):
        law.update([0.0, 0.0], [0.0, 0.0], [0.0, float("nan")], PERIOD)
    with pytest.raises(ValueError, match="dt"):
        law.update([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], -PERIOD)
    with pytest.raises(ValueError, match="position_cmd"):
        law.update([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], PERIOD, position_cmd=[0.0])
