"""One connected client's state: its subscriptions and the messages on their way to it.

Outgoing flow control lives here. Every packet is written straight into the connection's
transport buffer (no writer task, so a request's reply leaves in the same event-loop turn
it was routed in). QoS 1/2 messages beyond the client's Receive Maximum wait in
``pending``; everything the client has not yet read sits in the transport buffer. Both
are bounded: when ``pending`` holds more than ``max_pending_messages`` or the bytes held
for the client (transport buffer + pending payloads) pass ``max_backlog_bytes``, the
client is a slow consumer and ``on_overflow`` is called, which disconnects it with 0x97
(quota exceeded). That keeps one stuck subscriber from growing the broker without bound
or delaying anyone else.

Sessions are not persistent (Session Expiry 0): state dies with the connection, so
in-flight messages are never retransmitted and no timers are needed.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from . import packets as p
from .acl import ClientRules
from .stats import BrokerStats

log = logging.getLogger(__name__)


@dataclass
class Message:
    """An application message as the broker holds it (retained or being routed)."""

    topic: str
    payload: bytes
    qos: int
    retain: bool
    #: Forwarded unchanged, minus Topic Alias and Subscription Identifier, which are
    #: per-connection; Message Expiry is counted down at send time.
    properties: p.Properties = field(default_factory=list)
    received_at: float = field(default_factory=time.monotonic)
    levels: tuple[str, ...] = field(init=False, repr=False, compare=False)
    #: Encoded PUBLISH packets shared by every subscriber that gets identical bytes (QoS 0,
    #: no subscription identifier, no expiry to count down): telemetry fans out for free.
    wire_cache: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.levels = tuple(self.topic.split("/"))

    def expiry_left(self, now: float) -> int | None:
        """Seconds of Message Expiry left (None: never expires; <= 0: expired)."""
        interval = p.prop_get(self.properties, p.Prop.MESSAGE_EXPIRY_INTERVAL)
        if interval is None:
            return None
        return interval - int(now - self.received_at)


@dataclass
class Subscription:
    topic_filter: str
    options: p.SubscriptionOptions
    identifier: int | None = None
    levels: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.levels = tuple(self.topic_filter.split("/"))


@dataclass
class _Outgoing:
    message: Message
    qos: int
    retain: bool
    subscription_ids: list[int]


class Session:
    def __init__(self, client_id: str, connect: p.Connect, writer: asyncio.StreamWriter, *,
                 rules: ClientRules | None, stats: BrokerStats, max_pending_messages: int,
                 max_backlog_bytes: int, on_overflow: Callable[["Session"], None]):
        self.client_id = client_id
        self.version = connect.protocol_level
        self.username = connect.username
        self.keep_alive = connect.keep_alive
        self.will = connect.will
        self.rules = rules
        self.writer = writer
        self.subscriptions: dict[str, Subscription] = {}
        #: Incoming QoS 2 packet ids whose PUBREL has not come yet (the message was routed
        #: when the PUBLISH arrived: "method B" of the v5.0 figure 4.3).
        self.awaiting_pubrel: set[int] = set()
        self.topic_aliases: dict[int, str] = {}
        self.stats = stats                  # the broker's, shared by all sessions
        self.closing = False
        self.task: asyncio.Task | None = None
        self._receive_maximum = p.prop_get(connect.properties, p.Prop.RECEIVE_MAXIMUM, 65535)
        self._client_max_packet = p.prop_get(connect.properties, p.Prop.MAXIMUM_PACKET_SIZE)
        self._pending: deque[_Outgoing] = deque()
        self._pending_bytes = 0
        self._inflight: dict[int, str] = {}          # packet id -> "puback" | "pubrec" | "pubcomp"
        self._next_packet_id = 1
        self._max_pending_messages = max_pending_messages
        self._max_backlog_bytes = max_backlog_bytes
        self._on_overflow = on_overflow

    @property
    def v5(self) -> bool:
        return self.version == p.MQTT_5

    # -- writing ---------------------------------------------------------------------

    def send(self, packet: p.Packet) -> None:
        """Write a control packet now (acks, SUBACK, PINGRESP...)."""
        if self.closing:
            return
        self.writer.write(p.encode(packet, self.version))
        self._check_backlog()

    def deliver(self, message: Message, qos: int, retain: bool, subscription_ids: list[int]) -> None:
        """Queue ``message`` for this client at ``qos`` (already min(publish, granted))."""
        if self.closing:
            return
        self._pending.append(_Outgoing(message, qos, retain, subscription_ids))
        self._pending_bytes += len(message.payload) + len(message.topic)
        self._flush()

    def _flush(self) -> None:
        while self._pending and not self.closing:
            head = self._pending[0]
            if head.qos and len(self._inflight) >= self._receive_maximum:
                break       # wait for an ack; later QoS 0 messages wait too, to keep order
            self._pending.popleft()
            self._pending_bytes -= len(head.message.payload) + len(head.message.topic)
            self._write_publish(head)
        self._check_backlog()

    def _write_publish(self, out: _Outgoing) -> None:
        message = out.message
        shareable = out.qos == 0 and not out.subscription_ids
        if shareable:
            cached = message.wire_cache.get((self.version, out.retain))
            if cached is not None:
                self._write_data(cached)
                return
        props = message.properties
        if self.v5:
            left = message.expiry_left(time.monotonic())
            if left is not None:
                shareable = False
                if left <= 0:
                    self.stats.messages_dropped += 1
                    return
                props = [(key, left if key == p.Prop.MESSAGE_EXPIRY_INTERVAL else value)
                         for key, value in props]
            if out.subscription_ids:
                props = props + [(p.Prop.SUBSCRIPTION_IDENTIFIER, sid) for sid in out.subscription_ids]
        packet_id = self._allocate_packet_id() if out.qos else None
        data = p.encode(p.Publish(message.topic, message.payload, out.qos, out.retain, False,
                                  packet_id, props), self.version)
        if shareable:
            message.wire_cache[(self.version, out.retain)] = data
        if self._write_data(data) and packet_id is not None:
            self._inflight[packet_id] = "puback" if out.qos == 1 else "pubrec"

    def _write_data(self, data: bytes) -> bool:
        if self._client_max_packet is not None and len(data) > self._client_max_packet:
            # v5.0 3.1.2.11.4: the server must not send it; it is discarded for this client.
            self.stats.messages_dropped += 1
            return False
        self.writer.write(data)
        self.stats.messages_sent += 1
        return True

    def _allocate_packet_id(self) -> int:
        while True:
            packet_id = self._next_packet_id
            self._next_packet_id = packet_id % 65535 + 1
            if packet_id not in self._inflight:
                return packet_id

    def _check_backlog(self) -> None:
        transport = self.writer.transport
        backlog = (transport.get_write_buffer_size() if not transport.is_closing() else 0)
        backlog += self._pending_bytes
        if backlog > self.stats.peak_backlog_bytes:
            self.stats.peak_backlog_bytes = backlog
        if not self.closing and (backlog > self._max_backlog_bytes
                                 or len(self._pending) > self._max_pending_messages):
            log.warning("client %s is not reading: %d bytes / %d messages held for it "
                        "(limits %d bytes, %d messages); disconnecting it (0x97)",
                        self.client_id, backlog, len(self._pending), self._max_backlog_bytes,
                        self._max_pending_messages)
            self._on_overflow(self)

    # -- acknowledgements of our QoS 1/2 messages -------------------------------------

    def on_ack(self, ack: p.Ack) -> None:
        state = self._inflight.get(ack.packet_id)
        if ack.kind == p.PacketType.PUBACK:
            if state == "puback":
                del self._inflight[ack.packet_id]
        elif ack.kind == p.PacketType.PUBREC:
            if state == "pubrec":
                if ack.reason_code >= 0x80:
                    del self._inflight[ack.packet_id]       # the client refused: flow ends
                else:
                    self._inflight[ack.packet_id] = "pubcomp"
                    self.send(p.Ack(p.PacketType.PUBREL, ack.packet_id))
            else:
                self.send(p.Ack(p.PacketType.PUBREL, ack.packet_id,
                                p.Reason.PACKET_IDENTIFIER_NOT_FOUND if self.v5 else 0))
        elif ack.kind == p.PacketType.PUBCOMP:
            if state == "pubcomp":
                del self._inflight[ack.packet_id]
        if state is None:
            log.debug("client %s acknowledged unknown packet id %d", self.client_id, ack.packet_id)
        self._flush()

    # -- closing ------------------------------------------------------------------------

    def close(self, reason: int | None = None) -> None:
        """Stop all output; send DISCONNECT ``reason`` first (v5 only) if given."""
        if self.closing:
            return
        if reason is not None and self.v5:
            self.writer.write(p.encode(p.Disconnect(reason), self.version))
        self.closing = True
        self._pending.clear()
        self._pending_bytes = 0
