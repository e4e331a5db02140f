"""The controller catalog: entries bind to a rig by its device roles, refuse a rig without
them (naming the role), check their parameters and their stability before anything runs,
and the built controllers run in a ControlLoop over the rig's declared devices."""

from __future__ import annotations

import numpy as np
import pytest

from handbus.controllers.catalog import CATALOG, GRASP_CONTROLLERS, DeviceRoles, MissingRoleError, UnstableError, servable
from handbus.controllers.catalog.roles import RoleError
from handbus.controllers.catalog.tactile_slip import TaxelLayout
from handbus.controllers.runtime import declaration_of
from handbus.rig_binding import gripper_properties
from handbus.rig_catalog import packaged_rig
from handbus.rig_file import load_rig

REFERENCE = load_rig(packaged_rig("reference"))
THREE_FINGER = load_rig(packaged_rig("three_finger"))
LAYOUT = TaxelLayout(np.array([[0, 0], [0, 1], [1, 0], [1, 1]]), np.array([[0.0, 0.0], [0.003, 0.0], [0.0, 0.003],
                                                                          [0.003, 0.003]]), (2, 2), 9e-6)


def reference_roles() -> DeviceRoles:
    return DeviceRoles.from_rig(REFERENCE, properties={"taxel_layout": LAYOUT, **gripper_properties(REFERENCE)})


def test_the_reference_rig_file_names_the_gripper_and_the_fingertips_by_role():
    roles = reference_roles()
    assert roles.of("gripper") == ("gripper",)
    assert roles.of("finger_ft") == ("ft_left", "ft_right")
    assert roles.of("finger_tactile") == ("tactile_left", "tactile_right")
    # all but the three-finger hand's
    assert set(servable(roles)) == set(CATALOG) - {"tactile_adaptive_hand", "force_position_finger", "finger_press"}


def test_every_entry_builds_on_the_reference_rig_declaring_only_its_roles_devices():
    roles = reference_roles()
    for name, entry in CATALOG.items():
        if name in ("tactile_adaptive_hand", "force_position_finger", "finger_press"):     # the three-finger hand's
            continue
        controller = entry.build(roles, {}, 0.002)
        decl = declaration_of(controller)
        allowed = {d for use in entry.roles for d in roles.of(use.role)}
        assert decl.devices <= allowed, (name, decl.devices, allowed)
        written = {d for use in entry.roles if use.writes for d in roles.of(use.role)}
        assert set(decl.writes) == written, name
        description = entry.describe(roles)
        assert description["servable"] and description["paper"] and description["params"] is not None


def test_a_rig_without_a_gripper_is_refused_naming_the_missing_role():
    roles = DeviceRoles.from_rig(THREE_FINGER)
    for name in GRASP_CONTROLLERS:
        if not any(use.role == "gripper" for use in CATALOG[name].roles):
            continue
        with pytest.raises(MissingRoleError, match="role 'gripper'"):
            CATALOG[name].build(roles, {}, 0.002)
    assert "role 'gripper'" in CATALOG["slip_grasp"].describe(roles)["missing"][0]


def test_a_role_on_a_node_of_the_wrong_kind_is_refused():
    bad = REFERENCE.nodes[2]    # ft_left
    spec = type(REFERENCE)(**{**REFERENCE.__dict__, "nodes": [
        n if n is not bad else type(n)(**{**n.__dict__, "role": "gripper"}) for n in REFERENCE.nodes]})
    with pytest.raises(RoleError, match="ft_left.*cannot play role 'gripper'"):
        DeviceRoles.from_rig(spec)


def test_parameters_are_checked_against_their_specs():
    roles = reference_roles()
    with pytest.raises(ValueError, match=r"force = 50 N is outside \[0.05, 10\] N"):
        CATALOG["force_servo"].build(roles, {"force": 50.0}, 0.002)
    with pytest.raises(ValueError, match="no parameter 'forse'.*force"):
        CATALOG["force_servo"].build(roles, {"forse": 1.0}, 0.002)


