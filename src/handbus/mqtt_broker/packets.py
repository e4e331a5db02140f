"""MQTT control packets, versions 5.0 and 3.1.1: encoding, decoding and stream framing.

Written from the OASIS standards (MQTT v5.0 chapters 1-3, MQTT v3.1.1 chapters 1-3), not
from another implementation. One dataclass per control packet; ``encode(packet, version)``
and ``decode(first_byte, body, version)`` convert between them and bytes for either
protocol version, so the broker, the tests' raw-socket clients and the round-trip property
tests all use the same code.

Properties (v5 only) are kept as an ordered list of ``(property_id, value)`` pairs rather
than a dict: User Properties repeat and their order must reach the subscriber unchanged
(v5.0 section 3.3.2.3.7), which a list preserves for free.

Errors raise ``MqttError`` carrying the v5 reason code the broker sends back in DISCONNECT
(0x81 malformed packet, 0x82 protocol error, 0x95 packet too large, ...).
"""

from __future__ import annotations

import asyncio
import enum
import struct
from dataclasses import dataclass, field
from typing import Union

MQTT_31 = 3     # "MQIsdp": framed like 3.1.1
MQTT_311 = 4
MQTT_5 = 5

#: The largest value a Variable Byte Integer can hold (four bytes of seven bits).
VARINT_MAX = 268_435_455


class PacketType(enum.IntEnum):
    CONNECT = 1
    CONNACK = 2
    PUBLISH = 3
    PUBACK = 4
    PUBREC = 5
    PUBREL = 6
    PUBCOMP = 7
    SUBSCRIBE = 8
    SUBACK = 9
    UNSUBSCRIBE = 10
    UNSUBACK = 11
    PINGREQ = 12
    PINGRESP = 13
    DISCONNECT = 14
    AUTH = 15


class Reason(enum.IntEnum):
    """The v5 reason codes this broker sends or understands (v5.0 section 2.4)."""

    SUCCESS = 0x00
    GRANTED_QOS_1 = 0x01
    GRANTED_QOS_2 = 0x02
    DISCONNECT_WITH_WILL = 0x04
    NO_MATCHING_SUBSCRIBERS = 0x10
    NO_SUBSCRIPTION_EXISTED = 0x11
    UNSPECIFIED_ERROR = 0x80
    MALFORMED_PACKET = 0x81
    PROTOCOL_ERROR = 0x82
    IMPLEMENTATION_SPECIFIC_ERROR = 0x83
    UNSUPPORTED_PROTOCOL_VERSION = 0x84
    CLIENT_IDENTIFIER_NOT_VALID = 0x85
    BAD_USERNAME_OR_PASSWORD = 0x86
    NOT_AUTHORIZED = 0x87
    SERVER_UNAVAILABLE = 0x88
    SERVER_BUSY = 0x89
    SERVER_SHUTTING_DOWN = 0x8B
    BAD_AUTHENTICATION_METHOD = 0x8C
    KEEP_ALIVE_TIMEOUT = 0x8D
    SESSION_TAKEN_OVER = 0x8E
    TOPIC_FILTER_INVALID = 0x8F
    TOPIC_NAME_INVALID = 0x90
    PACKET_IDENTIFIER_IN_USE = 0x91
    PACKET_IDENTIFIER_NOT_FOUND = 0x92
    RECEIVE_MAXIMUM_EXCEEDED = 0x93
    TOPIC_ALIAS_INVALID = 0x94
    PACKET_TOO_LARGE = 0x95
    QUOTA_EXCEEDED = 0x97
    SHARED_SUBSCRIPTIONS_NOT_SUPPORTED = 0x9E


class MqttError(Exception):
    """A packet the broker cannot accept; ``reason`` is the v5 code to disconnect with."""

    def __init__(self, reason: int, message: str):
        super().__init__(message)
        self.reason = reason


def malformed(message: str) -> MqttError:
    return MqttError(Reason.MALFORMED_PACKET, message)


def protocol_error(message: str) -> MqttError:
    return MqttError(Reason.PROTOCOL_ERROR, message)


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


# ---------------------------------------------------------------------------------------
# Packets

@dataclass
class Will:
    topic: str
    payload: bytes
    qos: int = 0
    retain: bool = False
    properties: Properties = field(default_factory=list)


@dataclass
class Connect:
    client_id: str
    protocol_level: int = MQTT_5
    clean_start: bool = True
    keep_alive: int = 60
    username: str | None = None
    password: bytes | None = None
    will: Will | None = None
    properties: Properties = field(default_factory=list)


@dataclass
class Connack:
    reason_code: int = 0          # a v5 reason code, or a v3.1.1 return code (0..5)
    session_present: bool = False
    properties: Properties = field(default_factory=list)


