"""MQTT's data representation (packets.py): v5 properties (section 2.2.2.2) and the primitive
data types (section 1.5: Variable Byte Integer, UTF-8 string, binary data, the decode cursor).
"""

from __future__ import annotations

import enum
import struct

from .protocol_codes import VARINT_MAX, malformed, protocol_error

# ---------------------------------------------------------------------------------------
# Properties (v5.0 section 2.2.2.2)

class Prop(enum.IntEnum):
    PAYLOAD_FORMAT_INDICATOR = 0x01
    MESSAGE_EXPIRY_INTERVAL = 0x02
    CONTENT_TYPE = 0x03
    RESPONSE_TOPIC = 0x08
    CORRELATION_DATA = 0x09
    SUBSCRIPTION_IDENTIFIER = 0x0B
    SESSION_EXPIRY_INTERVAL = 0x11
    ASSIGNED_CLIENT_IDENTIFIER = 0x12
    SERVER_KEEP_ALIVE = 0x13
    AUTHENTICATION_METHOD = 0x15
    AUTHENTICATION_DATA = 0x16
    REQUEST_PROBLEM_INFORMATION = 0x17
    WILL_DELAY_INTERVAL = 0x18
    REQUEST_RESPONSE_INFORMATION = 0x19
    RESPONSE_INFORMATION = 0x1A
    SERVER_REFERENCE = 0x1C
    REASON_STRING = 0x1F
    RECEIVE_MAXIMUM = 0x21
    TOPIC_ALIAS_MAXIMUM = 0x22
    TOPIC_ALIAS = 0x23
    MAXIMUM_QOS = 0x24
    RETAIN_AVAILABLE = 0x25
    USER_PROPERTY = 0x26
    MAXIMUM_PACKET_SIZE = 0x27
    WILDCARD_SUBSCRIPTION_AVAILABLE = 0x28
    SUBSCRIPTION_IDENTIFIER_AVAILABLE = 0x29
    SHARED_SUBSCRIPTION_AVAILABLE = 0x2A


_BYTE, _U16, _U32, _VARINT, _UTF8, _BINARY, _PAIR = range(7)

_PROP_TYPES: dict[int, int] = {
    Prop.PAYLOAD_FORMAT_INDICATOR: _BYTE, Prop.MESSAGE_EXPIRY_INTERVAL: _U32,
    Prop.CONTENT_TYPE: _UTF8, Prop.RESPONSE_TOPIC: _UTF8, Prop.CORRELATION_DATA: _BINARY,
    Prop.SUBSCRIPTION_IDENTIFIER: _VARINT, Prop.SESSION_EXPIRY_INTERVAL: _U32,
    Prop.ASSIGNED_CLIENT_IDENTIFIER: _UTF8, Prop.SERVER_KEEP_ALIVE: _U16,
    Prop.AUTHENTICATION_METHOD: _UTF8, Prop.AUTHENTICATION_DATA: _BINARY,
    Prop.REQUEST_PROBLEM_INFORMATION: _BYTE, Prop.WILL_DELAY_INTERVAL: _U32,
    Prop.REQUEST_RESPONSE_INFORMATION: _BYTE, Prop.RESPONSE_INFORMATION: _UTF8,
    Prop.SERVER_REFERENCE: _UTF8, Prop.REASON_STRING: _UTF8, Prop.RECEIVE_MAXIMUM: _U16,
    Prop.TOPIC_ALIAS_MAXIMUM: _U16, Prop.TOPIC_ALIAS: _U16, Prop.MAXIMUM_QOS: _BYTE,
    Prop.RETAIN_AVAILABLE: _BYTE, Prop.USER_PROPERTY: _PAIR, Prop.MAXIMUM_PACKET_SIZE: _U32,
    Prop.WILDCARD_SUBSCRIPTION_AVAILABLE: _BYTE, Prop.SUBSCRIPTION_IDENTIFIER_AVAILABLE: _BYTE,
    Prop.SHARED_SUBSCRIPTION_AVAILABLE: _BYTE,
}
#: The only properties allowed to appear more than once in one packet.
_REPEATABLE = frozenset({Prop.USER_PROPERTY, Prop.SUBSCRIPTION_IDENTIFIER})

Properties = list[tuple[int, object]]