def test_unstable_gains_are_refused_before_anything_runs():
    with pytest.raises(UnstableError, match="slip_grasp.*not stable"):
        CATALOG["slip_grasp"].build(reference_roles(), {"kp": 90.0, "ki": 9e4}, 0.002)


def test_the_gripper_controllers_need_the_rig_files_drive_train_and_use_it():
    # without [gripper] in the rig file: refused, naming the property, before anything runs
    import dataclasses
    bare = DeviceRoles.from_rig(dataclasses.replace(REFERENCE, gripper=None), properties={"taxel_layout": LAYOUT})
    for name in ("force_servo", "slip_grasp", "handover_giver", "tactile_slip"):
        with pytest.raises(MissingRoleError, match="rig property 'force_servo_plant'"):
            CATALOG[name].build(bare, {}, 0.002)
    with pytest.raises(MissingRoleError, match="rig property 'gripper_constants'"):
        CATALOG["pid_grasp"].build(bare, {}, 0.002)
    # a stiffer gripper in the rig file: the servo's critically damped gains follow it
    stiff = dataclasses.replace(REFERENCE, gripper=dataclasses.replace(REFERENCE.gripper, grasp_stiffness=160.0))
    stiff_roles = DeviceRoles.from_rig(stiff, properties={"taxel_layout": LAYOUT, **gripper_properties(stiff)})
    soft = CATALOG["force_servo"].build(reference_roles(), {}, 0.002)
    hard = CATALOG["force_servo"].build(stiff_roles, {}, 0.002)
    assert hard.plant.kx == pytest.approx(2 * soft.plant.kx)
    assert hard.servo.kp == pytest.approx(soft.servo.kp / 2)
    assert CATALOG["pid_grasp"].build(stiff_roles, {}, 0.002).constants.kx == 160.0


def test_the_tactile_contender_needs_the_taxel_layout_from_whoever_binds_the_rig():
    with pytest.raises(MissingRoleError, match="rig property 'taxel_layout'"):
        CATALOG["tactile_slip"].build(DeviceRoles.from_rig(REFERENCE), {}, 0.002)


class _Drive:
    """A brought-up servo amp as rig_binding reads it: its 0x6091 gear and its torque limit."""

    def __init__(self, name, gear=100):
        self.name = name
        self.factors = {"gear_motor_revolutions": gear, "gear_shaft_revolutions": 1}
        self.limits = type("Limits", (), {"torque_limit": staticmethod(lambda: 0.01)})()


def test_the_three_finger_hand_serves_the_tactile_adaptive_hand_once_its_drives_are_bound():
    from handbus.rig_binding import bound_roles

    roles = bound_roles(THREE_FINGER)             # before bring-up: no drive trains yet
    assert len(roles.of("finger_joint")) == 12 and roles.of("wrist_ft") == ("ft_wrist",)
    missing = CATALOG["tactile_adaptive_hand"].missing(roles)
    assert [m.split("'")[1] for m in missing] == ["finger_wirings", "hand_layout"], missing
    drives = {name: _Drive(name) for name in roles.of("finger_joint")}
    roles = bound_roles(THREE_FINGER, drives)
    assert "tactile_adaptive_hand" in servable(roles)
    wirings = roles.properties["finger_wirings"]
    assert [w.name for w in wirings] == ["thumb", "index", "middle"]
    assert wirings[0].reduction == (100.0,) * 4 and wirings[0].torque_limit == pytest.approx((1.0,) * 4)
    procedure = CATALOG["tactile_adaptive_hand"].build(roles, {}, THREE_FINGER.clock.period_s)
    decl = declaration_of(procedure)
    assert decl.name == "tactile_adaptive_hand" and len(decl.writes) == 12
    assert set(decl.reads) >= {"ft_thumb", "tactile_thumb"} and procedure.phase == "approach"
    # an object the fingers cannot reach round, and a half-chosen law, are refused before anything runs
    with pytest.raises(ValueError, match="out of the fingers' reach"):
        CATALOG["tactile_adaptive_hand"].build(roles, {"object_radius": 0.06}, THREE_FINGER.clock.period_s)
    with pytest.raises(ValueError, match="law must be a whole number"):
        CATALOG["tactile_adaptive_hand"].build(roles, {"law": 0.5}, THREE_FINGER.clock.period_s)