@dataclass
class Publish:
    topic: str
    payload: bytes = b""
    qos: int = 0
    retain: bool = False
    dup: bool = False
    packet_id: int | None = None
    properties: Properties = field(default_factory=list)


@dataclass
class Ack:
    """PUBACK, PUBREC, PUBREL or PUBCOMP: the same shape, told apart by ``kind``."""

    kind: PacketType
    packet_id: int
    reason_code: int = 0
    properties: Properties = field(default_factory=list)


@dataclass(frozen=True)
class SubscriptionOptions:
    qos: int = 0
    no_local: bool = False
    retain_as_published: bool = False
    retain_handling: int = 0


@dataclass
class Subscribe:
    packet_id: int
    topics: list[tuple[str, SubscriptionOptions]]
    properties: Properties = field(default_factory=list)


@dataclass
class Suback:
    packet_id: int
    reason_codes: list[int]
    properties: Properties = field(default_factory=list)


@dataclass
class Unsubscribe:
    packet_id: int
    filters: list[str]
    properties: Properties = field(default_factory=list)


@dataclass
class Unsuback:
    packet_id: int
    reason_codes: list[int] = field(default_factory=list)     # empty for v3.1.1
    properties: Properties = field(default_factory=list)


@dataclass
class Pingreq:
    pass


@dataclass
class Pingresp:
    pass


@dataclass
class Disconnect:
    reason_code: int = 0
    properties: Properties = field(default_factory=list)


@dataclass
class Auth:
    reason_code: int = 0
    properties: Properties = field(default_factory=list)


Packet = Union[Connect, Connack, Publish, Ack, Subscribe, Suback, Unsubscribe, Unsuback,
               Pingreq, Pingresp, Disconnect, Auth]

_ACK_KINDS = (PacketType.PUBACK, PacketType.PUBREC, PacketType.PUBREL, PacketType.PUBCOMP)
#: Packets whose fixed-header flags are fixed at 0b0010 rather than 0 (v5.0 section 2.1.3).
_FLAGS_0010 = (PacketType.PUBREL, PacketType.SUBSCRIBE, PacketType.UNSUBSCRIBE)


def _frame(kind: PacketType, flags: int, body: bytes) -> bytes:
    return bytes([(kind << 4) | flags]) + encode_varint(len(body)) + body


def encode(packet: Packet, version: int = MQTT_5) -> bytes:
    """The bytes of ``packet`` as sent on the wire by protocol ``version`` (4 or 5)."""
    v5 = version == MQTT_5
    if isinstance(packet, Publish):
        flags = (packet.dup << 3) | (packet.qos << 1) | int(packet.retain)
        body = _encode_utf8(packet.topic)
        if packet.qos:
            body += struct.pack("!H", packet.packet_id)
        if v5:
            body += encode_properties(packet.properties)
        return _frame(PacketType.PUBLISH, flags, body + bytes(packet.payload))
    if isinstance(packet, Ack):
        flags = 0b0010 if packet.kind == PacketType.PUBREL else 0
        body = struct.pack("!H", packet.packet_id)
        if v5 and (packet.reason_code or packet.properties):
            body += bytes([packet.reason_code])
            if packet.properties:
                body += encode_properties(packet.properties)
        return _frame(packet.kind, flags, body)
    if isinstance(packet, Connect):
        return _encode_connect(packet)
    if isinstance(packet, Connack):
        body = bytes([int(packet.session_present), packet.reason_code])
        if v5:
            body += encode_properties(packet.properties)
        return _frame(PacketType.CONNACK, 0, body)
    if isinstance(packet, Subscribe):
        body = struct.pack("!H", packet.packet_id)
        if v5:
            body += encode_properties(packet.properties)
        for topic, opts in packet.topics:
            options = opts.qos
            if v5:
                options |= (opts.no_local << 2) | (opts.retain_as_published << 3)
                options |= opts.retain_handling << 4
            body += _encode_utf8(topic) + bytes([options])
        return _frame(PacketType.SUBSCRIBE, 0b0010, body)
    if isinstance(packet, Suback):
        body = struct.pack("!H", packet.packet_id)
        if v5:
            body += encode_properties(packet.properties)
        return _frame(PacketType.SUBACK, 0, body + bytes(packet.reason_codes))
    if isinstance(packet, Unsubscribe):
        body = struct.pack("!H", packet.packet_id)
        if v5:
            body += encode_properties(packet.properties)
        for topic in packet.filters:
            body += _encode_utf8(topic)
        return _frame(PacketType.UNSUBSCRIBE, 0b0010, body)
    if isinstance(packet, Unsuback):
        body = struct.pack("!H", packet.packet_id)
        if v5:
            body += encode_properties(packet.properties) + bytes(packet.reason_codes)
        return _frame(PacketType.UNSUBACK, 0, body)
    if isinstance(packet, Pingreq):
        return _frame(PacketType.PINGREQ, 0, b"")
    if isinstance(packet, Pingresp):
        return _frame(PacketType.PINGRESP, 0, b"")
    if isinstance(packet, (Disconnect, Auth)):
        kind = PacketType.DISCONNECT if isinstance(packet, Disconnect) else PacketType.AUTH
        body = b""
        if v5 and (packet.reason_code or packet.properties):
            body = bytes([packet.reason_code]) + encode_properties(packet.properties)
        return _frame(kind, 0, body)
    raise TypeError(f"cannot encode {type(packet).__name__}")


