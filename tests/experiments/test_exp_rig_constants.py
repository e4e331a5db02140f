"""The two-finger scenarios take the gripper's drive train from the rig file they open
(experiments/rig_constants.py), and only the contact angle from the emulated scene."""

from __future__ import annotations

import tomllib

import pytest

from handbus.experiments import grasp_under_slip as gus
from handbus.experiments.base import ExperimentError
from handbus.experiments.rig_constants import force_servo_plant, gripper_constants, reference_spec
from handbus.firmware_sim.assembly import build_world
from handbus.rig_catalog import packaged_rig
from handbus.rig_file import parse_rig


def _reference_with(gripper: dict | None):
    path = packaged_rig("reference")
    data = tomllib.loads(path.read_text())
    if gripper is None:
        del data["gripper"]
    else:
        data["gripper"] = {**data["gripper"], **gripper}
    return parse_rig(data, path)


def test_the_drive_train_is_the_rig_files_and_the_contact_angle_the_scenes():
    world = build_world(reference_spec())
    stiffer = _reference_with({"grasp_stiffness": 160.0, "finger_travel": 3.0e-4})
    c = gripper_constants(stiffer, world)
    assert (c.kx, c.k2) == (160.0, 3.0e-4)            # not the world's 80 N/rad, 2e-4 m/rad
    assert c.contact_angle == world.grasp_geometry().motor_angle_at_contact
    assert gripper_constants(stiffer).contact_angle is None      # no scene: unknown, as on hardware


def test_the_fig7_servo_is_designed_on_the_rig_files_plant():
    stiffer = _reference_with({"grasp_stiffness": 160.0})
    reference = gus.servo_for({}, spec=reference_spec())
    assert force_servo_plant().loop_gain == force_servo_plant(reference_spec()).loop_gain
    assert gus.servo_for({}, spec=stiffer).kp == pytest.approx(reference.kp / 2.0, rel=1e-9)   # twice the loop gain


def test_a_rig_without_a_gripper_table_is_refused_naming_it():
    bare = _reference_with(None)
    with pytest.raises(ExperimentError, match=r"no \[gripper\] table"):
        gripper_constants(bare)
    with pytest.raises(ExperimentError, match=r"no \[gripper\] table"):
        force_servo_plant(bare)
