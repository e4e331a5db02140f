"""Third paper, eqs. 5-7: finger kinematics, Jacobian transpose and contact-frame transforms."""

import numpy as np
import pytest

from handbus.controllers.laws.paper3_kinematics import (ContactSpace, FingerKinematics, rot_x, rot_y,
                                                rot_z, rotation_vector, wrench_transform)

FINGER = FingerKinematics()
POSTURES = [np.array([0.0, 0.3, 0.5, 0.4]), np.array([0.25, -0.2, 0.9, 0.1]),
            np.array([-0.4, 1.1, 0.2, 0.7])]


def test_straight_finger_points_along_x_with_table_i_length():
    p, rotation = FINGER.forward(np.zeros(4))
    assert p == pytest.approx([0.162, 0.0, 0.0])
    assert rotation == pytest.approx(np.eye(3))


def test_flexion_curls_towards_the_palm_and_abduction_turns_about_z():
    # q1 = 90 deg: the whole finger points down -z
    p, _ = FINGER.forward([0.0, np.pi / 2, 0.0, 0.0])
    assert p == pytest.approx([0.0, 0.0, -0.162], abs=1e-12)
    p, _ = FINGER.forward([np.pi / 2, 0.0, 0.0, 0.0])
    assert p == pytest.approx([0.0, 0.162, 0.0], abs=1e-12)
    # distal joint alone: the last 42 mm turn
    p, _ = FINGER.forward([0.0, 0.0, 0.0, np.pi / 2])
    assert p == pytest.approx([0.120, 0.0, -0.042], abs=1e-12)


@pytest.mark.parametrize("q", POSTURES)
def test_jacobian_matches_finite_differences(q):
    jac = FINGER.jacobian(q)
    h = 1e-6
    p0, r0 = FINGER.forward(q)
    for j in range(4):
        dq = np.zeros(4)
        dq[j] = h
        p_plus, r_plus = FINGER.forward(q + dq)
        p_minus, r_minus = FINGER.forward(q - dq)
        assert jac[:3, j] == pytest.approx((p_plus - p_minus) / (2 * h), abs=1e-8)
        omega = (rotation_vector(r_plus @ r0.T) - rotation_vector(r_minus @ r0.T)) / (2 * h)
        assert jac[3:, j] == pytest.approx(omega, abs=1e-7)


def test_mounted_finger_base_frame_enters_forward_and_jacobian():
    base_rotation, base_position = rot_x(0.4) @ rot_z(-0.3), np.array([0.01, -0.02, 0.05])
    mounted = FingerKinematics(base_rotation=base_rotation, base_position=base_position)
    q = POSTURES[1]
    p, rotation = mounted.forward(q)
    p_local, rotation_local = FINGER.forward(q)
    assert p == pytest.approx(base_position + base_rotation @ p_local)
    assert rotation == pytest.approx(base_rotation @ rotation_local)
    assert mounted.jacobian(q)[:3] == pytest.approx(base_rotation @ FINGER.jacobian(q)[:3])


def test_eq5_jacobian_transpose_by_hand():
    # Straight finger, tip at (0.162, 0, 0); F_ref = (f_x, f_y, f_z, m_y) = (0, 0.5, 1, 0).
    # tau_0 = (z x tip) . f = 0.162 * 0.5; flexion axes y through x = 0, 0.065, 0.120:
    # (y x r) . f_z = -r_x f_z -> tau = (0.081, -0.162, -0.097, -0.042) N m.
    space = ContactSpace(FINGER, nominal_inertia=[1e-3, 2e-3, 1e-3, 5e-4], components=(0, 1, 2, 4))
    tau = space.joint_torque(np.zeros(4), [0.0, 0.5, 1.0, 0.0])
    assert tau == pytest.approx([0.081, -0.162, -0.097, -0.042])
    acc = space.acceleration_reference(np.zeros(4), [0.0, 0.5, 1.0, 0.0])
    assert acc == pytest.approx([81.0, -81.0, -97.0, -84.0])


def test_eq5_is_defined_at_the_straight_singular_posture():
    # Straight finger: no joint moves the tip along x (singular), yet the force maps fine.
    space = ContactSpace(FINGER, nominal_inertia=1e-3)
    acc = space.acceleration_reference(np.zeros(4), [1.0, 0.0, 0.0, 0.0])
    assert np.all(np.isfinite(acc)) and acc == pytest.approx(np.zeros(4))


def test_weakest_lever_vanishes_at_the_straight_finger_and_grows_as_it_bends():
    space = ContactSpace(FINGER, nominal_inertia=1e-3)
    assert space.weakest_lever(np.zeros(4)) == pytest.approx(0.0, abs=1e-12)     # x is lost
    bent = [space.weakest_lever(np.array([0.0, 0.3, q2, -0.3 - q2])) for q2 in (0.0, 0.1, 0.3, 0.6)]
    assert bent[0] < 1e-6 and bent[1] > 1e-3 and bent == sorted(bent)
    with pytest.raises(ValueError, match="moment_arm"):
        space.weakest_lever(POSTURES[0], moment_arm=0.0)


