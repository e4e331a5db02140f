"""The three-finger hand's MuJoCo world (third paper, Table I): its model, drive trains,
sensors, the object choices, the wall, the arm, and the kinematics the controllers assume."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from handbus.controllers.laws.paper3_kinematics import FingerKinematics
from handbus.firmware_sim.world import HandWorld, World, world_class_for
from handbus.firmware_sim.world.hand_world import FINGER_JOINTS, FINGERS, partial_slip_factor
from handbus.firmware_sim.world.tactile_projection import centre_of_pressure, pressure_from_dome
from handbus.errors import ConfigError
from handbus.protocol.tactile_layout import TAXEL_AREA_M2


@pytest.fixture(scope="module")
def hand() -> HandWorld:
    return HandWorld.packaged(physics_dt=0.001)


def test_the_model_is_recognised_and_the_reference_rig_still_is(hand):
    assert world_class_for(hand.path) is HandWorld
    assert world_class_for(World.reference().path) is World


def test_table_i_drive_trains(hand):
    g = hand.hand_geometry()
    assert len(g.joints) == 12
    ratios = {j: g.joints[f"index_{j}"].gear_ratio for j in FINGER_JOINTS}
    assert ratios == {"abd": 118, "flex1": 188, "flex2": 100, "flex3": 94}       # Table I gear ratios
    torques = {d.starting_torque for d in g.joints.values()}
    assert torques == {8.7e-3, 5.6e-3}                                            # Table I motors
    for name, drive in g.joints.items():
        assert drive.encoder_increments == 16000                                  # Table I encoder
        # the armature is the rotor reflected through the gear; the links add a little
        assert drive.joint_inertia > drive.rotor_inertia * drive.gear_ratio ** 2
        assert drive.joint_inertia < 1.5 * drive.rotor_inertia * drive.gear_ratio ** 2, name
        dof = hand.model.jnt_dofadr[hand._joint[name]]
        assert hand.model.dof_frictionloss[dof] == pytest.approx(0.08)            # Table I back drivability


def test_finger_geometry_matches_the_assumed_kinematics(hand):
    """FingerKinematics (the controllers' model) puts the fingertip where MuJoCo does, in any
    posture: the pad face centre of each finger."""
    g = hand.hand_geometry()
    rng = np.random.default_rng(3)
    postures = {f: rng.uniform([-0.3, 0.0, 0.0, 0.0], [0.3, 0.8, 0.8, 0.8]) for f in FINGERS}
    world = HandWorld.packaged(physics_dt=0.001)
    world.set_joint_positions({f"{f}_{j}": q for f in FINGERS for j, q in zip(FINGER_JOINTS, postures[f])})
    for f in FINGERS:
        fg = g.fingers[f]
        assert sum(fg.link_lengths) == pytest.approx(0.162)                       # Table I finger length
        kin = FingerKinematics(fg.link_lengths, fg.base_rotation, fg.base_position)
        tip, rotation = kin.forward(postures[f])
        origin, pad_axes = world.pad_frame(f)
        np.testing.assert_allclose(tip, origin, atol=1e-9)
        np.testing.assert_allclose(rotation @ np.array([0.0, 0.0, -1.0]), pad_axes[:, 2], atol=1e-9)


def test_pressing_the_wall_reads_the_same_force_on_the_ft_board_the_pad_and_the_tactile_image():
    world = HandWorld.packaged(physics_dt=0.001)
    world.place_object((0.12, 0.12, 0.05))
    origin, axes = world.pad_frame("thumb")
    world.place_wall(origin + (0.001 + world.wall_half_thickness()) * axes[:, 2], normal=-axes[:, 2])
    world.set_joint_torque("thumb_flex2", 0.1)                                    # curls toward the wall
    world.advance(0.6)
    normal = world.contact_normal_force("thumb")
    wrench = world.ft_wrench("ft_thumb")
    assert 0.3 < normal < 5.0
    assert wrench[2] == pytest.approx(normal, rel=0.02)                           # a push reads Fz > 0
    assert world.tactile_pressure("tactile_thumb").sum() * TAXEL_AREA_M2 == pytest.approx(normal, rel=1e-6)
    # the other fingers touch nothing
    assert world.contact_normal_force("index") == 0.0 and world.contact_normal_force("middle") == 0.0


def test_the_wrist_sensor_feels_the_held_weight_not_the_hand(hand):
    w = HandWorld.packaged(physics_dt=0.001)
    w.advance(0.3)
    np.testing.assert_allclose(w.ft_wrench("ft_wrist")[:3], 0.0, atol=1e-3)       # hand weight removed
    assert w.hand_geometry().hand_mass == pytest.approx(0.45 + 3 * (0.01 + 0.04 + 0.03 + 0.018 + 0.005))


def test_object_choices_cylinder_cube_and_added_mass():
    cylinder = HandWorld.packaged(physics_dt=0.001, object_mass=0.052)
    assert cylinder.object_mass == pytest.approx(0.052)
    assert cylinder.object_position()[2] == pytest.approx(0.05)
    heavy = HandWorld.packaged(physics_dt=0.001, object_mass=0.052, added_mass=0.3)
    assert heavy.object_mass == pytest.approx(0.352)
    cube = HandWorld.packaged(physics_dt=0.001, object_shape="cube", object_mass=0.1, object_friction=0.2)
    assert cube.object_position()[2] == pytest.approx(0.02) and cube.object_friction == pytest.approx(0.2)
    cube.advance(0.2)
    assert cube.object_position()[2] == pytest.approx(0.02, abs=1e-4)             # stands on the table
    with pytest.raises(ConfigError, match="object_shape"):
        HandWorld.packaged(object_shape="sphere")
    with pytest.raises(ConfigError, match="added_mass"):
        HandWorld.packaged(added_mass=-0.1)
    with pytest.raises(ConfigError, match="unknown world option"):
        HandWorld.packaged(wall=True)
    with pytest.raises(ConfigError, match="unknown world option"):
        World.reference(object_shape="cube")                                      # not a reference-rig option


def _arm_run(samples_every: float, velocity: float, duration: float, *, resample: bool = True):
    """Arm speeds (m/s, one per physics substep) while a host gives ramp samples every period."""
    w = HandWorld.packaged(physics_dt=0.001)
    speeds, t = [], 0.0
    while t < duration - 1e-12:
        if resample or t == 0.0:
            w.set_arm_target(velocity * t, velocity, 0.0)
        for _ in range(round(samples_every / 0.001)):
            w.step()
            speeds.append(w.arm_velocity())
        t += samples_every
    return w, np.array(speeds)


def test_the_arm_interpolates_between_the_hosts_samples():
    # A host giving one sample of an 8 mm/s ramp every 9 ms (the tactile lift's loop) must
    # move the hand smoothly: the set-point runs on between samples. Held as a staircase,
    # the 1e6 N/m servo jerked the hand every period and the pads slipped to mu N and back.
    w, speeds = _arm_run(0.009, 0.008, 0.4)
    steady = speeds[100:]                                     # after the start-up transient
    assert np.max(np.abs(steady - 0.008)) < 0.1 * 0.008
    assert w.arm_position() == pytest.approx(0.008 * w.time, abs=3e-5)


def test_the_arm_holds_when_the_samples_stop_and_forgets_its_plan_on_reset():
    from handbus.firmware_sim.world.hand_world import ARM_PLAN_HORIZON_S
    w, _ = _arm_run(0.009, 0.01, 0.3, resample=False)        # one sample, then nothing
    assert w.arm_position() == pytest.approx(0.01 * ARM_PLAN_HORIZON_S, abs=2e-5)
    assert abs(w.arm_velocity()) < 1e-4
    w.reset()
    w.advance(0.1)
    assert w.arm_position() == pytest.approx(0.0, abs=1e-5)


def test_the_arm_lifts_the_hand_and_missing_reference_parts_say_so(hand):
    w = HandWorld.packaged(physics_dt=0.001)
    w.set_arm_target(0.02)
    w.advance(0.3)
    assert w.arm_position() == pytest.approx(0.02, abs=1e-4)
    with pytest.raises(ConfigError, match="no ball-screw table"):
        w.set_table_target(0.0)
    with pytest.raises(ConfigError, match="no gripper motor"):
        w.set_motor_angle(1.0)
    with pytest.raises(ConfigError, match="unknown pad"):
        w.tactile_pressure("pad_left")
    with pytest.raises(ConfigError, match="ft_wrist"):
        w.ft_wrench("ft_left")
    with pytest.raises(ConfigError, match="not a finger joint"):
        w.joint_drive("arm_z")


def test_the_domed_pad_presses_a_patch_in_its_interior_centred_on_the_contact():
    # the wall pushed straight onto the dome: one contact at the apex, the image a disc of
    # taxels around the pad centre (a flat pad touched at its edge gave a half-clipped patch)
    world = HandWorld.packaged(physics_dt=0.001, pad_face="dome")
    assert world.model.geom("pad_thumb").type == mujoco.mjtGeom.mjGEOM_SPHERE
    world.place_object((0.12, 0.12, 0.05))
    origin, axes = world.pad_frame("thumb")
    world.place_wall(origin + (0.001 + world.wall_half_thickness()) * axes[:, 2], normal=-axes[:, 2])
    world.set_joint_torque("thumb_flex2", 0.1)
    world.advance(0.6)
    xy, fn, _ = world.pad_contacts("thumb")
    assert len(fn) == 1
    pressure = world.tactile_pressure("thumb")
    cop = centre_of_pressure(pressure)
    np.testing.assert_allclose(cop, xy[0], atol=0.3e-3)
    assert np.all(np.abs(cop) < 6e-3)                                   # well inside the taxels
    assert 4 <= np.count_nonzero(pressure) < 40


def test_dome_projection_keeps_the_force_and_moves_smoothly_with_the_contact():
    force = 2.0
    cops = []
    for y in np.linspace(-3e-3, 3e-3, 61):
        p = pressure_from_dome((0.0, y), force, dome_radius=0.02, compression=1e-3)
        assert p.sum() * TAXEL_AREA_M2 == pytest.approx(force, rel=1e-12)
        cops.append(centre_of_pressure(p)[1])
    steps = np.diff(cops)
    assert np.all(steps > 0.0)                              # follows the contact, no jumps back
    assert steps.max() < 3 * steps.mean()                  # and no jumps forward
    small = pressure_from_dome((0.0, 0.0), force, dome_radius=0.02, compression=0.2e-3)
    large = pressure_from_dome((0.0, 0.0), force, dome_radius=0.02, compression=2e-3)
    assert np.count_nonzero(small) < np.count_nonzero(large)    # pressed deeper, a wider patch
    assert not pressure_from_dome((0.0, 0.0), 0.0, dome_radius=0.02, compression=1e-3).any()


def test_partial_slip_factor_grows_from_one_to_one_and_a_half_toward_gross_slip():
    loads = np.linspace(0.0, 1.0, 101)
    factors = [partial_slip_factor(x) for x in loads]
    assert factors[0] == 1.0 and factors[-1] == pytest.approx(1.5)
    assert np.all(np.diff(factors) > 0.0)
    assert partial_slip_factor(2.0) == pytest.approx(1.5)       # sliding: held at the limit


def test_pad_face_option_is_checked():
    with pytest.raises(ConfigError, match="pad_face must be one of flat, dome"):
        HandWorld.packaged(physics_dt=0.001, pad_face="round")


@pytest.mark.parametrize("stiffness", [None, 1e4])
def test_pad_stiffness_option_sets_every_fingertip_layer_at_the_same_damping_ratio(stiffness):
    options = {} if stiffness is None else {"pad_stiffness": stiffness}
    world = HandWorld.packaged(physics_dt=0.0005, **options)
    k = 2000.0 if stiffness is None else stiffness
    for f in ("thumb", "index", "middle"):
        finger = world.grasp_geometry().fingers[f]
        assert finger.pad_stiffness == pytest.approx(k)
        assert finger.pad_damping == pytest.approx(5.0 * math.sqrt(k / 2000.0))
    # pressed against the wall, the layer gives force / k
    world.place_object((0.12, 0.12, 0.05))
    origin, axes = world.pad_frame("thumb")
    world.place_wall(origin + (0.001 + world.wall_half_thickness()) * axes[:, 2], normal=-axes[:, 2])
    world.set_joint_torque("thumb_flex2", 0.1)
    world.advance(0.6)
    force = world.contact_normal_force("thumb")
    assert 0.3 < force < 5.0
    assert abs(world.joint_position("thumb_tip")) == pytest.approx(force / k, rel=0.05)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), True, "stiff"])
def test_pad_stiffness_option_is_checked(bad):
    with pytest.raises(ConfigError, match="pad_stiffness must be a positive"):
        HandWorld.packaged(physics_dt=0.001, pad_stiffness=bad)