def test_force_servo_starts_bumpless_from_the_handed_over_command():
    roles = reference_roles()
    ctl = CATALOG["force_servo"].build(roles, {"force": 2.0}, 0.002)
    wrench = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    measured = {"ft_left": {"wrench": wrench}, "ft_right": {"wrench": wrench}}
    ctl.on_activate(measured, {"gripper": 1.5})
    # at the target: the first command continues the one handed over
    assert ctl.update(measured, 0.002)["gripper"] == pytest.approx(1.5, abs=1e-6)


def test_a_rig_file_role_must_be_a_name(tmp_path):
    from handbus.errors import ConfigError
    text = packaged_rig("reference").read_text().replace('role = "finger_ft"', 'role = "finger ft"', 1)
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ConfigError, match="node 'ft_left': role must be a name"):
        load_rig(tmp_path / "bad.toml")


def test_the_force_position_finger_binds_to_the_three_finger_hand_with_its_data_sheet_and_checks_its_loop():
    from handbus.controllers.catalog.paper3_force_position import START_POSTURE, FingerSetup
    from handbus.firmware_sim.world.hand_world import HandWorld

    setup = FingerSetup.of(HandWorld.packaged(physics_dt=0.001))
    q = np.asarray(START_POSTURE)
    frame = {"q": q, "base_R_cnt": setup.contact_frame(q), "base_p_cnt": setup.kinematics().forward(q)[0],
             "ft": "ft_thumb"}
    roles = DeviceRoles.from_rig(THREE_FINGER, properties={"finger_setup": setup, "contact_frame": frame})
    entry = CATALOG["force_position_finger"]
    ctl = entry.build(roles, {}, THREE_FINGER.clock.period_s)
    decl = declaration_of(ctl)
    assert set(decl.writes) == set(setup.joints) and all(c == "torque" for c in decl.writes.values())
    assert "ft_thumb" in decl.reads
    # a pad ten times stiffer than the layer is unstable at the rig's 9 ms: refused
    stiff = FingerSetup(**{**setup.__dict__, "pad_stiffness": 10 * setup.pad_stiffness})
    stiff_roles = DeviceRoles.from_rig(THREE_FINGER, properties={"finger_setup": stiff, "contact_frame": frame})
    with pytest.raises(UnstableError, match="force_position_finger"):
        entry.build(stiff_roles, {}, THREE_FINGER.clock.period_s)


def test_the_finger_press_binds_one_finger_of_the_hand_from_the_rig_file_and_its_drives():
    from handbus.rig_binding import bound_roles

    assert "finger_setups" in CATALOG["finger_press"].missing(bound_roles(THREE_FINGER))[0]
    roles = bound_roles(THREE_FINGER, {name: _Drive(name) for name in DeviceRoles.from_rig(THREE_FINGER).of("finger_joint")})
    press = CATALOG["finger_press"].build(roles, {"finger": 1.0, "g_dis": 30.0}, THREE_FINGER.clock.period_s)
    decl = declaration_of(press)
    assert set(decl.writes) == {"index_abd", "index_flex1", "index_flex2", "index_flex3"}
    assert "ft_index" in decl.reads and press.phase == "posture"
    assert press.setup.gear_ratios.tolist() == [100.0] * 4
    with pytest.raises(ValueError, match=r"finger must be 0 \(thumb\), 1 \(index\) or 2 \(middle\)"):
        CATALOG["finger_press"].build(roles, {"finger": 0.5}, THREE_FINGER.clock.period_s)
