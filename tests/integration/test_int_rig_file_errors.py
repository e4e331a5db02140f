"""A rig file with one thing wrong: every mistake is a ConfigError naming the file, the
node and the key, through load_rig, the emulator's assembly and the hand-sim command."""

from __future__ import annotations

import subprocess
import sys

import can
import pytest

from handbus.firmware_sim.assembly import build_emulated_rig, build_world
from handbus.errors import ConfigError
from handbus.rig_file import NODE_KINDS, load_rig
from int_fixtures import REFERENCE_RIG, edited, node_entry, reference_data, write_rig


def load_broken(tmp_path, edit) -> str:
    """Write the reference rig with ``edit`` applied, load it, return the error message."""
    path = write_rig(tmp_path, edited(reference_data(), edit))
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    message = str(info.value)
    assert str(path) in message, "the message must name the file"
    return message


def test_the_unedited_copy_loads(tmp_path):
    # The helpers themselves must not break the file, or every test below proves nothing.
    spec = load_rig(write_rig(tmp_path, reference_data()))
    assert [n.name for n in spec.nodes] == [n.name for n in load_rig(REFERENCE_RIG).nodes]
    assert spec.calibration_dir == load_rig(REFERENCE_RIG).calibration_dir


def test_unknown_node_kind_lists_the_known_kinds(tmp_path):
    message = load_broken(tmp_path, lambda d: node_entry(d, "table").update(kind="linear_stage"))
    assert "node 'table'" in message and "'linear_stage'" in message
    for kind in NODE_KINDS:
        assert kind in message


def test_duplicate_node_id_names_both_nodes(tmp_path):
    message = load_broken(tmp_path, lambda d: node_entry(d, "ft_right").update(node_id=3))
    assert "duplicate node id 3" in message
    assert "'ft_left'" in message and "'ft_right'" in message


def test_duplicate_node_name(tmp_path):
    def edit(d):
        node_entry(d, "tactile_right")["name"] = "tactile_left"
    message = load_broken(tmp_path, edit)
    assert "duplicate node name 'tactile_left'" in message


def test_missing_bus_table(tmp_path):
    message = load_broken(tmp_path, lambda d: d.pop("bus"))
    assert "[bus]" in message and "required" in message


def test_missing_node_id(tmp_path):
    message = load_broken(tmp_path, lambda d: node_entry(d, "gripper").pop("node_id"))
    assert "node 'gripper'" in message and "'node_id' is required" in message


@pytest.mark.parametrize("name, node_id, limit", [("ft_left", 32, 31), ("tactile_left", 0, 31),
                                                  ("gripper", 128, 127)])
def test_node_id_out_of_range_for_its_kind(tmp_path, name, node_id, limit):
    message = load_broken(tmp_path, lambda d: node_entry(d, name).update(node_id=node_id))
    assert f"node '{name}'" in message and "node_id" in message
    assert f"1..{limit}" in message and str(node_id) in message


def test_unknown_node_key_names_the_typo_and_the_known_keys(tmp_path):
    def edit(d):
        node_entry(d, "gripper")["watchdg_ms"] = node_entry(d, "gripper").pop("watchdog_ms")
    message = load_broken(tmp_path, edit)
    assert "node 'gripper'" in message and "watchdg_ms" in message and "watchdog_ms" in message


def test_unknown_top_level_table(tmp_path):
    message = load_broken(tmp_path, lambda d: d.update(clokc=d.pop("clock")))
    assert "clokc" in message and "clock" in message


@pytest.mark.parametrize("table, typo, known", [("clock", "perod_s", "period_s"),
                                                ("rig", "calibraton_dir", "calibration_dir"),
                                                ("sim", "object_mas", "object_mass")])
def test_unknown_key_in_a_table_is_not_silently_ignored(tmp_path, table, typo, known):
    def edit(d):
        d[table][typo] = d[table].pop(known)
    message = load_broken(tmp_path, edit)
    assert f"[{table}]" in message and typo in message and known in message


@pytest.mark.parametrize("table", ["clock", "rig", "sim"])
def test_a_table_that_is_not_a_table(tmp_path, table):
    message = load_broken(tmp_path, lambda d: d.update({table: "lock-step"}))
    assert f"[{table}]" in message and "table" in message


def test_not_valid_toml(tmp_path):
    path = write_rig(tmp_path, REFERENCE_RIG.read_text() + "\n[[nodes]\nname = 'x'\n")
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    assert str(path) in str(info.value) and "not valid TOML" in str(info.value)


