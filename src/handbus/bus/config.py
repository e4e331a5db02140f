"""Which CAN channel to open, and opening it.

A channel is chosen by configuration, never by code (DESIGN.md, "The bus"). Precedence,
highest first: command-line flags, the rig file's ``[bus]`` table, then python-can's own
conventions (``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` / ``CAN_CONFIG``
environment variables, ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``), then
defaults. ``open_bus`` turns the python-can failures users actually hit (no such
interface, no vcan, no msgpack, wrong serial port) into a ``ConfigError`` that says what
to do about it.

Rig file form::

    [bus]
    interface = "udp_multicast"     # any python-can interface name
    channel = "239.74.163.2"        # vcan0 / can0, multicast group, serial port, ...
    bitrate = 1_000_000             # used for bus load; set on slcan adapters
    [bus.options]                   # passed to python-can as keyword arguments
    port = 43113
"""

from __future__ import annotations

import ipaddress
import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib.util import find_spec
from typing import Any

import can

from handbus.errors import ConfigError
from handbus.rig_schema import nearest

__all__ = ["BusConfig", "open_bus", "free_udp_port", "DEFAULT_BITRATE", "DEFAULT_UDP_GROUP"]

DEFAULT_BITRATE = 1_000_000
#: python-can's own default group is IPv6, which containers and CI often lack.
DEFAULT_UDP_GROUP = "239.74.163.2"


def free_udp_port() -> int:
    """A UDP port nothing on this machine uses now: a private udp_multicast bus (on one
    port, buses hear each other whatever their groups, so the port is what isolates one)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]

_KEYS = ("interface", "channel", "bitrate", "options")
# Interfaces whose bit rate is set outside the process (ip link for socketcan) or does not
# exist (udp_multicast, virtual): bitrate is then only the figure bus load is measured
# against, and is not passed to python-can.
_BITRATE_NOT_PASSED = {"socketcan", "udp_multicast", "virtual"}


@dataclass(frozen=True)
class BusConfig:
    """A resolved bus choice: python-can interface + channel, bit rate, extra kwargs."""

    interface: str
    channel: str | int | None = None
    bitrate: int = DEFAULT_BITRATE
    options: dict[str, Any] = field(default_factory=dict, hash=False)
    source: str = field(default="", compare=False, hash=False)  # where it came from

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", dict(self.options))  # own copy

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], source: str = "rig file") -> BusConfig:
        """A complete config from a rig file's ``[bus]`` table (``interface`` required)."""
        values = _validate_table(d, source)
        if "interface" not in values:
            raise ConfigError(f"missing key 'interface' in [bus] of {source}")
        return cls(
            interface=values["interface"],
            channel=values.get("channel"),
            bitrate=values.get("bitrate", DEFAULT_BITRATE),
            options=values.get("options", {}),
            source=source,
        )

    @classmethod
    def resolve(
        cls,
        rig: Mapping[str, Any] | None = None,
        *,
        cli_interface: str | None = None,
        cli_channel: str | int | None = None,
        cli_bitrate: int | None = None,
        cli_options: Mapping[str, Any] | None = None,
        source: str = "rig file",
        can_config_path: str | os.PathLike | None = None,
        context: str | None = None,
    ) -> BusConfig:
        """Merge CLI flags over the rig's ``[bus]`` table over python-can's config.

        ``rig`` may be partial or ``None``; whatever is still missing comes from
        python-can's environment variables and config files (``context`` selects a
        section other than ``[default]``, as in python-can).
        """
        values = _validate_table(rig or {}, source)
        origin: dict[str, str] = {k: f"[bus] {k} in {source}" for k in values}
        for key, value in (
            ("interface", cli_interface),
            ("channel", cli_channel),
            ("bitrate", cli_bitrate),
        ):
            if value is not None:
                values[key] = value
                origin[key] = f"--{key}"
        options = {**values.pop("options", {}), **(cli_options or {})}
        if "bitrate" in values:
            _check_bitrate(values["bitrate"], origin["bitrate"])

        given = {**options, **values}
        if given.get("interface") == "udp_multicast" and "port" in given:
            # Check it here, in our words: python-can's loader rejects it with its own.
            _check_udp(given.get("channel"), given, f" ([bus] options.port in {source})")
        try:
            merged = dict(can.util.load_config(path=can_config_path, config=given, context=context))
        except can.CanInterfaceNotImplementedError:
            interface = given.get("interface") or _python_can_interface(can_config_path, context)
            if interface is None:
                raise ConfigError(
                    "no CAN interface configured: pass --interface, set interface in the "
                    f"[bus] table of {source}, or set the CAN_INTERFACE environment variable "
                    f"(one of: {', '.join(sorted(can.VALID_INTERFACES))})"
                ) from None
            where = origin.get("interface", "python-can config (CAN_INTERFACE or ~/.canrc)")
            raise ConfigError(_unknown_interface(interface, where)) from None
        except (ValueError, TypeError) as exc:  # e.g. a bad port in CAN_CONFIG
            raise ConfigError(f"bad CAN bus setting ({exc}); check {source} and CAN_* variables") from None

        interface = merged.pop("interface")
        channel = merged.pop("channel", None)
        bitrate = merged.pop("bitrate", DEFAULT_BITRATE)
        if isinstance(bitrate, str) or isinstance(bitrate, float) and bitrate.is_integer():
            try:
                bitrate = int(bitrate)
            except ValueError:
                pass
        _check_bitrate(bitrate, origin.get("bitrate", "CAN_BITRATE / python-can config"))
        return cls(interface, channel, bitrate, merged, source=source)


