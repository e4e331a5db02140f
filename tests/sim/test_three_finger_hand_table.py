"""The three-finger rig file's [hand] table (handbus/rig_hand.py) is the hand its model
simulates: the controllers build their kinematics from the table, the emulator from the
model, and the two must not drift apart."""

import numpy as np
import pytest

from handbus.controllers.catalog.paper3_hand_layout import finger_wirings, hand_layout
from handbus.firmware_sim.assembly import build_world
from handbus.rig_catalog import packaged_rig
from handbus.rig_file import load_rig


@pytest.fixture(scope="module")
def spec_and_model():
    spec = load_rig(packaged_rig("three_finger"))
    return spec, build_world(spec).hand_geometry()


def test_the_rig_files_hand_is_the_models(spec_and_model):
    spec, model = spec_and_model
    hand = spec.hand
    assert hand is not None
    np.testing.assert_allclose(hand.palm, model.wrist_position, atol=1e-9)
    assert set(hand.fingers) == set(model.fingers)
    for name, finger in hand.fingers.items():
        m = model.fingers[name]
        np.testing.assert_allclose(finger.base_position, m.base_position, atol=1e-9)
        np.testing.assert_allclose(finger.base_rotation, m.base_rotation, atol=1e-9)
        np.testing.assert_allclose(finger.link_lengths, m.link_lengths, atol=1e-9)
        np.testing.assert_allclose(finger.tip_p_sensor, m.tip_p_sensor, atol=1e-9)
        assert finger.pad_stiffness == pytest.approx(m.pad_stiffness)
        assert finger.pad_damping == pytest.approx(m.pad_damping)
    assert set(hand.joint_inertia) == set(model.joints)
    for joint, inertia in hand.joint_inertia.items():
        assert inertia == pytest.approx(model.joints[joint].joint_inertia, rel=1e-9)


def test_the_layout_from_the_rig_file_is_the_layout_from_the_model(spec_and_model):
    """Same contact frames, shares and fingertip positions whichever geometry feeds it."""
    spec, model = spec_and_model
    from_rig = hand_layout(spec.hand, spec.hand.palm)
    from_model = hand_layout(model, np.asarray(model.wrist_position, float))
    inertia = dict(spec.hand.joint_inertia)
    ones = {j: 1.0 for j in inertia}
    q = np.array([0.05, 0.3, 0.4, -0.6])
    for a, b in zip(finger_wirings(from_rig, inertia, ones), finger_wirings(from_model, inertia, ones)):
        assert a.share == pytest.approx(b.share)
        np.testing.assert_allclose(a.space.position(q), b.space.position(q), atol=1e-9)
