"""Serving one client connection: the CONNECT handshake, then one packet at a time.

Whatever a client sends, only that client pays: a malformed packet or protocol error
ends its connection (with DISCONNECT 0x81/0x82 in v5, as v5.0 section 4.13 asks), an
oversized one with 0x95, silence longer than 1.5 x its keep-alive with 0x8D. The Will is
published whenever the connection ends without a DISCONNECT of reason 0x00 from the
client (v5.0 section 3.1.2.5); with Session Expiry 0 the session ends with the
connection, so the Will Delay Interval never postpones it.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
from typing import TYPE_CHECKING

from . import packets as p
from .session import Message, Session, Subscription
from .topic_match import valid_topic_filter, valid_topic_name

if TYPE_CHECKING:
    from .broker import EmbeddedBroker

log = logging.getLogger(__name__)

#: v3.1.1 CONNACK return codes for the v5 reasons the handshake can refuse with.
_V3_CONNACK = {
    p.Reason.UNSUPPORTED_PROTOCOL_VERSION: 1, p.Reason.CLIENT_IDENTIFIER_NOT_VALID: 2,
    p.Reason.BAD_USERNAME_OR_PASSWORD: 4, p.Reason.NOT_AUTHORIZED: 5,
    p.Reason.BAD_AUTHENTICATION_METHOD: 5,
}
_V3_FAILURE = 0x80      # the only SUBACK failure code v3.1.1 has


async def serve_connection(broker: "EmbeddedBroker", reader: asyncio.StreamReader,
                           writer: asyncio.StreamWriter) -> None:
    peer = writer.get_extra_info("peername")
    session: Session | None = None
    publish_will = True
    try:
        connect = await _read_connect(broker, reader, writer, peer)
        if connect is None:
            return
        session = _accept(broker, connect, writer, peer)
        if session is None:
            return
        publish_will = await _serve_session(broker, session, reader)
    except asyncio.CancelledError:
        pass        # kicked (taken over, slow consumer) or the broker is stopping
    finally:
        if session is not None:
            broker._session_ended(session, publish_will)
        _close(writer)


async def _read_connect(broker, reader, writer, peer) -> p.Connect | None:
    try:
        async with asyncio.timeout(broker.connect_timeout):
            first, body = await p.read_packet(reader, broker.max_packet_size)
    except (TimeoutError, asyncio.IncompleteReadError, ConnectionError):
        log.debug("%s closed or stayed silent before CONNECT", peer)
        return None
    except p.MqttError as exc:
        broker.stats.malformed_disconnects += 1
        log.warning("%s: bad first packet (%s); closing", peer, exc)
        return None
    if first != p.PacketType.CONNECT << 4:         # type CONNECT with its flags all 0
        broker.stats.malformed_disconnects += 1
        log.warning("%s: first packet is type %d (flags %#x), not CONNECT; closing", peer,
                    first >> 4, first & 0x0F)
        return None
    try:
        return p.decode_connect(body)
    except p.UnsupportedProtocol as exc:
        log.info("%s: %s", peer, exc)
        writer.write(p.encode(p.Connack(_V3_CONNACK[p.Reason.UNSUPPORTED_PROTOCOL_VERSION]), p.MQTT_311))
    except p.MqttError as exc:
        broker.stats.malformed_disconnects += 1
        log.warning("%s: malformed CONNECT (%s); closing", peer, exc)
    return None


def _refuse(broker, connect: p.Connect, writer, reason: int, why: str, peer) -> None:
    v5 = connect.protocol_level == p.MQTT_5
    code = reason if v5 else _V3_CONNACK[reason]
    writer.write(p.encode(p.Connack(code), connect.protocol_level))
    log.info("%s refused (client id %r, user %r): %s", peer, connect.client_id,
             connect.username, why)


def _accept(broker: "EmbeddedBroker", connect: p.Connect, writer, peer) -> Session | None:
    v5 = connect.protocol_level == p.MQTT_5
    if v5 and p.prop_get(connect.properties, p.Prop.AUTHENTICATION_METHOD) is not None:
        _refuse(broker, connect, writer, p.Reason.BAD_AUTHENTICATION_METHOD,
                "enhanced authentication is not supported", peer)
        return None
    for prop in (p.Prop.RECEIVE_MAXIMUM, p.Prop.MAXIMUM_PACKET_SIZE):
        if p.prop_get(connect.properties, prop) == 0:         # v5.0 3.1.2.11.3 / 3.1.2.11.4
            _refuse(broker, connect, writer, p.Reason.PROTOCOL_ERROR, f"{prop.name} of 0", peer)
            return None
    if connect.username is None:
        if not broker.allow_anonymous:
            broker.stats.auth_failures += 1
            _refuse(broker, connect, writer, p.Reason.NOT_AUTHORIZED,
                    "anonymous clients are not allowed: give a user name and password", peer)
            return None
    elif broker.passwords is not None and not broker.passwords.check(connect.username, connect.password):
        broker.stats.auth_failures += 1
        _refuse(broker, connect, writer, p.Reason.BAD_USERNAME_OR_PASSWORD,
                f"wrong password or unknown user in {broker.passwords.source}", peer)
        return None
    assigned = None
    if not connect.client_id:
        if not v5 and not connect.clean_start:
            _refuse(broker, connect, writer, p.Reason.CLIENT_IDENTIFIER_NOT_VALID,
                    "an empty client id needs clean session in MQTT 3.1.1", peer)
            return None
        assigned = "auto-" + secrets.token_hex(8)
    client_id = connect.client_id or assigned
    rules = broker.acl.for_client(connect.username, client_id) if broker.acl is not None else None
    session = Session(client_id, connect, writer, rules=rules, stats=broker.stats,
                      max_pending_messages=broker.max_pending_messages,
                      max_backlog_bytes=broker.max_backlog_bytes,
                      on_overflow=broker._slow_consumer)
    session.task = asyncio.current_task()
    broker._register(session)
    props: p.Properties = []
    if v5:
        props = [
            (p.Prop.RECEIVE_MAXIMUM, broker.receive_maximum),
            (p.Prop.MAXIMUM_PACKET_SIZE, broker.max_packet_size),
            (p.Prop.TOPIC_ALIAS_MAXIMUM, broker.topic_alias_maximum),
            (p.Prop.RETAIN_AVAILABLE, 1),
            (p.Prop.WILDCARD_SUBSCRIPTION_AVAILABLE, 1),
            (p.Prop.SUBSCRIPTION_IDENTIFIER_AVAILABLE, 1),
            (p.Prop.SHARED_SUBSCRIPTION_AVAILABLE, 0),
        ]
        if assigned:
            props.append((p.Prop.ASSIGNED_CLIENT_IDENTIFIER, assigned))
        if p.prop_get(connect.properties, p.Prop.SESSION_EXPIRY_INTERVAL, 0):
            props.append((p.Prop.SESSION_EXPIRY_INTERVAL, 0))      # sessions are not kept
    session.send(p.Connack(0, False, props))
    log.info("%s connected as %r (user %r, MQTT %s, keep-alive %d s)", peer, client_id,
             connect.username, "5.0" if v5 else "3.1.1", connect.keep_alive)
    return session


class _KeepAliveWatchdog:
    """Cancels the connection's task once the client has been silent for 1.5 x its
    keep-alive (v5.0 section 3.1.2.10). One timer per connection, re-armed only when it
    fires, so each packet costs an attribute store rather than a timeout context."""

    def __init__(self, keep_alive: int):
        self.allowance = keep_alive * 1.5
        self.fired = False
        self._loop = asyncio.get_running_loop()
        self._task = asyncio.current_task()
        self.last_seen = self._loop.time()
        self._handle = self._loop.call_later(self.allowance, self._check) if keep_alive else None

    def _check(self) -> None:
        idle = self._loop.time() - self.last_seen
        if idle >= self.allowance:
            self.fired = True
            self._task.cancel()
        else:
            self._handle = self._loop.call_later(self.allowance - idle, self._check)

    def heard(self) -> None:
        self.last_seen = self._loop.time()

    def stop(self) -> None:
        if self._handle is not None:
            self._handle.cancel()


async def _serve_session(broker: "EmbeddedBroker", session: Session,
                         reader: asyncio.StreamReader) -> bool:
    """Read and handle packets until the connection ends; True if the Will must go out."""
    watchdog = _KeepAliveWatchdog(session.keep_alive)
    try:
        while True:
            try:
                first, body = await p.read_packet(reader, broker.max_packet_size)
            except p.MqttError as exc:      # bad framing or too large: handled as decode errors
                first, body = None, exc
            except asyncio.CancelledError:
                if not watchdog.fired:
                    raise                   # kicked or stopping
                asyncio.current_task().uncancel()
                broker.stats.keepalive_timeouts += 1
                log.info("client %r silent for %.1f s (keep-alive %d s); disconnecting",
                         session.client_id, watchdog.allowance, session.keep_alive)
                session.close(p.Reason.KEEP_ALIVE_TIMEOUT)
                return True
            except (asyncio.IncompleteReadError, ConnectionError):
                log.info("client %r dropped the connection without DISCONNECT", session.client_id)
                return True
            watchdog.heard()
            try:
                if first is None:
                    raise body
                packet = p.decode(first, body, session.version)
                result = _handle(broker, session, packet)
            except p.MqttError as exc:
                broker.stats.malformed_disconnects += 1
                log.warning("client %r sent a bad packet (%s); disconnecting it (0x%02x)",
                            session.client_id, exc, exc.reason)
                session.close(exc.reason)
                return True
            if result is not None:
                return result
    finally:
        watchdog.stop()


def _handle(broker: "EmbeddedBroker", session: Session, packet: p.Packet) -> bool | None:
    """Handle one packet; a bool ends the connection (True: publish the Will)."""
    if isinstance(packet, p.Publish):
        _on_publish(broker, session, packet)
    elif isinstance(packet, p.Ack):
        if packet.kind == p.PacketType.PUBREL:
            known = packet.packet_id in session.awaiting_pubrel
            session.awaiting_pubrel.discard(packet.packet_id)
            reason = 0 if known or not session.v5 else p.Reason.PACKET_IDENTIFIER_NOT_FOUND
            session.send(p.Ack(p.PacketType.PUBCOMP, packet.packet_id, reason))
        else:
            session.on_ack(packet)
    elif isinstance(packet, p.Subscribe):
        _on_subscribe(broker, session, packet)
    elif isinstance(packet, p.Unsubscribe):
        codes = []
        for topic_filter in packet.filters:
            existed = session.subscriptions.pop(topic_filter, None) is not None
            codes.append(p.Reason.SUCCESS if existed else p.Reason.NO_SUBSCRIPTION_EXISTED)
        session.send(p.Unsuback(packet.packet_id, codes if session.v5 else []))
    elif isinstance(packet, p.Pingreq):
        session.send(p.Pingresp())
    elif isinstance(packet, p.Disconnect):
        with_will = packet.reason_code == p.Reason.DISCONNECT_WITH_WILL
        log.info("client %r disconnected (reason 0x%02x)", session.client_id, packet.reason_code)
        session.close()
        return with_will
    elif isinstance(packet, p.Connect):
        raise p.protocol_error("second CONNECT on one connection")
    else:
        raise p.protocol_error(f"{type(packet).__name__} is not a packet a client sends "
                               f"(or needs enhanced authentication, which is not supported)")
    return None


def _on_publish(broker: "EmbeddedBroker", session: Session, packet: p.Publish) -> None:
    topic = packet.topic
    alias = p.prop_get(packet.properties, p.Prop.TOPIC_ALIAS) if session.v5 else None
    if alias is not None:
        if not 1 <= alias <= broker.topic_alias_maximum:
            raise p.MqttError(p.Reason.TOPIC_ALIAS_INVALID,
                              f"topic alias {alias} outside 1..{broker.topic_alias_maximum}")
        if topic:
            session.topic_aliases[alias] = topic
        elif alias in session.topic_aliases:
            topic = session.topic_aliases[alias]
        else:
            raise p.protocol_error(f"topic alias {alias} used before it was set")
    if not valid_topic_name(topic):
        raise p.MqttError(p.Reason.TOPIC_NAME_INVALID,
                          f"PUBLISH topic {topic!r} is empty or contains a wildcard")
    if packet.qos == 2:
        if packet.packet_id in session.awaiting_pubrel:
            session.send(p.Ack(p.PacketType.PUBREC, packet.packet_id))     # resent: routed already
            return
        if len(session.awaiting_pubrel) >= broker.receive_maximum:
            raise p.MqttError(p.Reason.RECEIVE_MAXIMUM_EXCEEDED,
                              f"more than {broker.receive_maximum} QoS 2 messages unreleased")
    allowed = session.rules is None or session.rules.may_publish(topic)
    if allowed:
        props = p.props_without(packet.properties, p.Prop.TOPIC_ALIAS, p.Prop.SUBSCRIPTION_IDENTIFIER)
        broker.publish(Message(topic, packet.payload, packet.qos, packet.retain, props), session)
    else:
        # As Mosquitto does: QoS 0 is dropped silently, QoS 1/2 are refused with 0x87 in v5
        # (a 3.1.1 ack has no reason code, so there the message just vanishes).
        broker.stats.acl_denied_publishes += 1
        log.info("client %r (user %r) may not publish to %r: dropped", session.client_id,
                 session.username, topic)
    reason = p.Reason.SUCCESS if allowed or not session.v5 else p.Reason.NOT_AUTHORIZED
    if packet.qos == 1:
        session.send(p.Ack(p.PacketType.PUBACK, packet.packet_id, reason))
    elif packet.qos == 2:
        if reason == p.Reason.SUCCESS:
            session.awaiting_pubrel.add(packet.packet_id)
        session.send(p.Ack(p.PacketType.PUBREC, packet.packet_id, reason))


def _on_subscribe(broker: "EmbeddedBroker", session: Session, packet: p.Subscribe) -> None:
    identifier = p.prop_get(packet.properties, p.Prop.SUBSCRIPTION_IDENTIFIER)
    if identifier == 0:
        raise p.protocol_error("subscription identifier 0")
    codes: list[int] = []
    wants_retained: list[Subscription] = []
    for topic_filter, options in packet.topics:
        if topic_filter.startswith("$share/"):
            codes.append(p.Reason.SHARED_SUBSCRIPTIONS_NOT_SUPPORTED if session.v5 else _V3_FAILURE)
        elif not valid_topic_filter(topic_filter):
            codes.append(p.Reason.TOPIC_FILTER_INVALID if session.v5 else _V3_FAILURE)
        elif session.rules is not None and not session.rules.may_subscribe(topic_filter):
            broker.stats.acl_denied_subscribes += 1
            log.info("client %r (user %r) may not subscribe to %r", session.client_id,
                     session.username, topic_filter)
            codes.append(p.Reason.NOT_AUTHORIZED if session.v5 else _V3_FAILURE)
        else:
            existed = topic_filter in session.subscriptions
            subscription = Subscription(topic_filter, options, identifier)
            session.subscriptions[topic_filter] = subscription
            codes.append(options.qos)       # QoS 2 is supported, so the request is granted
            if options.retain_handling == 0 or (options.retain_handling == 1 and not existed):
                wants_retained.append(subscription)
    session.send(p.Suback(packet.packet_id, codes))
    for subscription in wants_retained:
        broker.send_retained(session, subscription)


def _close(writer: asyncio.StreamWriter) -> None:
    """Close now, flushing what is buffered; abort if the peer will not take it in 1 s."""
    transport = writer.transport
    if transport.is_closing():
        return
    transport.close()
    asyncio.get_running_loop().call_later(1.0, transport.abort)
