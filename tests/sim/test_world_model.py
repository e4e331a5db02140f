"""World construction, validation, naming, time grid and pre-step hooks (no physics asserts)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from handbus.firmware_sim.world import World
from handbus.errors import ConfigError

MODEL = Path(__file__).resolve().parents[2] / "src" / "handbus" / "firmware_sim" / "models" / "reference_rig.xml"


def test_reference_model_loads_with_defaults():
    w = World.reference()
    assert w.physics_dt == pytest.approx(0.0005)
    assert w.time == 0.0
    assert w.object_mass == pytest.approx(0.2)
    assert w.object_friction == pytest.approx(0.4)
    # the object stands on the table between the open fingertips
    obj = w.object_position()
    left, right = w.fingertip_position("left"), w.fingertip_position("right")
    assert left[0] < obj[0] - 0.025 < obj[0] + 0.025 < right[0]
    assert w.contact_normal_force("left") == 0.0 and w.contact_normal_force("right") == 0.0


def test_from_file_sets_parameters():
    w = World.from_file(MODEL, physics_dt=0.00025, object_mass=0.35, object_friction=0.47, seed=3)
    assert w.physics_dt == pytest.approx(0.00025)
    assert w.object_mass == pytest.approx(0.35)
    assert w.object_friction == pytest.approx(0.47)
    assert w.min_grasp_force() == pytest.approx(0.35 * 9.81 / (2 * 0.47))
    # wider than the paper's range for tests
    w = World.reference(object_mass=1.5, object_friction=1.2, object_size=(0.03, 0.04, 0.06))
    assert w.object_mass == pytest.approx(1.5)
    assert w.object_position()[2] == pytest.approx(0.03)  # resized object still stands on the table
    g = w.grasp_geometry()
    assert g.motor_angle_at_contact == pytest.approx((0.030 - 0.015) / g.k2)


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"object_mass": 0.0}, "object_mass"),
        ({"object_mass": -0.2}, "object_mass"),
        ({"object_mass": math.nan}, "object_mass"),
        ({"object_mass": True}, "object_mass"),
        ({"object_friction": 0.0}, "object_friction"),
        ({"object_friction": math.nan}, "object_friction"),
        ({"object_friction": "0.4"}, "object_friction"),
        ({"physics_dt": 0.0}, "physics_dt"),
        ({"physics_dt": math.inf}, "physics_dt"),
        ({"object_size": (0.05, 0.05)}, "object_size"),
        ({"object_size": (0.05, -0.05, 0.08)}, "object_size[1]"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_bad_parameters_raise_config_error_naming_them(kw, word):
    with pytest.raises(ConfigError) as e:
        World.from_file(MODEL, **kw)
    assert word in str(e.value)
    assert "reference_rig.xml" in str(e.value)


def test_missing_and_broken_files(tmp_path):
    missing = tmp_path / "nope.xml"
    with pytest.raises(ConfigError, match="nope.xml"):
        World.from_file(missing)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ConfigError, match="broken.xml"):
        World.from_file(broken)
    # a valid MJCF that is not a reference rig names what is missing
    other = tmp_path / "other.xml"
    other.write_text(
        '<mujoco><worldbody><body name="object"><freejoint/>'
        '<geom name="object" type="box" size="0.01 0.01 0.01"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ConfigError, match="joint 'motor'"):
        World.from_file(other)


def test_inconsistent_drive_constants_are_rejected(tmp_path):
    text = MODEL.read_text().replace('name="handbus_gear_ratio" data="50"', 'name="handbus_gear_ratio" data="100"')
    bad = tmp_path / "rig.xml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="polycoef"):
        World.from_file(bad)


def test_unknown_names_raise_config_error():
    w = World.reference()
    with pytest.raises(ConfigError, match="no_such_joint"):
        w.joint_position("no_such_joint")
    with pytest.raises(ConfigError, match="middle"):
        w.ft_wrench("ft_middle")
    with pytest.raises(ConfigError):
        w.tactile_pressure("pad_thumb")


def test_typed_accessors():
    w = World.reference()
    assert isinstance(w.joint_position("motor"), float)
    assert isinstance(w.joint_velocity("finger_left"), float)
    assert w.joint_position("object").shape == (7,)
    assert w.joint_velocity("object").shape == (6,)
    assert w.ft_wrench("ft_left").shape == (6,)
    assert w.tactile_pressure("pad_right").shape == (86,)
    assert w.object_slip("left").shape == (2,)
    w.set_joint_torque("motor", 1e-3)
    assert w.joint_torque("motor") == 1e-3
    w.set_joint_torque("table_z", 0.5)  # a joint without its own motor: qfrc_applied
    assert w.joint_torque("table_z") == 0.5
    with pytest.raises(ValueError):
        w.set_joint_torque("motor", math.nan)


def test_grasp_geometry_is_consistent():
    g = World.reference().grasp_geometry()
    assert g.k2 == pytest.approx(g.pinion_radius / g.gear_ratio)
    assert g.B / g.J == pytest.approx(119.2, rel=1e-4)  # eq. 7: (B + Kp)/J = 218.36, Kp/J = 99.16
    assert 1e-5 <= g.J <= 1e-4
    assert g.grasp_force_from_torque(g.rated_torque) == pytest.approx(g.rated_grasp_force)
    assert g.Kx == pytest.approx(80.0)
    assert g.fingertip_mass <= 0.01


def test_time_grid_is_exact_and_advance_does_not_drift():
    w = World.reference()
    dt = w.physics_dt
    total = 0
    for _ in range(388):  # ten seconds of tactile frames at 38.8 Hz
        total += w.advance(1 / 38.8)
    assert total == w.substeps == round(10.0 / dt)
    assert w.time == pytest.approx(10.0, abs=1e-12)
    assert w.data.time == pytest.approx(w.time, abs=1e-12)
    w.step(3)
    assert w.substeps == round(10.0 / dt) + 3
    assert w.advance(0.0) == 0
    assert w.advance(0.4 * dt) == 0  # below half a substep: nothing yet ...
    assert w.advance(0.4 * dt) == 1  # ... but it is not lost
    with pytest.raises(ValueError):
        w.advance(-1.0)
    with pytest.raises(ValueError):
        w.step(-1)


def test_pre_step_hook_runs_before_every_substep():
    w = World.reference()
    seen = []

    def hook(world, dt):
        assert world is w
        seen.append((world.time, dt, world.substeps))

    w.add_pre_step(hook)
    w.step(5)
    w.advance(0.002)
    assert len(seen) == 9
    assert [s[2] for s in seen] == list(range(9))
    assert all(s[1] == w.physics_dt for s in seen)
    assert seen[-1][0] == pytest.approx(8 * w.physics_dt)
    w.remove_pre_step(hook)
    w.step(2)
    assert len(seen) == 9


def test_reset_restores_initial_state_and_keeps_hooks():
    w = World.reference()
    calls = []
    w.add_pre_step(lambda world, dt: calls.append(dt))
    p0 = w.object_position()
    w.set_joint_torque("motor", 0.02)
    w.set_table_target(-0.01)
    w.advance(0.2)
    assert w.joint_position("motor") != 0.0
    w.reset()
    assert w.time == 0.0 and w.substeps == 0
    assert w.joint_position("motor") == 0.0
    assert w.joint_torque("motor") == 0.0
    np.testing.assert_allclose(w.object_position(), p0)
    n = len(calls)
    w.step(1)
    assert len(calls) == n + 1


def test_reading_state_does_not_change_the_trajectory():
    def run(read: bool) -> np.ndarray:
        w = World.reference()
        g = w.grasp_geometry()
        w.set_motor_angle(g.motor_angle_at_contact)
        w.set_joint_torque("motor", g.torque_for_grasp_force(4.0))
        for k in range(400):
            w.step(1)
            if read and k % 3 == 0:
                w.ft_wrench("ft_left")
                w.tactile_pressure("pad_right")
                w.object_slip("left")
        return w.data.qpos.copy()

    np.testing.assert_array_equal(run(False), run(True))


def test_seeded_rng_is_reproducible():
    a, b = World.reference(seed=7), World.reference(seed=7)
    assert a.rng.normal() == b.rng.normal()
    a.reset()
    assert a.rng.normal() == World.reference(seed=7).rng.normal()
