"""A [bus] the rig cannot open: ConfigError from handbus.bus (BusConfig/open_bus), from the
host's Rig.open and the emulator's assembly on the same rig file, and hand-sim's exit 2."""

from __future__ import annotations

import subprocess
import sys

import can
import pytest

from handbus.devices.rig import Rig
from handbus.firmware_sim.assembly import build_emulated_rig
from handbus.bus import BusConfig, open_bus
from handbus.errors import ConfigError
from handbus.rig_file import load_rig
from int_fixtures import REFERENCE_RIG, edited, reference_data, write_rig


def rig_with_bus(tmp_path, bus: dict):
    return write_rig(tmp_path, edited(reference_data(), lambda d: d.update(bus=bus)))


async def open_errors(path) -> tuple[str, str]:
    """The errors of opening the rig file's bus on the host side (Rig.open) and on the
    emulator side (build_emulated_rig); each must name the rig file."""
    spec = load_rig(path)
    with pytest.raises(ConfigError) as host:
        await Rig.open(spec)
    with pytest.raises(ConfigError) as emulator:
        build_emulated_rig(spec)
    for message in (str(host.value), str(emulator.value)):
        assert str(path) in message, "the message must name the rig file"
    return str(host.value), str(emulator.value)


async def test_unknown_interface(tmp_path):
    for message in await open_errors(rig_with_bus(tmp_path, {"interface": "nosuch", "channel": "x"})):
        assert "unknown CAN interface 'nosuch'" in message
        for known in ("socketcan", "udp_multicast", "virtual", "slcan"):
            assert known in message


@pytest.mark.parametrize("interface, hint", [("socketcan", "'vcan0'"), ("slcan", "'/dev/ttyACM0'")])
async def test_missing_channel(tmp_path, interface, hint):
    for message in await open_errors(rig_with_bus(tmp_path, {"interface": interface})):
        assert f"{interface} needs" in message and "channel" in message and hint in message


async def test_missing_interface(tmp_path, monkeypatch):
    # The host falls back to python-can's own configuration (CAN_INTERFACE, ~/.canrc), so
    # make sure there is none; the emulator insists on the rig file's [bus] interface.
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    host, emulator = await open_errors(rig_with_bus(tmp_path, {"channel": "vcan0"}))
    for message in (host, emulator):
        assert "no CAN interface configured" in message and "CAN_INTERFACE" in message


@pytest.mark.parametrize("port", [70000, 0, "abc", True])
async def test_udp_multicast_bad_port(tmp_path, port):
    host, emulator = await open_errors(rig_with_bus(tmp_path, {"interface": "udp_multicast", "channel": "239.74.163.2",
                                                               "options": {"port": port}}))
    # Host and emulator resolve the [bus] table the same way: the same message on both sides.
    for message in (host, emulator):
        assert "udp_multicast port must be an integer 1..65535" in message and repr(port) in message


async def test_udp_multicast_channel_not_a_group(tmp_path):
    for message in await open_errors(rig_with_bus(tmp_path, {"interface": "udp_multicast", "channel": "10.1.2.3"})):
        assert "multicast group" in message and "'10.1.2.3'" in message


def test_bus_config_resolve_with_a_cli_interface_nobody_knows():
    with pytest.raises(ConfigError) as info:
        BusConfig.resolve({"interface": "virtual"}, cli_interface="nosuch", source="rig.toml")
    assert "unknown CAN interface 'nosuch' (from --interface)" in str(info.value)


def test_open_bus_of_a_hand_made_config():
    with pytest.raises(ConfigError) as info:
        open_bus(BusConfig("socketcan", None, source="handbus.conf"))
    assert "socketcan needs a channel" in str(info.value) and "handbus.conf" in str(info.value)
    bus = open_bus(BusConfig("virtual", "int-bus-config"))  # and the good one opens
    try:
        assert isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()


# -- hand-sim ------------------------------------------------------------------------------
def hand_sim_error(*args: str) -> str:
    result = subprocess.run([sys.executable, "-m", "handbus.firmware_sim.cli", *args], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hand-sim: "), result.stderr
    assert "Traceback" not in result.stderr and "ready" not in result.stdout
    return lines[0]


def test_hand_sim_unknown_interface():
    line = hand_sim_error("--rig", str(REFERENCE_RIG), "--interface", "nosuch")
    assert "unknown CAN interface 'nosuch' (from --interface)" in line and "virtual" in line


def test_hand_sim_bad_port_in_the_rig_file(tmp_path):
    path = rig_with_bus(tmp_path, {"interface": "udp_multicast", "options": {"port": 70000}})
    line = hand_sim_error("--rig", str(path))
    assert "port" in line.lower() and str(path) in line
