"""The signals a controller may read and the commands it may write, per device interface.

Which interface a device has is decided by the Protocols of `handbus.devices.interfaces`
(structural: a test double qualifies as much as a driver). Signal names are the interface's
own property names; the sensors' latest sample is unpacked so a controller reads
``ft_left.wrench`` rather than digging in a reading object:

    MotorAxis           position velocity current torque          commands: velocity torque
    LinearAxis          position velocity                          (moves are async, not per period)
    ForceTorqueSensor   wrench wrench_timestamp wrench_reading     (None until a valid sample)
    TactileSensor       pressure total_force centre_of_pressure tactile_timestamp pressure_image

Arrays are copied, so a controller cannot change what a driver holds.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from handbus.devices.interfaces import Faultable, ForceTorqueSensor, LinearAxis, MotorAxis, TactileSensor

Reader = Callable[[Any], Any]


def _attribute(attr: str) -> Reader:
    return lambda device: getattr(device, attr)


def _from_wrench(pick: Callable[[Any], Any]) -> Reader:
    def read(device):
        reading = device.latest_valid
        return None if reading is None else pick(reading)
    return read


def _from_image(pick: Callable[[Any], Any]) -> Reader:
    def read(device):
        image = device.latest
        return None if image is None else pick(image)
    return read


def _array(values) -> np.ndarray:
    return np.array(values, dtype=float)


_READERS: tuple[tuple[type, dict[str, Reader]], ...] = (
    (MotorAxis, {s: _attribute(s) for s in ("position", "velocity", "current", "torque")}),
    (LinearAxis, {s: _attribute(s) for s in ("position", "velocity")}),
    (ForceTorqueSensor, {
        "wrench": _from_wrench(lambda r: _array(r.wrench)),
        "wrench_timestamp": _from_wrench(lambda r: r.timestamp),
        "wrench_reading": _from_wrench(lambda r: r),
    }),
    (TactileSensor, {
        "pressure": _from_image(lambda i: _array(i.pressure)),
        "total_force": _from_image(lambda i: i.total_force),
        "centre_of_pressure": _from_image(lambda i: i.centre_of_pressure),
        "tactile_timestamp": _from_image(lambda i: i.timestamp),
        "pressure_image": _from_image(lambda i: i),
    }),
)

#: command channel -> (interface that has it, method)
_CHANNELS: dict[str, tuple[type, str]] = {
    "velocity": (MotorAxis, "command_velocity"),
    "torque": (MotorAxis, "command_torque"),
}


def interfaces_of(device: object) -> list[str]:
    return [proto.__name__ for proto, _ in _READERS if isinstance(device, proto)]


def is_supervisable(device: object) -> bool:
    """Whether the runtime can tell when ``device`` faults (the Faultable interface)."""
    return isinstance(device, Faultable)


def readers_of(device: object) -> dict[str, Reader]:
    readers: dict[str, Reader] = {}
    for proto, table in _READERS:
        if isinstance(device, proto):
            readers.update(table)
    return readers


def channels_of(device: object) -> list[str]:
    return [ch for ch, (proto, _) in _CHANNELS.items() if isinstance(device, proto)]


def command_method(device: object, channel: str) -> Callable[[float], Any] | None:
    """The bound method that writes ``channel`` on ``device``, or None if it has none."""
    entry = _CHANNELS.get(channel)
    if entry is None or not isinstance(device, entry[0]):
        return None
    return getattr(device, entry[1])


def bring_to_stop(device: object, channel: str, *, quick: bool) -> str:
    """Stop an axis a controller no longer drives. ``quick``: the drive's own quick stop
    (it ramps down on its quick-stop deceleration) where it has one; otherwise, and for a
    plain deactivation, a zero command on the channel. Returns what was done."""
    quick_stop = getattr(device, "quick_stop", None) if quick else None
    if callable(quick_stop):
        quick_stop()
        return "quick stop"
    method = command_method(device, channel)
    if method is not None:
        method(0.0)
    return f"{channel} 0"
