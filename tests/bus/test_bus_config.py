"""BusConfig: rig-file validation, CLI > rig > python-can precedence, open_bus errors."""

from __future__ import annotations

import pytest

import handbus.bus.config as config_mod
from handbus.bus import BusConfig, FramePump, open_bus
from handbus.errors import ConfigError


@pytest.fixture
def no_python_can_config(monkeypatch, tmp_path):
    """Hermetic: no CAN_* variables; returns a path of an empty python-can config file."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path / "none.conf"


def test_from_mapping():
    cfg = BusConfig.from_mapping(
        {"interface": "virtual", "channel": "rig", "bitrate": 500_000, "options": {"rx_queue_size": 10}},
        source="rig.toml",
    )
    assert cfg == BusConfig("virtual", "rig", 500_000, {"rx_queue_size": 10})
    assert cfg.source == "rig.toml"
    assert BusConfig.from_mapping({"interface": "socketcan", "channel": "vcan0"}).bitrate == 1_000_000


@pytest.mark.parametrize(
    "table, words",
    [
        ({"channel": "vcan0"}, ["missing key 'interface'", "rig.toml"]),
        ({"interface": 3}, ["interface", "rig.toml", "3"]),
        ({"interface": "virtual", "channel": 1.5}, ["channel", "rig.toml"]),
        ({"interface": "virtual", "bitrate": "fast"}, ["bitrate", "rig.toml", "'fast'"]),
        ({"interface": "virtual", "bitrate": -1}, ["bitrate", "rig.toml"]),
        ({"interface": "virtual", "bitrate": True}, ["bitrate"]),
        ({"interface": "virtual", "options": 5}, ["options", "rig.toml"]),
        ({"interface": "virtual", "bitrat": 5}, ["unknown key 'bitrat'", "rig.toml", "[bus.options]",
                                                "did you mean 'bitrate'?"]),
    ],
)
def test_from_mapping_errors_name_key_and_source(table, words):
    with pytest.raises(ConfigError) as info:
        BusConfig.from_mapping(table, source="rig.toml")
    for w in words:
        assert w in str(info.value)


def test_not_a_table():
    with pytest.raises(ConfigError, match="must be a table"):
        BusConfig.from_mapping(["virtual"], source="rig.toml")


def test_resolve_precedence(monkeypatch, no_python_can_config):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan9")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    path = no_python_can_config
    # python-can config alone
    cfg = BusConfig.resolve(None, can_config_path=path)
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("socketcan", "vcan9", 250_000)
    # rig over environment
    cfg = BusConfig.resolve({"interface": "virtual", "channel": "rig"}, can_config_path=path)
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("virtual", "rig", 250_000)
    # CLI over rig
    cfg = BusConfig.resolve(
        {"interface": "virtual", "channel": "rig", "bitrate": 500_000},
        cli_interface="udp_multicast",
        cli_channel="239.1.2.3",
        cli_options={"port": 40000},
        can_config_path=path,
    )
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("udp_multicast", "239.1.2.3", 500_000)
    assert cfg.options == {"port": 40000}


def test_resolve_reads_python_can_config_file(no_python_can_config):
    path = no_python_can_config
    path.write_text("[default]\ninterface = virtual\nchannel = fromfile\nbitrate = 125000\n")
    cfg = BusConfig.resolve({}, can_config_path=path)
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("virtual", "fromfile", 125_000)


def test_resolve_without_any_interface(no_python_can_config):
    with pytest.raises(ConfigError, match="no CAN interface configured.*--interface.*CAN_INTERFACE"):
        BusConfig.resolve({}, can_config_path=no_python_can_config)


def test_resolve_unknown_interface_says_where_it_came_from(monkeypatch, no_python_can_config):
    with pytest.raises(ConfigError, match=r"unknown CAN interface 'sockecan' \(from --interface\).*socketcan"):
        BusConfig.resolve({}, cli_interface="sockecan", can_config_path=no_python_can_config)
    monkeypatch.setenv("CAN_INTERFACE", "nope")
    with pytest.raises(ConfigError, match="unknown CAN interface 'nope'.*CAN_INTERFACE"):
        BusConfig.resolve({}, can_config_path=no_python_can_config)


def test_open_unknown_interface():
    with pytest.raises(ConfigError, match="unknown CAN interface 'foo'.*virtual"):
        open_bus(BusConfig("foo", "x"))


def test_open_socketcan_missing_channel():
    with pytest.raises(ConfigError, match="socketcan needs a channel"):
        open_bus(BusConfig("socketcan", None))


def test_open_socketcan_missing_vcan_says_how_to_create_it():
    with pytest.raises(ConfigError) as info:
        open_bus(BusConfig("socketcan", "vcan97"))
    assert "no CAN interface 'vcan97'" in str(info.value)
    assert "ip link add dev vcan97 type vcan && ip link set up vcan97" in str(info.value)


def test_open_socketcan_missing_real_interface():
    with pytest.raises(ConfigError, match="ip link set can97 up type can bitrate 500000"):
        open_bus(BusConfig("socketcan", "can97", bitrate=500_000))


def test_open_udp_needs_msgpack(monkeypatch):
    real = config_mod.find_spec
    monkeypatch.setattr(config_mod, "find_spec", lambda name: None if name == "msgpack" else real(name))
    with pytest.raises(ConfigError, match="pip install msgpack"):
        open_bus(BusConfig("udp_multicast", None))


@pytest.mark.parametrize("channel", ["vcan0", "10.0.0.1", "not an address"])
def test_open_udp_channel_must_be_a_group(channel):
    with pytest.raises(ConfigError, match="multicast group"):
        open_bus(BusConfig("udp_multicast", channel))


@pytest.mark.parametrize("port", [0, 70000, "abc", 1.5])
def test_open_udp_bad_port(port):
    with pytest.raises(ConfigError, match="port"):
        open_bus(BusConfig("udp_multicast", None, options={"port": port}))


def test_open_slcan_errors():
    with pytest.raises(ConfigError, match="serial port"):
        open_bus(BusConfig("slcan", None))
    with pytest.raises(ConfigError, match="'/dev/ttyNOPE97' .* does not exist"):
        open_bus(BusConfig("slcan", "/dev/ttyNOPE97@115200"))


async def test_open_virtual_and_pump_owns_it():
    cfg = BusConfig("virtual", "test_bus_config_owned")
    pump = FramePump.open(cfg)
    assert pump.owns_bus and pump.counters.bitrate == cfg.bitrate
    async with pump:
        pass
    assert pump.bus._is_shutdown
