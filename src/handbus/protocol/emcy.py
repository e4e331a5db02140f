"""EMCY frames (CiA 301 section 7.2.7) and the error codes the hand nodes use.

Codes follow CiA 301 / CiA 402 where a standard code exists; 0xFFxx are manufacturer codes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from handbus.errors import ProtocolError

_EMCY = struct.Struct("<HB5s")


class EmcyCode(IntEnum):
    NO_ERROR = 0x0000              # error reset / no error
    GENERIC = 0x1000
    OVERCURRENT = 0x2310           # continuous over current (CiA 402)
    DC_LINK_UNDERVOLTAGE = 0x3220
    MOTOR_TEMPERATURE = 0x4310
    POSITION_LIMIT = 0x7320        # software position limit reached (manufacturer use of 0x73xx sensor class)
    CAN_OVERRUN = 0x8110
    HEARTBEAT_ERROR = 0x8130       # life guard / heartbeat error
    BUS_OFF_RECOVERED = 0x8140
    PDO_LENGTH = 0x8210            # PDO not processed due to length error
    RPDO_TIMEOUT = 0x8250          # watchdog: no RPDO/SYNC in time
    FOLLOWING_ERROR = 0x8611
    SENSOR_SATURATED = 0xFF01      # F/T: a gauge channel is clipped at the ADC rail
    SENSOR_FAULT = 0xFF02          # F/T / tactile: sensor stuck or broken


@dataclass(frozen=True, slots=True)
class Emcy:
    code: int
    error_register: int
    manufacturer: bytes = b"\x00" * 5

    @property
    def name(self) -> str:
        try:
            return EmcyCode(self.code).name
        except ValueError:
            return f"0x{self.code:04x}"


def encode_emcy(code: int, error_register: int, manufacturer: bytes = b"") -> bytes:
    return _EMCY.pack(code, error_register, manufacturer.ljust(5, b"\x00")[:5])


def decode_emcy(data: bytes) -> Emcy:
    if len(data) != 8:
        raise ProtocolError(f"EMCY must have DLC 8, got {len(data)}")
    code, reg, manuf = _EMCY.unpack(data)
    return Emcy(code, reg, manuf)
