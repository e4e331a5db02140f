"""Frames of the NITTA-style F/T amp board (docs/protocol.md "F/T amp board", hand.dbc).

Precompiled codecs; tests/protocol prove them equal to cantools decoding hand.dbc.
"""

from __future__ import annotations

import struct
from enum import IntEnum
from typing import NamedTuple

from handbus.errors import ProtocolError

ADC_BITS = 12
ADC_MAX = (1 << ADC_BITS) - 1
CHANNELS = 6
GAIN_REGISTER_SCALE = 100.0   # gain = register / 100
MAX_RATE_HZ = 2000

_SAMPLE = struct.Struct("<HHHBB")
_COMMAND = struct.Struct("<BBH4x")
_RESPONSE = struct.Struct("<BBBxI")

STATUS_SYNC_MODE = 0x40
STATUS_FAULT = 0x80
SATURATION_MASK = 0x3F


class FtCommand(IntEnum):
    START_STREAM = 0x01
    STOP_STREAM = 0x02
    SET_RATE = 0x03
    READ_GAIN = 0x04
    WRITE_GAIN = 0x05
    READ_SERIAL = 0x06
    READ_STATUS = 0x07
    #: Tactile arrays only: the pressure LSB in whole Pa (u16 value, 1..65535). F/T boards
    #: answer it UNKNOWN_COMMAND, and so does older array firmware (then the host assumes
    #: tactile_layout.PRESSURE_LSB_PA).
    READ_SCALE = 0x08


class FtResult(IntEnum):
    OK = 0
    UNKNOWN_COMMAND = 1
    BAD_CHANNEL = 2
    VALUE_OUT_OF_RANGE = 3
    BUSY_STREAMING = 4


RESULT_TEXT = {
    FtResult.OK: "ok",
    FtResult.UNKNOWN_COMMAND: "unknown command",
    FtResult.BAD_CHANNEL: "channel out of range 0..5",
    FtResult.VALUE_OUT_OF_RANGE: "value out of range",
    FtResult.BUSY_STREAMING: "not allowed while streaming: stop the stream first",
}


class SampleHalf(NamedTuple):
    """One of the two frames of a sample: three gauge counts, sequence, status."""

    counts: tuple[int, int, int]
    sequence: int
    status: int


class CommandFrame(NamedTuple):
    command: int
    argument: int
    value: int


class ResponseFrame(NamedTuple):
    command: int
    result: int
    argument: int
    value: int


def encode_sample_half(c0: int, c1: int, c2: int, sequence: int, status: int) -> bytes:
    if not (0 <= c0 <= ADC_MAX and 0 <= c1 <= ADC_MAX and 0 <= c2 <= ADC_MAX):
        raise ValueError(f"F/T counts {c0}, {c1}, {c2} outside the 12-bit ADC range 0..{ADC_MAX}")
    return _SAMPLE.pack(c0, c1, c2, sequence & 0xFF, status & 0xFF)


def decode_sample_half(data: bytes) -> SampleHalf:
    if len(data) != 8:
        raise ProtocolError(f"F/T sample frame must have DLC 8, got {len(data)}")
    c0, c1, c2, seq, status = _SAMPLE.unpack(data)
    if (c0 | c1 | c2) > ADC_MAX:
        raise ProtocolError(f"F/T sample counts {c0}, {c1}, {c2} exceed the 12-bit ADC range")
    return SampleHalf((c0, c1, c2), seq, status)


def encode_command(command: int, argument: int = 0, value: int = 0) -> bytes:
    try:
        return _COMMAND.pack(command, argument, value)
    except struct.error:
        raise ValueError(f"F/T command fields out of range: command {command} (u8), argument {argument} (u8), value {value} (u16)") from None


def decode_command(data: bytes) -> CommandFrame:
    if len(data) != 8:
        raise ProtocolError(f"F/T command frame must have DLC 8, got {len(data)}")
    return CommandFrame._make(_COMMAND.unpack(data))


def encode_response(command: int, result: int, argument: int = 0, value: int = 0) -> bytes:
    try:
        return _RESPONSE.pack(command, result, argument, value)
    except struct.error:
        raise ValueError(f"F/T response fields out of range: command {command}, result {result}, argument {argument} (u8), value {value} (u32)") from None


def decode_response(data: bytes) -> ResponseFrame:
    if len(data) != 8:
        raise ProtocolError(f"F/T response frame must have DLC 8, got {len(data)}")
    return ResponseFrame._make(_RESPONSE.unpack(data))
