"""The receiving hand of the hand-over rig (models/handover_rig.xml, world/receiver_hand.py):
the model is the reference rig plus the receiver, the receiver approaches, touches lightly,
grips with its scripted profile and grip-load coupling, lifts what the giver can feel, and
holds the whole weight without slipping or chattering once the robot lets go. World only,
no bus: the robot's grip is a motor torque here."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from handbus.firmware_sim.world import World
from handbus.firmware_sim.world.receiver_hand import (GRIP_MARGIN, HUMAN_FINGERTIP_MU, LIFT_SHARE, ReceiverHand,
                                              ReceiverPhase, ReceiverProfile, minimum_jerk)
from handbus.errors import ConfigError

G = 9.81
MASS = 0.2
HOLD = MASS * G / (2 * 0.4) + 0.5          # eq. 9 while holding: F/mu + alpha, per finger


def handover_world() -> World:
    with resources.as_file(resources.files("handbus.firmware_sim").joinpath("models", "handover_rig.xml")) as path:
        return World.from_file(path, object_mass=MASS, object_friction=0.4)


def hang_in_gripper(w: World, force: float = HOLD) -> None:
    """The robot squeezes with ``force`` per finger (constant motor torque) and the table
    moves 40 mm down: the object hangs in the gripper."""
    g = w.grasp_geometry()
    w.set_motor_angle(g.motor_angle_at_contact)
    w.set_joint_torque("motor", g.torque_for_grasp_force(force))
    w.advance(0.2)
    t0 = w.time

    def table_down(world: World, dt: float) -> None:
        world.set_table_target(-0.04 * min(1.0, (world.time - t0) / 0.2))

    w.add_pre_step(table_down)
    w.advance(0.4)
    w.remove_pre_step(table_down)


def release_robot(w: World, over: float = 0.3) -> None:
    """The robot's grip ramps to zero over ``over`` s, then the fingers open a little."""
    g, t0 = w.grasp_geometry(), w.time

    def ramp(world: World, dt: float) -> None:
        s = min(1.0, (world.time - t0) / over)
        world.set_joint_torque("motor", g.torque_for_grasp_force(HOLD * (1 - s)) - (2e-3 if s >= 1 else 0.0))

    w.add_pre_step(ramp)
    w.advance(over + 0.3)
    w.remove_pre_step(ramp)
    w.set_joint_torque("motor", -2e-3)


@pytest.fixture(scope="module")
def handed_over():
    """A whole hand-over at world level, with a record of every 2 ms."""
    w = handover_world()
    hang_in_gripper(w)
    receiver = ReceiverHand(w, ReceiverProfile.for_object(MASS))
    w.advance(0.1)
    idle = {"robot_felt": w.ft_wrench("ft_left")[0], "receiver": receiver.forces(),
            "fingers": receiver.finger_travel()}
    z_before = float(w.object_position()[2])
    receiver.start()
    log = []
    while receiver.phase is not ReceiverPhase.GRASPING and w.time < 3.0:
        w.advance(0.002)
        log.append((w.time, receiver.forces()))
    touch_peak = max(f.grasp_per_finger for _, f in log)
    # the receiver grips and lifts its share: the robot, still holding, feels the weight drop
    commands = []
    for _ in range(round((receiver.profile.settled_s + 0.1) / 0.002)):
        w.advance(0.002)
        commands.append((receiver.grip_command, receiver.lift_command, receiver.forces()))
    lifted = {"robot_felt": 0.5 * (w.ft_wrench("ft_left")[0] + w.ft_wrench("ft_right")[0]),
              "receiver": receiver.forces()}
    release_robot(w)
    held = []
    for _ in range(500):                            # 1 s with the receiver alone
        w.advance(0.002)
        held.append((float(w.object_position()[2]), receiver.forces(), receiver.arm_height()))
    return dict(world=w, receiver=receiver, idle=idle, touch_peak=touch_peak, lifted=lifted, held=held,
                z_before=z_before, commands=commands)


def test_the_model_is_the_reference_rig_plus_a_receiver():
    ref, ho = World.reference(), handover_world()
    assert ho.grasp_geometry() == ref.grasp_geometry()       # drive train, Kx, contact angle unchanged
    for name in ("motor", "finger_left", "table_z", "object"):
        assert ho.joint_position(name) == pytest.approx(ref.joint_position(name))
    extra = {ho.model.joint(i).name for i in range(ho.model.njnt)} - {ref.model.joint(i).name
                                                                     for i in range(ref.model.njnt)}
    assert extra == {"receiver_z", "receiver_a", "receiver_b"}
    with pytest.raises(ConfigError, match="handover_rig.xml"):
        ReceiverHand(ref, ReceiverProfile.for_object(MASS))


def test_an_idle_receiver_touches_nothing_and_the_robot_feels_the_whole_weight(handed_over):
    idle = handed_over["idle"]
    assert idle["robot_felt"] == pytest.approx(MASS * G / 2, rel=0.01)
    assert idle["receiver"].normal == (0.0, 0.0)
    assert abs(idle["fingers"]) < 1e-4


