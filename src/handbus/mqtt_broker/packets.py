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

Where things are: the packet dataclasses, ``encode``/``decode`` and the stream framing
(``read_packet``) are here; the protocol levels, PacketType, Reason and MqttError in
protocol_codes.py; properties (Prop, prop_get, ...) and the primitive data types
(encode_varint, the decode cursor) in wire_types.py. All import from here as before.
"""

from __future__ import annotations

import asyncio
import struct
from dataclasses import dataclass, field
from typing import Union

# The codes and the error (protocol_codes) and the data types and properties (wire_types) are
# their own modules; every name stays importable from here (the broker and the tests use p.X).
from .protocol_codes import (MQTT_5, MQTT_31, MQTT_311, SESSION_NEVER_EXPIRES, VARINT_MAX,  # noqa: F401
                             MqttError, PacketType, Reason, malformed, protocol_error)
from .wire_types import (_REPEATABLE, Prop, Properties, _Cursor, _decode_properties,  # noqa: F401
                         _encode_binary, _encode_utf8, encode_properties, encode_varint, prop_get,
                         props_without)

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
        reason, props = _optional_reason(cur, kind, v5)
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
    reason, props = _optional_reason(cur, kind, v5)
    return Disconnect(reason, props) if kind == PacketType.DISCONNECT else Auth(reason, props)


def _optional_reason(cur: _Cursor, kind: PacketType, v5: bool) -> tuple[int, list]:
    """The rest of an ack, DISCONNECT or AUTH body: MQTT 5 lets the reason code and then the
    properties be left out (reason 0, none); 3.1.1 has neither. Nothing may follow."""
    reason, props = 0, []
    if v5 and cur.remaining():
        reason = cur.u8()
        if cur.remaining():
            props = _decode_properties(cur)
    _no_stray(cur, kind)
    return reason, props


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
