"""The packaged rigs' [gripper] tables (handbus/rig_gripper.py) against their emulated models:
what the gripper's force controllers are designed on is what the emulator builds, and a
rig file that gets the table wrong says what to fix."""

from __future__ import annotations

import pytest

from handbus.controllers.laws.force_servo import EQ7_LAG_TAU, REFERENCE_RIG_PLANT
from handbus.errors import ConfigError
from handbus.firmware_sim.assembly import build_world
from handbus.rig_binding import gripper_properties
from handbus.rig_file import load_rig, parse_rig


@pytest.mark.parametrize("rig", ["reference", "handover"])
def test_the_gripper_table_is_the_models_drive_train(rig):
    spec = load_rig(rig)
    g = build_world(spec).grasp_geometry()
    table = spec.gripper
    assert table.finger_travel == pytest.approx(g.k2, rel=1e-9)
    assert table.grasp_stiffness == pytest.approx(g.Kx, rel=1e-9)
    assert table.motor_inertia == pytest.approx(g.J, rel=1e-9)
    assert table.motor_damping == pytest.approx(g.B, rel=1e-9)
    assert table.velocity_lag == pytest.approx(EQ7_LAG_TAU, rel=1e-6)      # the amp's eq. 7 loop
    plant = gripper_properties(spec)["force_servo_plant"]
    assert plant.loop_gain == pytest.approx(REFERENCE_RIG_PLANT.loop_gain, rel=1e-9)


def test_a_wrong_gripper_table_is_refused_saying_what_to_fix(tmp_path):
    import tomllib
    from handbus.rig_catalog import packaged_rig
    path = packaged_rig("reference")
    data = tomllib.loads(path.read_text())
    for change, message in ((("grasp_stiffness", -80.0), r"grasp_stiffness must be a positive number \(N/rad\), not -80"),
                            (("velocity_lag", None), r"\[gripper\] needs velocity_lag \(s\)"),
                            (("stiffness", 80.0), "stiffness")):
        gripper = dict(data["gripper"])
        key, value = change
        if value is None:
            del gripper[key]
        else:
            gripper[key] = value
        with pytest.raises(ConfigError, match=message):
            parse_rig({**data, "gripper": gripper}, path)