def _encode_connect(packet: Connect) -> bytes:
    v5 = packet.protocol_level == MQTT_5
    name = "MQIsdp" if packet.protocol_level == MQTT_31 else "MQTT"
    flags = int(packet.clean_start) << 1
    if packet.will is not None:
        flags |= 0x04 | (packet.will.qos << 3) | (int(packet.will.retain) << 5)
    if packet.password is not None:
        flags |= 0x40
    if packet.username is not None:
        flags |= 0x80
    body = _encode_utf8(name) + bytes([packet.protocol_level, flags])
    body += struct.pack("!H", packet.keep_alive)
    if v5:
        body += encode_properties(packet.properties)
    body += _encode_utf8(packet.client_id)
    if packet.will is not None:
        if v5:
            body += encode_properties(packet.will.properties)
        body += _encode_utf8(packet.will.topic) + _encode_binary(packet.will.payload)
    if packet.username is not None:
        body += _encode_utf8(packet.username)
    if packet.password is not None:
        body += _encode_binary(packet.password)
    return _frame(PacketType.CONNECT, 0, body)


class UnsupportedProtocol(MqttError):
    """CONNECT names a protocol level this broker does not speak."""

    def __init__(self, level: int):
        super().__init__(Reason.UNSUPPORTED_PROTOCOL_VERSION,
                         f"protocol level {level} is not supported (use 4 = 3.1.1 or 5 = 5.0)")
        self.level = level


def decode_connect(body: bytes) -> Connect:
    cur = _Cursor(body)
    name = cur.utf8()
    level = cur.u8()
    if (name, level) not in (("MQTT", MQTT_311), ("MQTT", MQTT_5), ("MQIsdp", MQTT_31)):
        if name not in ("MQTT", "MQIsdp"):
            raise protocol_error(f"protocol name {name!r} is not MQTT")
        raise UnsupportedProtocol(level)
    flags = cur.u8()
    if flags & 0x01:
        raise malformed("CONNECT reserved flag is set")
    will_flag, will_qos, will_retain = bool(flags & 0x04), (flags >> 3) & 0x03, bool(flags & 0x20)
    has_password, has_username = bool(flags & 0x40), bool(flags & 0x80)
    if will_qos == 3 or (not will_flag and (will_qos or will_retain)):
        raise malformed("CONNECT will QoS/retain flags are inconsistent")
    if level != MQTT_5 and has_password and not has_username:
        raise malformed("MQTT 3.1.1 CONNECT has a password but no user name")
    keep_alive = cur.u16()
    props = _decode_properties(cur) if level == MQTT_5 else []
    client_id = cur.utf8()
    will = None
    if will_flag:
        will_props = _decode_properties(cur) if level == MQTT_5 else []
        will = Will(cur.utf8(), cur.binary(), will_qos, will_retain, will_props)
    username = cur.utf8() if has_username else None
    password = cur.binary() if has_password else None
    if cur.remaining():
        raise malformed(f"{cur.remaining()} stray byte(s) after CONNECT payload")
    return Connect(client_id, level, bool(flags & 0x02), keep_alive, username, password, will, props)


