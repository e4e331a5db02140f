"""Expedited SDO frames (CiA 301 section 7.2.4) and the abort codes, both sides of the wire.

Only expedited transfers (1, 2 or 4 data bytes) are used by the hand nodes: every object in
their dictionaries fits. A segmented request is answered with an abort, not ignored.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from handbus.errors import ProtocolError

_FRAME = struct.Struct("<BHB4s")
_ABORT = struct.Struct("<BHBI")

# Command specifiers (byte 0, top 3 bits)
CCS_DOWNLOAD_INITIATE = 1  # client writes
CCS_UPLOAD_INITIATE = 2    # client reads
SCS_UPLOAD_INITIATE = 2
SCS_DOWNLOAD_INITIATE = 3
CS_ABORT = 4


class AbortCode(IntEnum):
    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    BAD_COMMAND_SPECIFIER = 0x05040001
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001          # attempt to read a write-only object
    READ_ONLY = 0x06010002           # attempt to write a read-only object
    NO_OBJECT = 0x06020000           # object does not exist in the dictionary
    NOT_MAPPABLE = 0x06040041
    PDO_LENGTH = 0x06040042
    PARAMETER_INCOMPATIBILITY = 0x06040043  # e.g. two consumer heartbeat entries for one node
    GENERAL_INCOMPATIBILITY = 0x06040047
    HARDWARE_ERROR = 0x06060000
    LENGTH_MISMATCH = 0x06070010     # data type does not match, length of service parameter
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    INVALID_VALUE = 0x06090030       # value range of parameter exceeded (writes only)
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    MAX_BELOW_MIN = 0x06090036
    GENERAL_ERROR = 0x08000000
    CANNOT_STORE = 0x08000020
    LOCAL_CONTROL = 0x08000021
    DEVICE_STATE = 0x08000022        # data cannot be transferred in the present device state


ABORT_TEXT: dict[int, str] = {
    AbortCode.TOGGLE_BIT: "toggle bit not alternated",
    AbortCode.TIMEOUT: "SDO protocol timed out",
    AbortCode.BAD_COMMAND_SPECIFIER: "client/server command specifier not valid or unknown",
    AbortCode.OUT_OF_MEMORY: "out of memory",
    AbortCode.UNSUPPORTED_ACCESS: "unsupported access to an object",
    AbortCode.WRITE_ONLY: "attempt to read a write only object",
    AbortCode.READ_ONLY: "attempt to write a read only object",
    AbortCode.NO_OBJECT: "object does not exist in the object dictionary",
    AbortCode.NOT_MAPPABLE: "object cannot be mapped to the PDO",
    AbortCode.PDO_LENGTH: "number and length of objects to be mapped would exceed PDO length",
    AbortCode.PARAMETER_INCOMPATIBILITY: "general parameter incompatibility reason",
    AbortCode.GENERAL_INCOMPATIBILITY: "general internal incompatibility in the device",
    AbortCode.HARDWARE_ERROR: "access failed due to a hardware error",
    AbortCode.LENGTH_MISMATCH: "data type does not match, length of service parameter does not match",
    AbortCode.LENGTH_TOO_HIGH: "data type does not match, length of service parameter too high",
    AbortCode.LENGTH_TOO_LOW: "data type does not match, length of service parameter too low",
    AbortCode.NO_SUBINDEX: "sub-index does not exist",
    AbortCode.INVALID_VALUE: "invalid value for parameter",
    AbortCode.VALUE_TOO_HIGH: "value of parameter written too high",
    AbortCode.VALUE_TOO_LOW: "value of parameter written too low",
    AbortCode.MAX_BELOW_MIN: "maximum value is less than minimum value",
    AbortCode.GENERAL_ERROR: "general error",
    AbortCode.CANNOT_STORE: "data cannot be transferred or stored to the application",
    AbortCode.LOCAL_CONTROL: "data cannot be transferred because of local control",
    AbortCode.DEVICE_STATE: "data cannot be transferred because of the present device state",
}


def abort_text(code: int) -> str:
    return ABORT_TEXT.get(code, f"abort code 0x{code:08x}")


@dataclass(frozen=True, slots=True)
class SdoFrame:
    """A decoded SDO frame. ``kind`` is one of: read, write, read_ok, write_ok, abort."""

    kind: str
    index: int
    subindex: int
    data: bytes = b""          # read_ok / write: the 1..4 value bytes
    abort_code: int = 0


# ---- client side ---------------------------------------------------------------------

def encode_read(index: int, subindex: int) -> bytes:
    return _FRAME.pack(CCS_UPLOAD_INITIATE << 5, index, subindex, b"\x00\x00\x00\x00")


def encode_write(index: int, subindex: int, value: bytes) -> bytes:
    n = len(value)
    if not 1 <= n <= 4:
        raise ValueError(f"expedited SDO carries 1..4 bytes, got {n}")
    cmd = (CCS_DOWNLOAD_INITIATE << 5) | ((4 - n) << 2) | 0x03  # e=1 expedited, s=1 size given
    return _FRAME.pack(cmd, index, subindex, value.ljust(4, b"\x00"))


# ---- server side ---------------------------------------------------------------------

def encode_read_response(index: int, subindex: int, value: bytes) -> bytes:
    n = len(value)
    if not 1 <= n <= 4:
        raise ValueError(f"expedited SDO carries 1..4 bytes, got {n}")
    cmd = (SCS_UPLOAD_INITIATE << 5) | ((4 - n) << 2) | 0x03
    return _FRAME.pack(cmd, index, subindex, value.ljust(4, b"\x00"))


def encode_write_response(index: int, subindex: int) -> bytes:
    return _FRAME.pack(SCS_DOWNLOAD_INITIATE << 5, index, subindex, b"\x00\x00\x00\x00")


def encode_abort(index: int, subindex: int, code: int) -> bytes:
    return _ABORT.pack(CS_ABORT << 5, index, subindex, code)


# ---- decoding ------------------------------------------------------------------------

def _split(data: bytes) -> tuple[int, int, int, bytes]:
    if len(data) != 8:
        raise ProtocolError(f"SDO frame must have DLC 8, got {len(data)}")
    return _FRAME.unpack(data)


def _expedited_value(cmd: int, payload: bytes, what: str) -> bytes:
    if not cmd & 0x02:
        raise ProtocolError(f"segmented SDO {what} is not supported (expedited only)")
    size = 4 - ((cmd >> 2) & 0x03) if cmd & 0x01 else 4
    return payload[:size]


def decode_request(data: bytes) -> SdoFrame:
    """Decode a client -> server frame (what an SDO server receives)."""
    cmd, index, sub, payload = _split(data)
    ccs = cmd >> 5
    if ccs == CCS_UPLOAD_INITIATE:
        return SdoFrame("read", index, sub)
    if ccs == CCS_DOWNLOAD_INITIATE:
        return SdoFrame("write", index, sub, _expedited_value(cmd, payload, "download"))
    if ccs == CS_ABORT:
        return SdoFrame("abort", index, sub, abort_code=int.from_bytes(payload, "little"))
    raise ProtocolError(f"unknown SDO client command specifier {ccs} (byte 0x{cmd:02x})")


def decode_response(data: bytes) -> SdoFrame:
    """Decode a server -> client frame (what an SDO client receives)."""
    cmd, index, sub, payload = _split(data)
    scs = cmd >> 5
    if scs == SCS_UPLOAD_INITIATE:
        return SdoFrame("read_ok", index, sub, _expedited_value(cmd, payload, "upload"))
    if scs == SCS_DOWNLOAD_INITIATE:
        return SdoFrame("write_ok", index, sub)
    if scs == CS_ABORT:
        return SdoFrame("abort", index, sub, abort_code=int.from_bytes(payload, "little"))
    raise ProtocolError(f"unknown SDO server command specifier {scs} (byte 0x{cmd:02x})")