def test_rig_file_not_found(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_rig(tmp_path / "nosuch.toml")
    assert "rig file not found" in str(info.value) and "nosuch.toml" in str(info.value)


def test_ft_board_without_serial_or_calibration(tmp_path):
    message = load_broken(tmp_path, lambda d: node_entry(d, "ft_right").pop("serial"))
    assert "node 'ft_right'" in message and "'serial'" in message and "'calibration'" in message


def test_clock_period_must_be_positive(tmp_path):
    message = load_broken(tmp_path, lambda d: d["clock"].update(period_s=0))
    assert "[clock] period_s" in message and "> 0" in message


# -- what only the emulator reads ----------------------------------------------------------
def test_missing_mjcf_model_through_build_world(tmp_path):
    spec = load_rig(write_rig(tmp_path, edited(reference_data(), lambda d: d["sim"].update(model="nowhere.xml"))))
    with pytest.raises(ConfigError) as info:
        build_world(spec)
    message = str(info.value)
    assert "[sim] model 'nowhere.xml' not found" in message
    assert str(tmp_path / "nowhere.xml") in message  # where it looked: next to the rig file...
    assert "models" in message                        # ...and among the packaged models


@pytest.mark.parametrize("name, typo, guess", [("ft_left", "noise", "noise_counts"), ("gripper", "jiont", "joint"),
                                               ("tactile_right", "site", None)])
def test_unknown_sim_key_for_the_node_kind(tmp_path, name, typo, guess):
    # Refused when the rig file is read (every tool), not only when the emulator is built.
    message = load_broken(tmp_path, lambda d: node_entry(d, name)["sim"].update({typo: 1}))
    kind = load_rig(REFERENCE_RIG).node(name).kind
    assert f"node '{name}'" in message and f"sim ({kind})" in message and f"'{typo}'" in message
    if guess:
        assert f"did you mean '{guess}'" in message


def test_a_spec_built_in_code_is_still_checked_by_the_emulator(tmp_path):
    import dataclasses
    spec = load_rig(REFERENCE_RIG)
    node = dataclasses.replace(spec.node("gripper"), sim={"jiont": "motor"})
    spec = dataclasses.replace(spec, nodes=tuple(node if n.name == "gripper" else n for n in spec.nodes))
    bus = can.Bus(interface="virtual", channel=f"unused-{tmp_path.name}")
    try:
        with pytest.raises(ConfigError) as info:
            build_emulated_rig(spec, bus=bus)
    finally:
        bus.shutdown()
    assert "jiont" in str(info.value) and "a servo_amp knows" in str(info.value)


def test_clock_period_not_a_multiple_of_physics_dt(tmp_path):
    # Refused when the rig file is read, before host or emulator touch the bus.
    with pytest.raises(ConfigError) as info:
        load_rig(write_rig(tmp_path, edited(reference_data(), lambda d: d["clock"].update(period_s=0.00125))))
    message = str(info.value)
    assert "0.00125" in message and "0.0005" in message and "physics_dt" in message


# -- hand-sim: exit status 2, one line, no traceback ---------------------------------------
def hand_sim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handbus.firmware_sim.cli", *args], capture_output=True,
                          text=True, timeout=60)


def assert_one_line_error(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hand-sim: ") and "Traceback" not in result.stderr
    assert "ready" not in result.stdout
    return lines[0]


def test_hand_sim_missing_model(tmp_path):
    path = write_rig(tmp_path, edited(reference_data(), lambda d: d["sim"].update(model="nowhere.xml")))
    line = assert_one_line_error(hand_sim("--rig", str(path), "--interface", "virtual"))
    assert "[sim] model 'nowhere.xml' not found" in line


def test_hand_sim_period_not_a_multiple_of_physics_dt():
    line = assert_one_line_error(hand_sim("--rig", str(REFERENCE_RIG), "--interface", "virtual",
                                          "--period", "0.00125"))
    assert "0.00125" in line and "physics_dt" in line


def test_hand_sim_broken_rig_file(tmp_path):
    path = write_rig(tmp_path, edited(reference_data(), lambda d: node_entry(d, "table").update(kind="linear_stage")))
    line = assert_one_line_error(hand_sim("--rig", str(path), "--interface", "virtual"))
    assert "unknown node kind 'linear_stage'" in line


# ---- the host's heartbeat and the drives' watch on it ([master], consumer_heartbeat_ms) ----

def test_drives_watch_the_host_heartbeat_and_their_watchdog_is_on_by_default(tmp_path):
    def edit(d):
        d.pop("master", None)
        for name in ("gripper", "table"):
            node_entry(d, name).pop("watchdog_ms", None)
            node_entry(d, name).pop("consumer_heartbeat_ms", None)
    spec = load_rig(write_rig(tmp_path, edited(reference_data(), edit)))
    assert (spec.master.node_id, spec.master.heartbeat_ms) == (127, 20)
    for node in spec.nodes:
        if node.is_drive:
            assert node.watchdog_ms > 0 and node.consumer_heartbeat_ms == 4 * spec.master.heartbeat_ms
        else:
            assert node.consumer_heartbeat_ms == 0
    packaged = load_rig(REFERENCE_RIG)
    assert all(n.watchdog_ms > 0 and 0 < n.consumer_heartbeat_ms <= 100 for n in packaged.nodes if n.is_drive)


def test_a_node_cannot_take_the_hosts_node_id(tmp_path):
    message = load_broken(tmp_path, lambda d: d.setdefault("master", {}).update(node_id=3))
    assert "node 'ft_left'" in message and "[master] node_id" in message


def test_a_consumer_time_not_longer_than_the_host_period_is_refused(tmp_path):
    message = load_broken(tmp_path, lambda d: node_entry(d, "gripper").update(consumer_heartbeat_ms=20))
    assert "node 'gripper'" in message and "consumer_heartbeat_ms" in message and "heartbeat_ms 20" in message


def test_a_consumer_time_without_a_host_heartbeat_is_refused(tmp_path):
    def edit(d):
        d.setdefault("master", {})["heartbeat_ms"] = 0
    message = load_broken(tmp_path, edit)
    assert "node 'gripper'" in message and "[master] heartbeat_ms = 0" in message


def test_consumer_heartbeat_is_for_drives_only(tmp_path):
    message = load_broken(tmp_path, lambda d: node_entry(d, "ft_left").update(consumer_heartbeat_ms=80))
    assert "node 'ft_left'" in message and "consumer_heartbeat_ms is for drives" in message


def test_relaxed_comm_timeouts_relax_the_watch_on_the_host_too():
    spec = load_rig(REFERENCE_RIG).with_comm_timeouts(heartbeat_timeout_s=2.0, watchdog_ms=2000)
    assert all(n.consumer_heartbeat_ms == 2000 for n in spec.nodes if n.is_drive)
    assert all(n.consumer_heartbeat_ms == 0 for n in spec.nodes if not n.is_drive)