def prop_get(props: Properties, prop_id: int, default=None):
    """The value of the first ``prop_id`` in ``props`` (``default`` if absent)."""
    for key, value in props:
        if key == prop_id:
            return value
    return default


def props_without(props: Properties, *prop_ids: int) -> Properties:
    return [(key, value) for key, value in props if key not in prop_ids]


# ---------------------------------------------------------------------------------------
# Primitive data types (v5.0 section 1.5)

def encode_varint(value: int) -> bytes:
    if not 0 <= value <= VARINT_MAX:
        raise ValueError(f"{value} does not fit an MQTT variable byte integer (0..{VARINT_MAX})")
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _encode_utf8(text: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 0xFFFF:
        raise ValueError(f"string of {len(raw)} bytes is longer than MQTT allows (65535)")
    return struct.pack("!H", len(raw)) + raw


def _encode_binary(data: bytes) -> bytes:
    if len(data) > 0xFFFF:
        raise ValueError(f"binary field of {len(data)} bytes is longer than MQTT allows (65535)")
    return struct.pack("!H", len(data)) + bytes(data)


class _Cursor:
    """Reads MQTT data types from a packet body; every underflow is a malformed packet."""

    __slots__ = ("data", "pos", "end")

    def __init__(self, data: bytes, pos: int = 0, end: int | None = None):
        self.data = data
        self.pos = pos
        self.end = len(data) if end is None else end

    def remaining(self) -> int:
        return self.end - self.pos

    def take(self, n: int) -> bytes:
        if self.pos + n > self.end:
            raise malformed(f"packet ends {self.pos + n - self.end} byte(s) early")
        chunk = self.data[self.pos:self.pos + n]
        self.pos += n
        return bytes(chunk)

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return struct.unpack("!H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("!I", self.take(4))[0]

    def varint(self) -> int:
        value = 0
        for shift in (0, 7, 14, 21):
            byte = self.u8()
            value |= (byte & 0x7F) << shift
            if not byte & 0x80:
                return value
        raise malformed("variable byte integer longer than 4 bytes")

    def binary(self) -> bytes:
        return self.take(self.u16())

    def utf8(self) -> str:
        raw = self.binary()
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise malformed(f"string is not valid UTF-8 ({exc.reason})") from None
        if "\x00" in text:
            raise malformed("string contains U+0000")
        return text


def encode_properties(props: Properties) -> bytes:
    body = bytearray()
    for prop_id, value in props:
        kind = _PROP_TYPES.get(prop_id)
        if kind is None:
            raise ValueError(f"unknown MQTT property id 0x{prop_id:02x}")
        body += encode_varint(prop_id)
        if kind == _BYTE:
            body.append(value)
        elif kind == _U16:
            body += struct.pack("!H", value)
        elif kind == _U32:
            body += struct.pack("!I", value)
        elif kind == _VARINT:
            body += encode_varint(value)
        elif kind == _UTF8:
            body += _encode_utf8(value)
        elif kind == _BINARY:
            body += _encode_binary(value)
        else:
            name, text = value
            body += _encode_utf8(name) + _encode_utf8(text)
    return encode_varint(len(body)) + bytes(body)


def _decode_properties(cur: _Cursor) -> Properties:
    length = cur.varint()
    if length > cur.remaining():
        raise malformed(f"property length {length} exceeds the {cur.remaining()} bytes left")
    sub = _Cursor(cur.data, cur.pos, cur.pos + length)
    cur.pos += length
    props: Properties = []
    seen: set[int] = set()
    while sub.remaining():
        prop_id = sub.varint()
        kind = _PROP_TYPES.get(prop_id)
        if kind is None:
            raise malformed(f"unknown property id 0x{prop_id:02x}")
        if prop_id in seen and prop_id not in _REPEATABLE:
            raise protocol_error(f"property 0x{prop_id:02x} appears twice")
        seen.add(prop_id)
        if kind == _BYTE:
            value: object = sub.u8()
        elif kind == _U16:
            value = sub.u16()
        elif kind == _U32:
            value = sub.u32()
        elif kind == _VARINT:
            value = sub.varint()
        elif kind == _UTF8:
            value = sub.utf8()
        elif kind == _BINARY:
            value = sub.binary()
        else:
            value = (sub.utf8(), sub.utf8())
        props.append((prop_id, value))
    return props
