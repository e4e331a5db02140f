"""One client's session: its subscriptions and the messages on their way to it.

A session outlives its network connection when the client asks for a Session Expiry
Interval (v5.0 section 3.1.2.11.2; a 3.1.1 client with clean session 0): the broker then
``detach``es it, keeps queueing the client's QoS 1/2 messages, and ``attach``es the next
connection that resumes it, which first gets every unacknowledged PUBLISH again (DUP set,
same packet id) and every PUBREL, then the queue (v5.0 section 4.4). QoS 0 messages are
not queued for an offline session. A message whose Message Expiry Interval has passed is
dropped, never sent late, even if it was in flight when the connection went (as
Mosquitto does); one that is sent carries the time it has left (v5.0 section 3.3.2.3.3).

Outgoing flow control lives here. Every packet is written straight into the connection's
transport buffer (no writer task, so a request's reply leaves in the same event-loop turn
it was routed in). QoS 1/2 messages beyond the client's Receive Maximum wait in
``pending``; everything the client has not yet read sits in the transport buffer. Both
are bounded: when ``pending`` holds more than ``max_pending_messages`` or the bytes held
for the client (transport buffer + pending payloads) pass ``max_backlog_bytes``, the
client is a slow consumer and ``on_overflow`` is called, which disconnects it with 0x97
(quota exceeded). That keeps one stuck subscriber from growing the broker without bound
or delaying anyone else. An offline session has no transport: once its queue is full,
new messages for it are dropped (counted in ``stats.messages_dropped``), as Mosquitto's
``max_queued_messages`` does.

When the session is resumed and when it expires is the broker's business
(``EmbeddedBroker.open_session``/``connection_ended``); this module only keeps the state.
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
    #: Once written at QoS 1/2: its packet id and the ack it waits for ("puback",
    #: "pubrec", or "pubcomp" after our PUBREL).
    packet_id: int | None = None
    state: str = ""


class Session:
    def __init__(self, client_id: str, *, stats: BrokerStats, max_pending_messages: int,
                 max_backlog_bytes: int, on_overflow: Callable[["Session"], None]):
        self.client_id = client_id
        self.subscriptions: dict[str, Subscription] = {}
        #: Shared subscriptions, by their full filter ``$share/<group>/<filter>``; the
        #: Subscription holds the inner filter. The broker picks one member per message.
        self.shared: dict[str, Subscription] = {}
        #: Incoming QoS 2 packet ids whose PUBREL has not come yet (the message was routed
        #: when the PUBLISH arrived: "method B" of the v5.0 figure 4.3). Session state: a
        #: resumed session still answers the client's PUBREL with PUBCOMP success.
        self.awaiting_pubrel: set[int] = set()
        #: Seconds the session outlives its connection (0: it ends with it), and what the
        #: CONNECT asked for (a DISCONNECT may not raise it from 0: v5.0 3.14.2.2.2).
        self.expiry_interval = 0
        self.asked_expiry = 0
        self.stats = stats                  # the broker's, shared by all sessions
        #: The will of a connection that ended, while its Will Delay runs (broker's timer).
        self.pending_will: p.Will | None = None
        self.timers: list[asyncio.TimerHandle] = []     # will delay and expiry, while offline
        self.offline_since: float | None = None
        self._pending: deque[_Outgoing] = deque()
        self._pending_bytes = 0
        self._inflight: dict[int, _Outgoing] = {}       # in the order they were sent
        self._next_packet_id = 1
        self._max_pending_messages = max_pending_messages
        self._max_backlog_bytes = max_backlog_bytes
        self._on_overflow = on_overflow
        # The connection's side, set by attach().
        self.writer: asyncio.StreamWriter | None = None
        self.task: asyncio.Task | None = None
        self.closing = True
        self.version = p.MQTT_5
        self.username: str | None = None
        self.keep_alive = 0
        self.will: p.Will | None = None
        self.rules: ClientRules | None = None
        self.topic_aliases: dict[int, str] = {}
        self._receive_maximum = 65535
        self._client_max_packet: int | None = None

    @property
    def v5(self) -> bool:
        return self.version == p.MQTT_5

    @property
    def connected(self) -> bool:
        return not self.closing

    # -- the connection -------------------------------------------------------------

    def attach(self, connect: p.Connect, writer: asyncio.StreamWriter,
               rules: ClientRules | None, task: asyncio.Task | None) -> None:
        """Serve this session on a new connection. Topic aliases are per connection
        (v5.0 section 3.3.2.3.4); everything else carries over."""
        self.writer = writer
        self.task = task
        self.closing = False
        self.version = connect.protocol_level
        self.username = connect.username
        self.keep_alive = connect.keep_alive
        self.will = connect.will
        self.rules = rules
        self.topic_aliases = {}
        self._receive_maximum = p.prop_get(connect.properties, p.Prop.RECEIVE_MAXIMUM, 65535)
        self._client_max_packet = p.prop_get(connect.properties, p.Prop.MAXIMUM_PACKET_SIZE)
        self.offline_since = None

    def resume(self) -> None:
        """After CONNACK on a resumed session: resend what was in flight, then the queue."""
        now = time.monotonic()
        for packet_id, out in list(self._inflight.items()):
            if out.state == "pubcomp":      # the client has the message: finish the flow
                self.send(p.Ack(p.PacketType.PUBREL, packet_id))
                continue
            left = out.message.expiry_left(now)
            if left is not None and left <= 0:
                del self._inflight[packet_id]       # expired while the client was away
                self.stats.messages_dropped += 1
                self.stats.messages_expired += 1
                continue
            if not self._write_data(self._encode_publish(out, packet_id, left, dup=True)):
                del self._inflight[packet_id]
        self._flush()

    def detach(self) -> p.Will | None:
        """The connection has gone: keep the state, forget the transport; its will."""
        self.closing = True
        self.writer = None
        self.task = None
        self.offline_since = time.monotonic()
        will, self.will = self.will, None
        return will

    def discard(self) -> None:
        """The session has ended: drop everything it holds."""
        self.closing = True
        self._pending.clear()
        self._pending_bytes = 0
        self._inflight.clear()
        self.subscriptions.clear()
        self.shared.clear()
        self.awaiting_pubrel.clear()
        self.pending_will = None
        for timer in self.timers:
            timer.cancel()
        self.timers.clear()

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
            if qos and self.expiry_interval:
                self._queue_offline(_Outgoing(message, qos, retain, subscription_ids))
            return
        self._pending.append(_Outgoing(message, qos, retain, subscription_ids))
        self._pending_bytes += len(message.payload) + len(message.topic)
        self._flush()

    def _queue_offline(self, out: _Outgoing) -> None:
        size = len(out.message.payload) + len(out.message.topic)
        if (len(self._pending) >= self._max_pending_messages
                or self._pending_bytes + size > self._max_backlog_bytes):
            self._drop_expired(time.monotonic())
        if (len(self._pending) >= self._max_pending_messages
                or self._pending_bytes + size > self._max_backlog_bytes):
            self.stats.messages_dropped += 1
            self.stats.offline_queue_full += 1
            if self.stats.offline_queue_full & (self.stats.offline_queue_full - 1) == 0:
                log.warning("offline session %r holds %d messages / %d bytes (limits %d, %d): "
                            "dropping new ones (%d so far)", self.client_id, len(self._pending),
                            self._pending_bytes, self._max_pending_messages,
                            self._max_backlog_bytes, self.stats.offline_queue_full)
            return
        self._pending.append(out)
        self._pending_bytes += size

    def _drop_expired(self, now: float) -> None:
        kept = deque()
        for out in self._pending:
            left = out.message.expiry_left(now)
            if left is not None and left <= 0:
                self._pending_bytes -= len(out.message.payload) + len(out.message.topic)
                self.stats.messages_dropped += 1
                self.stats.messages_expired += 1
            else:
                kept.append(out)
        self._pending = kept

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
        # Expired messages are dropped for every subscriber, 3.1.1 ones included.
        left = message.expiry_left(time.monotonic()) if message.properties else None
        if left is not None:
            shareable = False
            if left <= 0:
                self.stats.messages_dropped += 1
                self.stats.messages_expired += 1
                return
        packet_id = self._allocate_packet_id() if out.qos else None
        data = self._encode_publish(out, packet_id, left, dup=False)
        if shareable:
            message.wire_cache[(self.version, out.retain)] = data
        if self._write_data(data) and packet_id is not None:
            out.packet_id = packet_id
            out.state = "puback" if out.qos == 1 else "pubrec"
            self._inflight[packet_id] = out

    def _encode_publish(self, out: _Outgoing, packet_id: int | None, left: int | None,
                        dup: bool) -> bytes:
        message = out.message
        props = message.properties
        if self.v5:
            if left is not None:
                props = [(key, left if key == p.Prop.MESSAGE_EXPIRY_INTERVAL else value)
                         for key, value in props]
            if out.subscription_ids:
                props = props + [(p.Prop.SUBSCRIPTION_IDENTIFIER, sid) for sid in out.subscription_ids]
        return p.encode(p.Publish(message.topic, message.payload, out.qos, out.retain, dup,
                                  packet_id, props), self.version)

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
        transport = self.writer.transport if self.writer is not None else None
        backlog = (transport.get_write_buffer_size()
                   if transport is not None and not transport.is_closing() else 0)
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
        out = self._inflight.get(ack.packet_id)
        state = out.state if out is not None else None
        if ack.kind == p.PacketType.PUBACK:
            if state == "puback":
                del self._inflight[ack.packet_id]
        elif ack.kind == p.PacketType.PUBREC:
            if state == "pubrec":
                if ack.reason_code >= 0x80:
                    del self._inflight[ack.packet_id]       # the client refused: flow ends
                else:
                    out.state = "pubcomp"
                    self.send(p.Ack(p.PacketType.PUBREL, ack.packet_id))
            elif state == "pubcomp":
                self.send(p.Ack(p.PacketType.PUBREL, ack.packet_id))     # a resent PUBREC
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
        """Stop all output; send DISCONNECT ``reason`` first (v5 only) if given. What is
        queued or in flight stays with the session (the broker discards it if the session
        ends with the connection)."""
        if self.closing:
            return
        if reason is not None and self.v5:
            self.writer.write(p.encode(p.Disconnect(reason), self.version))
        self.closing = True