def _python_can_interface(path, context) -> str | None:
    """The interface python-can's env/files name, read without validation."""
    env = can.util.load_environment_config(context) or can.util.load_environment_config()
    files = can.util.load_file_config(path, context or "default")
    for cfg in (env, files):
        value = cfg.get("interface") or cfg.get("bustype")
        if value:
            return str(value)
    return None


def _unknown_interface(interface: object, where: str) -> str:
    return (
        f"unknown CAN interface {interface!r} (from {where}); python-can knows: "
        f"{', '.join(sorted(can.VALID_INTERFACES))}"
    )


def _check_bitrate(value: object, where: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ConfigError(f"bitrate must be a positive integer (bit/s), got {value!r} from {where}")


def _validate_table(d: Mapping[str, Any], source: str) -> dict[str, Any]:
    if not isinstance(d, Mapping):
        raise ConfigError(f"[bus] in {source} must be a table, got {type(d).__name__}")
    out: dict[str, Any] = {}
    for key, value in d.items():
        if key not in _KEYS:
            guess = nearest(str(key), _KEYS)
            raise ConfigError(
                f"unknown key {key!r} in [bus] of {source}"
                + (f" (did you mean '{guess}'?)" if guess else "")
                + f"; known keys: {', '.join(_KEYS)} "
                "(interface-specific settings go in [bus.options])"
            )
        if key == "interface":
            if not isinstance(value, str) or not value:
                raise ConfigError(
                    f"[bus] interface in {source} must be a string such as 'socketcan', "
                    f"got {value!r}"
                )
        elif key == "channel":
            if isinstance(value, bool) or not isinstance(value, (str, int)):
                raise ConfigError(
                    f"[bus] channel in {source} must be a string or an integer, got {value!r}"
                )
        elif key == "bitrate":
            _check_bitrate(value, f"[bus] bitrate in {source}")
        elif key == "options":
            if not isinstance(value, Mapping):
                raise ConfigError(f"[bus] options in {source} must be a table, got {value!r}")
            for opt in value:
                if not isinstance(opt, str):
                    raise ConfigError(f"[bus.options] keys in {source} must be strings, got {opt!r}")
            value = dict(value)
        out[key] = value
    return out


def open_bus(cfg: BusConfig) -> can.BusABC:
    """Open the python-can bus ``cfg`` names; every failure a user can fix is a ConfigError."""
    interface = cfg.interface
    channel = cfg.channel
    where = f" (from {cfg.source})" if cfg.source else ""
    if interface not in can.VALID_INTERFACES:
        raise ConfigError(_unknown_interface(interface, cfg.source or "the bus config"))
    kwargs = dict(cfg.options)
    if interface not in _BITRATE_NOT_PASSED:
        kwargs.setdefault("bitrate", cfg.bitrate)

    if interface == "socketcan":
        channel = _check_socketcan(channel, cfg.bitrate, where)
    elif interface == "udp_multicast":
        channel = _check_udp(channel, kwargs, where)
    elif interface in ("slcan", "serial"):
        _check_serial(interface, channel, where)
    elif interface == "virtual":
        pass  # any hashable channel; None is a channel too (shared by all None buses)

    try:
        return can.Bus(channel=channel, interface=interface, ignore_config=True, **kwargs)
    except can.CanInterfaceNotImplementedError as exc:
        raise ConfigError(
            f"CAN interface {interface!r}{where} is not usable here: {exc} "
            "(is its driver / Python package installed?)"
        ) from None
    except (can.CanError, OSError, ValueError, TypeError) as exc:
        raise ConfigError(
            f"cannot open CAN interface {interface!r} channel {channel!r}{where}: {exc}"
        ) from exc


def _check_socketcan(channel, bitrate: int, where: str) -> str:
    if not channel or not isinstance(channel, str):
        raise ConfigError(
            f"socketcan needs a channel such as 'vcan0' or 'can0'{where}, got {channel!r}"
        )
    if not hasattr(socket, "AF_CAN"):
        raise ConfigError(f"socketcan is Linux only; use udp_multicast or virtual here{where}")
    try:
        socket.if_nametoindex(channel)
    except OSError:
        if channel.startswith("vcan"):
            fix = f"create it with `ip link add dev {channel} type vcan && ip link set up {channel}`"
        else:
            fix = (
                "plug in the adapter, check `ip link` for its name, then "
                f"`ip link set {channel} up type can bitrate {bitrate}`"
            )
        raise ConfigError(f"no CAN interface {channel!r}{where}: {fix}") from None
    flags = _read_sysfs(f"/sys/class/net/{channel}/flags")
    if flags is not None and not int(flags, 16) & 0x1:  # IFF_UP
        if channel.startswith("vcan"):
            fix = f"`ip link set up {channel}`"
        else:
            fix = f"`ip link set {channel} up type can bitrate {bitrate}`"
        raise ConfigError(f"CAN interface {channel!r} is down{where}: bring it up with {fix}")
    return channel


def _read_sysfs(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return None


def _check_udp(channel, kwargs: dict, where: str) -> str:
    # python-can binds the socket to ("", port): every udp_multicast bus on the same
    # port hears every other one, whatever its group, so the *port* isolates rigs.
    if find_spec("msgpack") is None:
        raise ConfigError(
            f"the udp_multicast interface needs msgpack{where}: `pip install msgpack`"
        )
    group = DEFAULT_UDP_GROUP if channel is None else channel
    try:
        addr = ipaddress.ip_address(str(group))
    except ValueError:
        addr = None
    if addr is None or not addr.is_multicast:
        raise ConfigError(
            f"udp_multicast channel must be a multicast group address such as "
            f"{DEFAULT_UDP_GROUP!r} (IPv4 224.0.0.0/4) or 'ff15::1' (IPv6 ff00::/8){where}, "
            f"got {channel!r}"
        )
    if "port" in kwargs:
        port = kwargs["port"]
        if isinstance(port, str) and port.isdigit():
            port = int(port)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise ConfigError(f"udp_multicast port must be an integer 1..65535{where}, got {port!r}")
        kwargs["port"] = port
    return str(group)


def _check_serial(interface: str, channel, where: str) -> None:
    if find_spec("serial") is None:
        raise ConfigError(f"the {interface} interface needs pyserial{where}: `pip install pyserial`")
    if not channel or not isinstance(channel, str):
        raise ConfigError(
            f"{interface} needs a serial port as channel such as '/dev/ttyACM0' or "
            f"'/dev/ttyACM0@115200'{where}, got {channel!r}"
        )
    port = channel.split("@", 1)[0]
    if port.startswith("/") and not os.path.exists(port):
        raise ConfigError(
            f"serial port {port!r} for {interface}{where} does not exist: check the adapter "
            "is plugged in (`ls /dev/ttyACM* /dev/ttyUSB*`)"
        )
