"""The numbers the MQTT standards fix (packets.py): protocol levels, the control packet types,
the v5 reason codes, and MqttError, the exception that carries the reason code the broker
sends back in DISCONNECT.
"""

from __future__ import annotations

import enum

MQTT_31 = 3     # "MQIsdp": framed like 3.1.1
MQTT_311 = 4
MQTT_5 = 5

#: Session Expiry Interval 0xFFFFFFFF: the session never expires (v5.0 section 3.1.2.11.2).
SESSION_NEVER_EXPIRES = 0xFFFF_FFFF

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