def test_the_approach_ends_in_a_light_touch(handed_over):
    r = handed_over["receiver"]
    assert r.phase is ReceiverPhase.GRASPING
    assert 0.3 < r.touched_at - r.started_at < 1.0          # 40 mm, slowing for the last 4 mm
    assert handed_over["touch_peak"] < 2 * r.profile.touch_force


def test_the_lift_is_what_the_giver_feels_and_the_grip_leads_it(handed_over):
    lifted, p = handed_over["lifted"], handed_over["receiver"].profile
    assert p.lift_force == pytest.approx(LIFT_SHARE * MASS * G)
    # the robot's pads still stick: what the receiver lifts comes off the weight the robot
    # feels, nearly all of the lift (the arm's spring takes the rest: the hand rises some
    # 15 um on the pads' and bristles' shear compliance, 1500 N/m x 15 um = 0.02 N)
    carried = lifted["receiver"].total_load
    assert 2 * lifted["robot_felt"] + carried == pytest.approx(MASS * G, abs=0.005)
    assert 0.9 * p.lift_force < carried <= p.lift_force
    assert lifted["receiver"].grasp_per_finger == pytest.approx(p.grip_force, rel=1e-3)
    # load follows grip: the lift never asks more than the grip holds with its margin, and
    # the pads stay well inside the friction cone while it rises
    mu = handed_over["receiver"].mu
    for grip, lift, forces in handed_over["commands"]:
        assert lift <= 2 * mu * grip / p.margin + 1e-12
        if forces.grasp_per_finger > 0.1:
            assert forces.load_per_finger / forces.grasp_per_finger < 0.9 * mu


def test_alone_the_receiver_holds_the_weight_without_slip_or_chatter(handed_over):
    w, r, held = handed_over["world"], handed_over["receiver"], handed_over["held"]
    assert w.contact_normal_force("left") == 0.0 and w.contact_normal_force("right") == 0.0   # robot let go
    z = np.array([h[0] for h in held])
    loads = np.array([h[1].total_load for h in held])
    grasp = np.array([h[1].grasp_per_finger for h in held])
    assert loads[-1] == pytest.approx(MASS * G, rel=0.01)
    assert np.std(grasp) < 1e-3 * np.mean(grasp)                   # MuJoCo friction, no chatter
    assert np.all(loads / (2 * grasp) < r.mu)                      # inside the friction cone
    # the arm brings the object back to where it was (integral) and it creeps < 0.05 mm/s
    assert abs(z[-1] - handed_over["z_before"]) < 1e-3
    rel = z - np.array([h[2] for h in held])
    assert abs(rel[-1] - rel[250]) / 0.5 < 5e-5
    assert r.mu == HUMAN_FINGERTIP_MU


def test_detach_stops_driving_the_joints(handed_over):
    w = handover_world()
    r = ReceiverHand(w, ReceiverProfile.for_object(MASS))
    r.start()
    w.advance(0.01)
    assert w.joint_torque("receiver_a") != 0.0
    r.detach()
    r.detach()                                                     # idempotent
    w.advance(0.01)
    assert w.joint_torque("receiver_a") == 0.0 and w.joint_torque("receiver_z") == 0.0
    with pytest.raises(RuntimeError, match="already started"):
        r.start()


def test_minimum_jerk_and_the_grip_profile():
    assert (minimum_jerk(-1), minimum_jerk(0), minimum_jerk(0.5), minimum_jerk(1), minimum_jerk(2)) == \
        (0.0, 0.0, 0.5, 1.0, 1.0)
    s = [minimum_jerk(x) for x in np.linspace(0, 1, 101)]
    assert np.all(np.diff(s) >= 0)
    p = ReceiverProfile.for_object(MASS)
    assert p.grip_force == pytest.approx(GRIP_MARGIN * MASS * G / (2 * HUMAN_FINGERTIP_MU))
    assert p.grip_at(0.0) == p.touch_force == p.grip_at(p.reaction_s)
    assert p.grip_at(p.reaction_s + p.grip_rise_s) == pytest.approx(p.grip_force)
    # grip-load coupling: never below margin x felt load / mu
    assert p.grip_at(0.0, felt_load=1.0) == pytest.approx(GRIP_MARGIN * 1.0 / HUMAN_FINGERTIP_MU)
    assert p.lift_at(p.reaction_s) == 0.0 and p.lift_at(10.0) == pytest.approx(p.lift_force)


@pytest.mark.parametrize("kwargs,name", [({"grip_force": 0.0, "lift_force": 1.0}, "grip_force"),
                                         ({"grip_force": 1.0, "lift_force": -1.0}, "lift_force"),
                                         ({"grip_force": 1.0, "lift_force": 1.0, "margin": 0.9}, "margin"),
                                         ({"grip_force": 0.2, "lift_force": 1.0}, "touch_force"),
                                         ({"grip_force": 1.0, "lift_force": 1.0, "arm_stiffness": 0}, "arm_stiffness")])
def test_bad_profiles_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ReceiverProfile(**kwargs)
    with pytest.raises(ValueError, match="lift_share"):
        ReceiverProfile.for_object(MASS, lift_share=1.5)
