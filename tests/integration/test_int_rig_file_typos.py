"""One rig-file validation for every tool (issue 13): a typo in a node's limits is refused
before anything starts, naming the file, the node, the table, the key and the nearest known
key; hand-sim, hand-demo and hand-daemon refuse it the same way, with exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from handbus.errors import ConfigError
from handbus.rig_file import load_rig
from int_fixtures import edited, node_entry, reference_data, write_rig


def typo_rig(tmp_path, node="gripper", good="max_velocity", bad="max_velocty"):
    def edit(d):
        node_entry(d, node)["limits"][bad] = node_entry(d, node)["limits"].pop(good)
    return write_rig(tmp_path, edited(reference_data(), edit))


def test_limits_typo_names_file_node_table_key_and_the_nearest_known_key(tmp_path):
    path = typo_rig(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    message = str(info.value)
    assert str(path) in message and "node 'gripper'" in message and "limits" in message
    assert "unknown key 'max_velocty'" in message and "did you mean 'max_velocity'?" in message
    # The valid keys are listed as known, never called unknown.
    unknown_part, _, known_part = message.partition("known:")
    assert "max_current" not in unknown_part and "torque_constant" not in unknown_part
    assert "max_current" in known_part and "torque_constant" in known_part


def test_table_limits_typo_and_a_missing_required_limit(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_rig(typo_rig(tmp_path, "table", "min_position", "min_positon"))
    assert "node 'table'" in str(info.value) and "did you mean 'min_position'?" in str(info.value)
    path = write_rig(tmp_path, edited(reference_data(), lambda d: node_entry(d, "gripper")["limits"].pop("max_current")))
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    assert "node 'gripper'" in str(info.value) and "max_current (A)" in str(info.value)


def test_a_sensor_has_no_limits(tmp_path):
    path = write_rig(tmp_path, edited(reference_data(), lambda d: node_entry(d, "ft_left").update(limits={"max_force": 5.0})))
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    assert "node 'ft_left'" in str(info.value) and "'max_force'" in str(info.value)


def test_node_key_typo_suggests_the_key(tmp_path):
    def edit(d):
        node_entry(d, "table")["heartbeat_msx"] = node_entry(d, "table").pop("heartbeat_ms")
    with pytest.raises(ConfigError) as info:
        load_rig(write_rig(tmp_path, edited(reference_data(), edit)))
    assert "did you mean 'heartbeat_ms'?" in str(info.value)


def run_tool(module: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("module, extra", [
    ("handbus.firmware_sim.cli", ["--interface", "virtual"]),
    ("handbus.devices.demo", []),
    ("handbus.daemon.main", ["--sim", "--broker-port", "0"]),
])
def test_every_tool_refuses_the_typo_with_exit_2_before_starting(tmp_path, module, extra):
    path = typo_rig(tmp_path)
    result = run_tool(module, "--rig", str(path), *extra)
    assert result.returncode == 2, (result.stdout, result.stderr)
    assert "did you mean 'max_velocity'?" in result.stderr and str(path) in result.stderr
    assert "Traceback" not in result.stderr
    # Nothing started: hand-sim never said ready, hand-demo never spawned one, the daemon
    # never started its broker or child.
    assert "ready" not in result.stdout and "hand-sim pid" not in result.stderr
