"""The three-finger hand's gear friction with presliding (handbus.firmware_sim.world.gear_friction, world
option gear_friction="presliding"): the LuGre bristle's exact update, its hysteresis loop and
breakaway at Table I's 0.08 N m on the real HandWorld, bounded presliding without creep under a
torque below breakaway, the stability bound at physics_dt 1 ms, reset/teleport, bad options."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.firmware_sim.world import HandWorld
from handbus.firmware_sim.world.gear_friction import (DEFAULT_DAMPING_RATIO, STABILITY_LIMIT, PreslidingGearFriction,
                                              stability_index)
from handbus.firmware_sim.world.hand_world import FINGER_JOINTS, FINGERS
from handbus.errors import ConfigError

DT = 0.001                      # the three-finger rig's physics_dt
COULOMB = 0.08                  # Table I, N m per joint
JOINTS = tuple(f"{f}_{j}" for f in FINGERS for j in FINGER_JOINTS)


def presliding_hand(theta_p: float = 1e-3, **kw) -> HandWorld:
    return HandWorld.packaged(physics_dt=DT, gear_friction="presliding", presliding_rad=theta_p, **kw)


def track_sinusoid(world: HandWorld, joint: str, amplitude: float, hz: float, seconds: float):
    """Drive ``joint`` along amplitude sin(2 pi hz t) with a stiff PD torque (a pre-step hook,
    like a servo amp) and record (angle, speed, gear friction torque, bristle) after every substep."""
    k = world.gear_friction.joints.index(joint)
    w = 2.0 * math.pi * hz

    def servo(wd, dt):
        t = wd.time
        target, rate = amplitude * math.sin(w * t), amplitude * w * math.cos(w * t)
        wd.set_joint_torque(joint, 200.0 * (target - wd.joint_position(joint))
                            + 2.0 * (rate - wd.joint_velocity(joint)))

    world.add_pre_step(servo)
    rows = []
    for _ in range(round(seconds / DT)):
        world.step(1)
        rows.append((world.joint_position(joint), world.joint_velocity(joint), world.gear_friction.torque[k],
                     world.gear_friction.bristle[k]))
    world.remove_pre_step(servo)
    return np.array(rows)


# -- the bristle law alone ------------------------------------------------------------------
def test_the_update_is_the_exact_virgin_curve_at_any_step_size():
    hand = presliding_hand(1e-3, presliding_damping_ratio=0.0)
    model = hand.gear_friction
    # z after turning theta from rest at constant speed: theta_p (1 - exp(-theta / theta_p)),
    # whether in one substep of 5 mrad or in 500 of 10 urad
    for steps in (1, 10, 500):
        model.reset()
        for _ in range(steps):
            model.update(np.full(len(JOINTS), 5e-3 / steps / DT), DT)
        assert model.bristle == pytest.approx(np.full(len(JOINTS), 1e-3 * (1.0 - math.exp(-5.0))), rel=1e-12)
        assert model.torque == pytest.approx(-COULOMB * (1.0 - math.exp(-5.0)) * np.ones(len(JOINTS)), rel=1e-12)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)    # deterministic
@given(st.lists(st.floats(-50.0, 50.0), min_size=1, max_size=80))
def test_the_bristle_never_passes_the_presliding_displacement(speeds):
    model = presliding_hand(1e-3).gear_friction
    for w in speeds:                                       # rad/s, up to 50 mrad per substep
        model.update(np.full(len(JOINTS), w), DT)
        assert np.all(np.abs(model.bristle) <= 1e-3 * (1 + 1e-12))
    # at rest the bristle holds: only its elastic part remains (no motion, no damping)
    held = model.bristle.copy()
    model.update(np.zeros(len(JOINTS)), DT)
    assert np.array_equal(model.bristle, held)
    assert np.array_equal(model.torque, -model.stiffness * held)


# -- on the hand ----------------------------------------------------------------------------
def test_the_option_moves_the_finger_joints_friction_into_the_model():
    coulomb, presliding = HandWorld.packaged(physics_dt=DT), presliding_hand(2e-3)
    assert coulomb.gear_friction is None                  # the default: MuJoCo's frictionloss, unchanged
    model = presliding.gear_friction
    dofs = model.dofs
    assert coulomb.model.dof_frictionloss[dofs] == pytest.approx(np.full(12, COULOMB))
    assert np.all(presliding.model.dof_frictionloss[dofs] == 0.0)
    assert model.joints == JOINTS and model.coulomb == pytest.approx(np.full(12, COULOMB))
    assert model.stiffness == pytest.approx(np.full(12, COULOMB / 2e-3))           # sigma0 = Fc / theta_p
    armature = presliding.model.dof_armature[dofs]
    assert model.damping == pytest.approx(2 * DEFAULT_DAMPING_RATIO * np.sqrt(COULOMB / 2e-3 * armature))
    # the other joints keep their model (the fingertip slides, the arm, the object)
    others = [d for d in range(presliding.model.nv) if d not in set(dofs.tolist())]
    assert presliding.model.dof_frictionloss[others] == pytest.approx(coulomb.model.dof_frictionloss[others])
    assert presliding.model.dof_damping == pytest.approx(coulomb.model.dof_damping)


def test_a_large_motion_draws_the_hysteresis_loop_at_the_coulomb_level():
    hand = presliding_hand(1e-3)
    rows = track_sinusoid(hand, "thumb_flex1", amplitude=0.02, hz=2.0, seconds=1.0)
    q, w, friction, bristle = rows[500:].T                 # the second cycle
    # breakaway: the loop saturates at Table I's 0.08 N m (within a few %), never beyond it
    assert np.max(np.abs(friction)) == pytest.approx(COULOMB, rel=0.03)
    assert np.max(np.abs(friction)) <= COULOMB * (1 + 1e-12)
    # sliding mid-stroke it opposes the motion at the Coulomb level, in both directions
    mid = np.abs(q) < 0.01
    assert friction[mid & (w > 0.05)] == pytest.approx(-COULOMB, rel=0.03)
    assert friction[mid & (w < -0.05)] == pytest.approx(COULOMB, rel=0.03)
    # after a reversal the bristle's elastic torque crosses over by presliding, not at once:
    # from +Fc to -0.9 Fc (z from theta_p to -0.9 theta_p) over theta_p ln(2 / 0.1) = 3.0 mrad
    turn = np.flatnonzero((w[:-1] > 0) & (w[1:] <= 0))[0]
    elastic = COULOMB / 1e-3 * bristle[turn:turn + 300]
    crossed = np.flatnonzero(elastic < -0.9 * COULOMB)[0]
    assert abs(q[turn + crossed] - q[turn]) == pytest.approx(1e-3 * math.log(20.0), rel=0.1)
    # the total (with the bristle damping) has flipped by then too: a hysteresis loop, not a spring
    assert friction[turn + crossed] > 0.9 * COULOMB


def test_a_torque_below_breakaway_deflects_by_presliding_and_does_not_creep():
    moved = {}
    for theta_p in (0.5e-3, 2e-3):
        hand = presliding_hand(theta_p)
        start = hand.joint_position("thumb_flex1")
        hand.set_joint_torque("thumb_flex1", 0.5 * COULOMB)
        hand.step(500)
        at_half_second = hand.joint_position("thumb_flex1")
        hand.step(500)
        # held in presliding: of order theta_p (0.69 theta_p for half the breakaway alone)
        deflection = hand.joint_position("thumb_flex1") - start
        assert 0.3 * theta_p < deflection < 3.0 * theta_p
        assert abs(hand.joint_position("thumb_flex1") - at_half_second) < 1e-3 * theta_p   # no creep
        assert abs(hand.joint_velocity("thumb_flex1")) < 1e-5
        friction = hand.gear_friction.torques()["thumb_flex1"]
        assert -COULOMB < friction < 0.0                    # below breakaway, against the torque
        moved[theta_p] = deflection
    # the deflection scales with theta_p (the bristle is a spring of Fc / theta_p)
    assert moved[2e-3] / moved[0.5e-3] == pytest.approx(4.0, rel=0.2)
    # MuJoCo's Coulomb frictionloss creeps under the same torque (its soft constraint)
    coulomb = HandWorld.packaged(physics_dt=DT)
    coulomb.set_joint_torque("thumb_flex1", 0.5 * COULOMB)
    coulomb.step(500)
    before = coulomb.joint_position("thumb_flex1")
    coulomb.step(500)
    assert coulomb.joint_position("thumb_flex1") - before > 0.5e-3


def test_the_smallest_accepted_presliding_is_stable_at_1_ms():
    probe = presliding_hand(1e-3).gear_friction
    smallest = max(probe._smallest_presliding(i) for i in range(12))      # the lightest joint sets it
    # below it the option is refused, saying what to use
    with pytest.raises(ConfigError, match=r"too small for physics_dt 0.001 s.*use presliding_rad >= "):
        presliding_hand(0.9 * smallest)
    hand = presliding_hand(1.02 * smallest)
    model = hand.gear_friction
    assert np.max(stability_index(model.stiffness, model.damping, model.armature, DT)) <= STABILITY_LIMIT
    # a torque step on the lightest joint (flex 3) rings down instead of growing
    hand.set_joint_torque("thumb_flex3", 0.05)
    speeds = []
    for _ in range(300):
        hand.step(1)
        speeds.append(abs(hand.joint_velocity("thumb_flex3")))
    assert max(speeds[200:]) < 0.05 * max(speeds[:50])
    assert np.all(np.abs(model.bristle) <= model.presliding_rad * (1 + 1e-12))


def test_reset_and_teleport_relax_the_bristles():
    hand = presliding_hand(1e-3)
    track_sinusoid(hand, "thumb_flex1", amplitude=0.005, hz=2.0, seconds=0.1)
    model = hand.gear_friction
    dof = model.dofs[model.joints.index("thumb_flex1")]
    assert abs(model.bristle[model.joints.index("thumb_flex1")]) > 0.5e-3
    hand.reset()
    assert np.all(model.bristle == 0.0) and np.all(model.torque == 0.0)
    assert np.all(hand.data.qfrc_applied[model.dofs] == 0.0)
    # the hook survives the reset (World.reset keeps hooks) and works again
    track_sinusoid(hand, "thumb_flex1", amplitude=0.005, hz=2.0, seconds=0.1)
    assert hand.data.qfrc_applied[dof] != 0.0
    hand.set_joint_torque("thumb_flex1", 0.0)
    hand.set_joint_positions({"thumb_flex1": 0.05})
    assert np.all(model.bristle == 0.0) and hand.data.qfrc_applied[dof] == 0.0
    # from there the relaxed gear holds the finger's small gravity torque in presliding
    hand.step(300)
    assert abs(hand.joint_position("thumb_flex1") - 0.05) < 3 * model.presliding_rad
    assert 0.0 < abs(model.torques()["thumb_flex1"]) < COULOMB


@pytest.mark.parametrize("options, word", [
    ({"gear_friction": "lugre"}, "gear_friction must be one of coulomb, presliding"),
    ({"gear_friction": "presliding", "presliding_rad": 0.0}, "presliding_rad must be a finite number > 0"),
    ({"gear_friction": "presliding", "presliding_rad": -1e-3}, "presliding_rad must be a finite number > 0"),
    ({"gear_friction": "presliding", "presliding_rad": float("nan")}, "presliding_rad must be a finite number"),
    ({"gear_friction": "presliding", "presliding_rad": float("inf")}, "presliding_rad must be a finite number"),
    ({"gear_friction": "presliding", "presliding_rad": "1e-3"}, "presliding_rad must be a number"),
    ({"gear_friction": "presliding", "presliding_rad": True}, "presliding_rad must be a number"),
    ({"gear_friction": "presliding", "presliding_damping_ratio": -0.1}, "presliding_damping_ratio must be"),
    ({"presliding_rad": 1e-3}, "needs gear_friction='presliding'"),
    ({"gear_friction": "presliding", "presliding": 1e-3}, "unknown world option"),
])
def test_bad_options_are_refused_with_what_to_fix(options, word):
    with pytest.raises(ConfigError, match=word):
        HandWorld.packaged(physics_dt=DT, **options)


def test_a_model_without_the_settings_has_no_presliding_model():
    hand = HandWorld.packaged(physics_dt=DT)
    assert PreslidingGearFriction.from_model(hand.model, JOINTS) is None