def test_eq5_power_balance_joint_torque_matches_contact_work():
    # tau . q_dot = W . twist for any posture: the transpose is the dual of the Jacobian.
    base_R_cnt = rot_y(0.3) @ rot_z(0.7)
    space = ContactSpace(FINGER, nominal_inertia=1e-3, base_R_cnt=base_R_cnt, components=(0, 1, 2, 4))
    rng = np.random.default_rng(3)
    for q in POSTURES:
        q_dot = rng.normal(size=4)
        force = rng.normal(size=4)
        full = np.zeros(6)
        full[[0, 1, 2, 4]] = force
        twist_cnt = np.concatenate([base_R_cnt.T @ (FINGER.jacobian(q) @ q_dot)[:3],
                                    base_R_cnt.T @ (FINGER.jacobian(q) @ q_dot)[3:]])
        assert space.joint_torque(q, force) @ q_dot == pytest.approx(full @ twist_cnt)


def test_eq6_sensor_offset_moves_the_moment_to_the_fingertip():
    # Sensor 10 mm behind the tip along the tip x axis, reading 1 N along z, no moment:
    # about the tip the moment is r x f = (-0.01, 0, 0) x (0, 0, 1) = (0, 0.01, 0).
    space = ContactSpace(FINGER, nominal_inertia=1e-3, tip_p_sensor=[-0.01, 0.0, 0.0],
                         components=(0, 1, 2, 4))
    assert space.force(np.zeros(4), [0, 0, 1.0, 0, 0, 0]) == pytest.approx([0, 0, 1.0, 0.01])
    # and turned with the fingertip: distal joint at 90 deg, tip x points down -z
    f = space.force([0.0, 0.0, 0.0, np.pi / 2], [1.0, 0, 0, 0, 0, 0])
    assert f == pytest.approx([0, 0, -1.0, 0], abs=1e-12)


def test_wrench_transform_by_hand():
    w = wrench_transform(rot_z(np.pi / 2), [0.0, 0.1, 0.0]) @ np.array([1.0, 0, 0, 0, 0, 0.2])
    # f = Rz(90) (1,0,0) = (0,1,0); m = Rz m_B + (0,0.1,0) x (0,1,0) = (0,0,0.2)
    assert w == pytest.approx([0, 1.0, 0, 0, 0, 0.2], abs=1e-12)


def test_eq7_position_and_velocity_in_the_contact_frame():
    # CNT turned +90 deg about z at (0.1, 0, 0): base x is CNT -y.
    space = ContactSpace(FINGER, nominal_inertia=1e-3, base_R_cnt=rot_z(np.pi / 2),
                         base_p_cnt=[0.1, 0.0, 0.0], components=(0, 1, 2, 5))
    p = space.position(np.zeros(4))
    assert p == pytest.approx([0.0, -0.062, 0.0, -np.pi / 2], abs=1e-12)
    # abduction rate 1 rad/s: tip moves along base +y = CNT +x at 0.162 m/s, turning +z
    v = space.velocity(np.zeros(4), [1.0, 0, 0, 0])
    assert v == pytest.approx([0.162, 0.0, 0.0, 1.0], abs=1e-12)
    position, velocity, force = space.update(np.zeros(4), [1.0, 0, 0, 0], np.zeros(6), 1e-3)
    assert position == pytest.approx(p) and velocity == pytest.approx(v) and force == pytest.approx(0)


def test_contact_position_rate_is_the_contact_velocity_around_the_reference():
    # A CNT frame far from the fingertip's orientation (the grasp axis down), reference set
    # at the present posture: d P_CNT / dt = P_dot_CNT for every selected component.
    base_R_cnt = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    space = ContactSpace(FINGER, nominal_inertia=1e-3, base_R_cnt=base_R_cnt, components=(0, 1, 2, 5))
    q = POSTURES[0]
    space.reset(q)
    assert space.position(q)[3] == pytest.approx(0.0, abs=1e-12)
    q_dot = np.array([0.0, 0.4, -0.3, 0.8])
    h = 1e-6
    rate = (space.position(q + h * q_dot) - space.position(q - h * q_dot)) / (2 * h)
    assert rate == pytest.approx(space.velocity(q, q_dot), abs=1e-7)


def test_rotation_vector_round_trips():
    for axis, angle in [((1, 0, 0), 0.3), ((0, 1, 1), 2.0), ((1, 2, 3), 3.1)]:
        axis = np.array(axis, float) / np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rotation = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
        assert rotation_vector(rotation) == pytest.approx(axis * angle, abs=1e-6)


@pytest.mark.parametrize("make, name", [
    (lambda: FingerKinematics(link_lengths=(0.06, -0.05, 0.04)), "link_lengths"),
    (lambda: FingerKinematics(link_lengths=(0.06, float("nan"), 0.04)), "link_lengths"),
    (lambda: ContactSpace(FINGER, nominal_inertia=0.0), "nominal_inertia"),
    (lambda: ContactSpace(FINGER, nominal_inertia=1e-3, components=(0, 1, 1, 2)), "components"),
    (lambda: ContactSpace(FINGER, nominal_inertia=1e-3, base_R_cnt=2 * np.eye(3)), "base_R_cnt"),
])
def test_bad_parameters_are_named(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def test_bad_joint_vector_is_named():
    with pytest.raises(ValueError, match="q"):
        FINGER.forward([0.0, 0.0, 0.0])
