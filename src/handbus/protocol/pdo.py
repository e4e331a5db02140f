"""Precompiled codecs of the CiA 402 default PDO mapping (docs/protocol.md, EDS 0x1600/0x1A00).

Hot path: one ``struct`` call per frame. tests/protocol prove these equal canopen's reading
of the mapping objects in servo_amp.eds / ball_screw_table.eds.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from handbus.errors import ProtocolError

RPDO1 = struct.Struct("<Hbi")   # controlword, mode, target velocity
RPDO2 = struct.Struct("<ih")    # target position, target torque
TPDO1 = struct.Struct("<Hbi")   # statusword, mode display, velocity actual
TPDO2 = struct.Struct("<ihh")   # position actual, current actual, torque actual

#: The mapping each PDO carries, as (index, subindex, bit length): what 0x16xx/0x1Axx hold.
MAPPING = {
    "rpdo1": ((0x6040, 0, 16), (0x6060, 0, 8), (0x60FF, 0, 32)),
    "rpdo2": ((0x607A, 0, 32), (0x6071, 0, 16)),
    "tpdo1": ((0x6041, 0, 16), (0x6061, 0, 8), (0x606C, 0, 32)),
    "tpdo2": ((0x6064, 0, 32), (0x6078, 0, 16), (0x6077, 0, 16)),
}


class Rpdo1(NamedTuple):
    controlword: int
    mode: int
    target_velocity: int


class Rpdo2(NamedTuple):
    target_position: int
    target_torque: int


class Tpdo1(NamedTuple):
    statusword: int
    mode_display: int
    velocity_actual: int


class Tpdo2(NamedTuple):
    position_actual: int
    current_actual: int
    torque_actual: int


def _check(data: bytes, codec: struct.Struct, name: str) -> None:
    if len(data) != codec.size:
        raise ProtocolError(f"{name} must have DLC {codec.size}, got {len(data)}")


def encode_rpdo1(controlword: int, mode: int, target_velocity: int) -> bytes:
    return RPDO1.pack(controlword, mode, target_velocity)


def decode_rpdo1(data: bytes) -> Rpdo1:
    _check(data, RPDO1, "RPDO1")
    return Rpdo1._make(RPDO1.unpack(data))


def encode_rpdo2(target_position: int, target_torque: int) -> bytes:
    return RPDO2.pack(target_position, target_torque)


def decode_rpdo2(data: bytes) -> Rpdo2:
    _check(data, RPDO2, "RPDO2")
    return Rpdo2._make(RPDO2.unpack(data))


def encode_tpdo1(statusword: int, mode_display: int, velocity_actual: int) -> bytes:
    return TPDO1.pack(statusword, mode_display, velocity_actual)


def decode_tpdo1(data: bytes) -> Tpdo1:
    _check(data, TPDO1, "TPDO1")
    return Tpdo1._make(TPDO1.unpack(data))


def encode_tpdo2(position_actual: int, current_actual: int, torque_actual: int) -> bytes:
    return TPDO2.pack(position_actual, current_actual, torque_actual)


def decode_tpdo2(data: bytes) -> Tpdo2:
    _check(data, TPDO2, "TPDO2")
    return Tpdo2._make(TPDO2.unpack(data))