def decode(first_byte: int, body: bytes, version: int = MQTT_5) -> Packet:
    """The packet in ``body`` whose fixed header's first byte is ``first_byte``."""
    kind_value, flags = first_byte >> 4, first_byte & 0x0F
    if kind_value == 0:
        raise malformed("packet type 0 is reserved")
    kind = PacketType(kind_value)
    v5 = version == MQTT_5
    if kind == PacketType.PUBLISH:
        return _decode_publish(flags, body, v5)
    expected_flags = 0b0010 if kind in _FLAGS_0010 else 0
    if flags != expected_flags:
        raise malformed(f"{kind.name} has fixed-header flags {flags:#06b}, expected {expected_flags:#06b}")
    cur = _Cursor(body)
    if kind == PacketType.CONNECT:
        return decode_connect(body)
    if kind in _ACK_KINDS:
        packet_id = cur.u16()
        reason, props = 0, []
        if v5 and cur.remaining():
            reason = cur.u8()
            if cur.remaining():
                props = _decode_properties(cur)
        _no_stray(cur, kind)
        return Ack(kind, packet_id, reason, props)
    if kind == PacketType.CONNACK:
        ack_flags, reason = cur.u8(), cur.u8()
        props = _decode_properties(cur) if v5 else []
        _no_stray(cur, kind)
        return Connack(reason, bool(ack_flags & 1), props)
    if kind == PacketType.SUBSCRIBE:
        packet_id = cur.u16()
        props = _decode_properties(cur) if v5 else []
        topics = []
        while cur.remaining():
            topic = cur.utf8()
            options = cur.u8()
            reserved = 0xC0 if v5 else 0xFC
            if options & reserved or options & 0x03 == 3 or (options >> 4) & 0x03 == 3:
                raise malformed(f"SUBSCRIBE options byte {options:#04x} uses reserved values")
            topics.append((topic, SubscriptionOptions(
                options & 0x03, bool(options & 0x04), bool(options & 0x08), (options >> 4) & 0x03)))
        if not topics:
            raise protocol_error("SUBSCRIBE without any topic filter")
        return Subscribe(packet_id, topics, props)
    if kind == PacketType.SUBACK:
        packet_id = cur.u16()
        props = _decode_properties(cur) if v5 else []
        return Suback(packet_id, list(cur.take(cur.remaining())), props)
    if kind == PacketType.UNSUBSCRIBE:
        packet_id = cur.u16()
        props = _decode_properties(cur) if v5 else []
        filters = []
        while cur.remaining():
            filters.append(cur.utf8())
        if not filters:
            raise protocol_error("UNSUBSCRIBE without any topic filter")
        return Unsubscribe(packet_id, filters, props)
    if kind == PacketType.UNSUBACK:
        packet_id = cur.u16()
        if not v5:
            _no_stray(cur, kind)
            return Unsuback(packet_id)
        props = _decode_properties(cur)
        return Unsuback(packet_id, list(cur.take(cur.remaining())), props)
    if kind in (PacketType.PINGREQ, PacketType.PINGRESP):
        _no_stray(cur, kind)
        return Pingreq() if kind == PacketType.PINGREQ else Pingresp()
    # DISCONNECT or AUTH: an empty body means reason 0 without properties.
    if not v5 and kind == PacketType.AUTH:
        raise protocol_error("AUTH exists only in MQTT 5")
    reason, props = 0, []
    if v5 and cur.remaining():
        reason = cur.u8()
        if cur.remaining():
            props = _decode_properties(cur)
    _no_stray(cur, kind)
    return Disconnect(reason, props) if kind == PacketType.DISCONNECT else Auth(reason, props)


def _decode_publish(flags: int, body: bytes, v5: bool) -> Publish:
    qos = (flags >> 1) & 0x03
    if qos == 3:
        raise malformed("PUBLISH with QoS 3")
    cur = _Cursor(body)
    topic = cur.utf8()
    packet_id = None
    if qos:
        packet_id = cur.u16()
        if packet_id == 0:
            raise protocol_error("PUBLISH QoS>0 with packet identifier 0")
    props = _decode_properties(cur) if v5 else []
    payload = cur.take(cur.remaining())
    return Publish(topic, payload, qos, bool(flags & 1), bool(flags & 8), packet_id, props)


def _no_stray(cur: _Cursor, kind: PacketType) -> None:
    if cur.remaining():
        raise malformed(f"{cur.remaining()} stray byte(s) at the end of {kind.name}")


# ---------------------------------------------------------------------------------------
# Stream framing

async def read_packet(reader: asyncio.StreamReader, max_packet_size: int) -> tuple[int, bytes]:
    """Read one packet: ``(first_byte, body)``. Refuses packets larger than ``max_packet_size``
    (the whole packet, fixed header included, as v5.0 section 3.1.2.11.4 counts it) before
    reading their body, so a hostile length cannot make the broker allocate it.

    Raises ``asyncio.IncompleteReadError`` at end of stream, ``MqttError`` otherwise."""
    first, byte = await reader.readexactly(2)      # every packet is at least 2 bytes
    length, shift, header = byte & 0x7F, 0, 2
    while byte & 0x80:
        shift += 7
        if shift > 21:
            raise malformed("remaining length longer than 4 bytes")
        byte = (await reader.readexactly(1))[0]
        header += 1
        length |= (byte & 0x7F) << shift
    if header + length > max_packet_size:
        raise MqttError(Reason.PACKET_TOO_LARGE,
                        f"packet of {header + length} bytes exceeds the maximum of {max_packet_size}")
    body = await reader.readexactly(length) if length else b""
    return first, body
