"""EmbeddedBroker: the MQTT v5 / 3.1.1 broker hand-daemon runs when no --mqtt URL is given.

So that one command brings up a working rig service, without installing or configuring
Mosquitto, while speaking what the daemon's API needs (MQTT v5 Response Topic +
Correlation Data) and reading Mosquitto's own password and ACL files, so a deployment can
move to a real Mosquitto by pointing --mqtt at it with the same files.

    async with EmbeddedBroker("127.0.0.1", 0, password_file=..., acl_file=...) as broker:
        print(broker.port)

Everything runs on the caller's event loop. Routing is a scan of every session's
subscriptions, kept ones included (a rig has a handful of clients, so a trie would buy
nothing), then one member of each matching shared-subscription group. Sessions a
client asks to keep (Session Expiry Interval) are kept in memory, never on disk, for at
most ``max_session_expiry`` seconds; see docs/embedded_broker.md for what is and is not
supported.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import ssl
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import packets as p
from .acl import AccessControl
from .auth import PasswordFile
from .connection import serve_connection
from .session import Message, Session, Subscription
from .stats import BrokerStats
from .topic_match import levels_match

log = logging.getLogger(__name__)


class EmbeddedBroker:
    def __init__(self, host: str = "127.0.0.1", port: int = 0, *,
                 password_file: "Path | PasswordFile | None" = None,
                 acl_file: "Path | AccessControl | None" = None,
                 allow_anonymous: bool | None = None,
                 max_packet_size: int = 1 << 20,
                 max_pending_messages: int = 1000,
                 max_backlog_bytes: int = 8 << 20,
                 connect_timeout: float = 10.0,
                 max_session_expiry: int = 86400,
                 max_offline_sessions: int = 100,
                 receive_maximum: int = 1024,
                 topic_alias_maximum: int = 32,
                 ssl_context: ssl.SSLContext | None = None):
        """``password_file``/``acl_file`` are Mosquitto's formats (read now, so a bad file
        fails here with the line to fix). ``allow_anonymous`` defaults to True without a
        password file and False with one, as Mosquitto 2 behaves once a password file is
        configured. A client is disconnected with 0x97 once more than
        ``max_pending_messages`` messages or ``max_backlog_bytes`` bytes wait for it; an
        offline session queues at most as much. A client's session is kept for the Session
        Expiry Interval it asks for, at most ``max_session_expiry`` seconds (CONNACK tells
        it when it asked for more), and at most ``max_offline_sessions`` are kept at once
        (beyond that the one away longest ends). ``receive_maximum`` is how many QoS 2
        messages a client may have unreleased (no PUBREL yet) before it is disconnected with
        0x93, ``topic_alias_maximum`` how many Topic Aliases it may set (0: none, a PUBLISH
        with one is answered with DISCONNECT 0x94); CONNACK states both.
        ``ssl_context`` (a server context with its certificate loaded) makes it MQTT over
        TLS, for clients on other machines (mqtts://)."""
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} is not a TCP port (0..65535; 0 picks a free one)")
        if max_packet_size < 64:
            raise ValueError(f"max_packet_size {max_packet_size} is too small (at least 64 bytes)")
        if not 0 <= max_session_expiry <= p.SESSION_NEVER_EXPIRES:
            raise ValueError(f"max_session_expiry {max_session_expiry} is not a Session Expiry "
                             f"Interval (0..{p.SESSION_NEVER_EXPIRES} s; 0 keeps no session)")
        if max_offline_sessions < 0:
            raise ValueError(f"max_offline_sessions {max_offline_sessions}: give 0 or more")
        if not 1 <= receive_maximum <= 65535:
            raise ValueError(f"receive_maximum {receive_maximum} is not a Receive Maximum (1..65535)")
        if not 0 <= topic_alias_maximum <= 65535:
            raise ValueError(f"topic_alias_maximum {topic_alias_maximum}: give 0 (no aliases) to 65535")
        if allow_anonymous is False and password_file is None:
            raise ValueError("allow_anonymous=False needs a password_file to check names "
                             "against (make one with: mosquitto_passwd -c FILE USER)")
        self.host = host
        self._requested_port = port
        # A path is read here; a PasswordFile / AccessControl built in memory is used as given.
        self.passwords = (PasswordFile.load(password_file) if isinstance(password_file, (str, Path))
                          else password_file)
        self.acl = AccessControl.load(acl_file) if isinstance(acl_file, (str, Path)) else acl_file
        self.allow_anonymous = self.passwords is None if allow_anonymous is None else allow_anonymous
        self.max_packet_size = min(max_packet_size, p.VARINT_MAX)
        self.max_pending_messages = max_pending_messages
        self.max_backlog_bytes = max_backlog_bytes
        self.connect_timeout = connect_timeout
        self.max_session_expiry = max_session_expiry
        self.max_offline_sessions = max_offline_sessions
        self.ssl_context = ssl_context
        self.receive_maximum = receive_maximum
        self.topic_alias_maximum = topic_alias_maximum
        self.stats = BrokerStats()
        #: Every session by client id, connected (``writer`` set) or kept while away.
        self.sessions: dict[str, Session] = {}
        self.shared_groups: dict[str, _SharedGroup] = {}
        self.retained: dict[str, Message] = {}
        self._server: asyncio.base_events.Server | None = None
        self._tasks: set[asyncio.Task] = set()
        self._stopping = False

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("the broker has no port until 'await broker.start()'")
        return self._server.sockets[0].getsockname()[1]

    async def start(self) -> "EmbeddedBroker":
        try:
            self._server = await asyncio.start_server(self._on_connection, self.host,
                                                      self._requested_port, ssl=self.ssl_context)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot listen on {self.host}:{self._requested_port} "
                                     f"({exc.strerror}); pick another port or stop what uses it") from None
        self._stopping = False
        log.info("embedded MQTT broker listening on %s:%d%s (auth: %s, acl: %s)", self.host,
                 self.port, " with TLS" if self.ssl_context else "",
                 self.passwords.source if self.passwords else "none",
                 self.acl.source if self.acl else "none")
        return self

    async def stop(self) -> None:
        if self._server is None:
            return
        self._stopping = True
        self._server.close()
        for session in list(self.sessions.values()):
            session.close(p.Reason.SERVER_SHUTTING_DOWN)
            if session.writer is None:
                self._end_session(session, publish_pending_will=False)     # kept, not saved
        for task in list(self._tasks):
            task.cancel()
        if self._tasks:
            await asyncio.wait(list(self._tasks), timeout=5.0)
        await self._server.wait_closed()
        self._server = None
        log.info("embedded MQTT broker stopped")

    async def __aenter__(self) -> "EmbeddedBroker":
        return await self.start()

    async def __aexit__(self, *exc_info) -> None:
        await self.stop()

    async def _on_connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.stats.connections_accepted += 1
        sock = writer.get_extra_info("socket")
        if sock is not None:
            # Replies are small and latency is the point: do not let Nagle hold them back
            # waiting for the client's delayed ACK.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        task = asyncio.current_task()
        self._tasks.add(task)
        try:
            await serve_connection(self, reader, writer)
        except Exception:       # a bug must cost one connection, never the broker
            log.exception("connection handler failed; that client is disconnected")
            writer.transport.abort()
        finally:
            self._tasks.discard(task)

    # -- sessions ----------------------------------------------------------------------------

    @staticmethod
    def _asked_expiry(connect: p.Connect) -> int:
        """The Session Expiry Interval a CONNECT asks for: its property in v5, "forever"
        for a 3.1.1 clean session 0 (the broker grants at most ``max_session_expiry``)."""
        if connect.protocol_level == p.MQTT_5:
            return p.prop_get(connect.properties, p.Prop.SESSION_EXPIRY_INTERVAL, 0)
        return 0 if connect.clean_start else p.SESSION_NEVER_EXPIRES

    def open_session(self, connect: p.Connect, client_id: str, writer: asyncio.StreamWriter,
                     rules) -> tuple[Session, bool]:
        """The session an accepted CONNECT gets, and whether it was resumed (Session
        Present). A connection already using ``client_id`` is closed with 0x8E; its Will
        goes out unless the session lives on and the Will has a delay. Clean Start 1 ends
        any old session (its Will, if pending, goes out now); Clean Start 0 resumes it."""
        old = self.sessions.get(client_id)
        resumed = None
        if old is not None:
            # A kept session holds messages its owner's ACL let through: only the same user
            # name resumes it; anyone else with that client id starts afresh (the old ends).
            session_ends = (connect.clean_start or not old.expiry_interval
                            or old.username != connect.username)
            if old.writer is not None:
                log.info("client id %r connected again: closing the older connection (0x8E)",
                         client_id)
                self._kick(old, p.Reason.SESSION_TAKEN_OVER)
                will = old.detach()         # the old task finds its session taken and stops
                # The Will waits for its delay only if the session lives on (v5.0 3.1.3.2.2):
                # a resumed session then cancels it; an ended one sends it now.
                if will is not None and (session_ends or _will_delay(will) == 0):
                    self._publish_will(old, will)
            for timer in old.timers:
                timer.cancel()
            old.timers.clear()
            if session_ends:
                if old.username != connect.username and not connect.clean_start:
                    log.info("client id %r: user %r does not resume the session of user %r",
                             client_id, connect.username, old.username)
                self._end_session(old, publish_pending_will=True)
            else:
                old.pending_will = None     # back before its Will Delay passed: not sent
                resumed = old
        session = resumed or Session(client_id, stats=self.stats,
                                     max_pending_messages=self.max_pending_messages,
                                     max_backlog_bytes=self.max_backlog_bytes,
                                     on_overflow=self._slow_consumer)
        session.attach(connect, writer, rules, asyncio.current_task())
        session.asked_expiry = self._asked_expiry(connect)
        session.expiry_interval = min(session.asked_expiry, self.max_session_expiry)
        self.sessions[client_id] = session
        if resumed is not None:
            self.stats.sessions_resumed += 1
        self._count_sessions()
        return session, resumed is not None

    def connection_ended(self, session: Session, writer: asyncio.StreamWriter,
                         publish_will: bool) -> None:
        """The connection serving ``session`` on ``writer`` has ended. The session is
        kept for ``expiry_interval`` seconds (its Will after the Will Delay, or when it
        expires if that comes first), or ended now."""
        if session.writer is not writer:
            return              # taken over by a newer connection, which has it now
        will = session.detach()
        if not publish_will:
            will = None
        if not session.expiry_interval or self._stopping:
            self._end_session(session, publish_pending_will=False)
            if will is not None:
                self._publish_will(session, will)
            return
        loop = asyncio.get_running_loop()
        if will is not None:
            delay = min(_will_delay(will), session.expiry_interval)
            if delay == 0:
                self._publish_will(session, will)
            else:
                session.pending_will = will
                session.timers.append(loop.call_later(delay, self._will_delay_passed, session))
        session.timers.append(loop.call_later(session.expiry_interval, self._expire, session))
        log.info("client %r away: its session is kept for %d s", session.client_id,
                 session.expiry_interval)
        self._count_sessions()
        offline = [s for s in self.sessions.values() if s.writer is None]
        if len(offline) > self.max_offline_sessions:
            oldest = min(offline, key=lambda s: s.offline_since)
            log.warning("more than %d offline sessions: ending the one away longest (%r)",
                        self.max_offline_sessions, oldest.client_id)
            self._expire(oldest)

    def _will_delay_passed(self, session: Session) -> None:
        will, session.pending_will = session.pending_will, None
        if will is not None:
            self._publish_will(session, will)

    def _expire(self, session: Session) -> None:
        if self.sessions.get(session.client_id) is not session or session.writer is not None:
            return
        log.info("session of %r expired", session.client_id)
        self.stats.sessions_expired += 1
        self._end_session(session, publish_pending_will=True)

    def _end_session(self, session: Session, publish_pending_will: bool) -> None:
        will = session.pending_will
        for key in session.shared:
            self._leave_shared_group(session, key)
        session.discard()
        if self.sessions.get(session.client_id) is session:
            del self.sessions[session.client_id]
        self._count_sessions()
        if publish_pending_will and will is not None:
            self._publish_will(session, will)

    def _count_sessions(self) -> None:
        connected = sum(1 for s in self.sessions.values() if s.writer is not None)
        self.stats.clients_connected = connected
        self.stats.sessions_offline = len(self.sessions) - connected

    def _publish_will(self, session: Session, will: p.Will) -> None:
        if self._stopping:
            return
        if session.rules is not None and not session.rules.may_publish(will.topic):
            self.stats.acl_denied_publishes += 1
            log.info("will of %r on %r not published: the ACL forbids it",
                     session.client_id, will.topic)
            return
        log.info("publishing the will of %r on %r", session.client_id, will.topic)
        props = p.props_without(will.properties, p.Prop.WILL_DELAY_INTERVAL)
        self.publish(Message(will.topic, will.payload, will.qos, will.retain, props), None)

    def _kick(self, session: Session, reason: int) -> None:
        session.close(reason)
        if session.task is not None and not session.task.done():
            session.task.cancel()

    def _slow_consumer(self, session: Session) -> None:
        self.stats.slow_consumer_disconnects += 1
        self._kick(session, p.Reason.QUOTA_EXCEEDED)

    # -- routing -------------------------------------------------------------------------------

    def publish(self, message: Message, publisher: Session | None) -> None:
        """Route ``message`` to every matching subscription, and keep it if retained."""
        self.stats.messages_received += 1
        if message.retain:
            if message.payload:
                self.retained[message.topic] = message
            else:
                self.retained.pop(message.topic, None)     # an empty retained message clears
        for session in list(self.sessions.values()):
            self._offer(session, message, publisher)
        if self.shared_groups:
            self._offer_shared(message)

    def _offer(self, session: Session, message: Message, publisher: Session | None) -> None:
        # Overlapping subscriptions deliver one copy at the highest granted QoS, carrying
        # every matching subscription identifier (v5.0 section 3.3.4).
        granted, retain_as_published, identifiers = -1, False, []
        for subscription in session.subscriptions.values():
            if not levels_match(subscription.levels, message.levels):
                continue
            if subscription.options.no_local and session is publisher:
                continue
            granted = max(granted, subscription.options.qos)
            retain_as_published |= subscription.options.retain_as_published
            if subscription.identifier is not None:
                identifiers.append(subscription.identifier)
        if granted < 0:
            return
        if session.rules is not None and not session.rules.may_read(message.topic):
            return
        session.deliver(message, min(message.qos, granted), message.retain and retain_as_published,
                        identifiers)

    # -- shared subscriptions (v5.0 section 4.8.2) ------------------------------------------

    def join_shared_group(self, session: Session, key: str, subscription: Subscription) -> None:
        """``session`` subscribes to ``$share/<group>/<filter>`` (``key``)."""
        session.shared[key] = subscription
        group = self.shared_groups.setdefault(key, _SharedGroup(subscription.levels))
        if session not in group.members:
            group.members.append(session)

    def _leave_shared_group(self, session: Session, key: str) -> None:
        group = self.shared_groups.get(key)
        if group is None:
            return
        if session in group.members:
            group.members.remove(session)
        if not group.members:
            del self.shared_groups[key]

    def leave_shared_group(self, session: Session, key: str) -> bool:
        """Unsubscribe ``key``; False if ``session`` had no such subscription."""
        if session.shared.pop(key, None) is None:
            return False
        self._leave_shared_group(session, key)
        return True

    def _offer_shared(self, message: Message) -> None:
        """One member of each matching group gets the message, in turn: the next connected
        one that may read it, or, when none is connected, the next one whose kept session
        queues it."""
        for key, group in list(self.shared_groups.items()):
            if not levels_match(group.levels, message.levels):
                continue
            members = group.members
            count = len(members)
            chosen = None
            for connected_only in (True, False):
                for step in range(count):
                    member = members[(group.turn + step) % count]
                    if connected_only and not member.connected:
                        continue
                    if member.rules is not None and not member.rules.may_read(message.topic):
                        continue
                    chosen, group.turn = member, (group.turn + step + 1) % count
                    break
                if chosen is not None:
                    break
            if chosen is None:
                continue
            subscription = chosen.shared[key]
            ids = [subscription.identifier] if subscription.identifier is not None else []
            chosen.deliver(message, min(message.qos, subscription.options.qos),
                           message.retain and subscription.options.retain_as_published, ids)

    def send_retained(self, session: Session, subscription: Subscription) -> None:
        """The retained messages a new subscription matches; their retain flag is always set."""
        now = time.monotonic()
        for topic, message in list(self.retained.items()):
            left = message.expiry_left(now)
            if left is not None and left <= 0:
                del self.retained[topic]
                continue
            if not levels_match(subscription.levels, message.levels):
                continue
            if session.rules is not None and not session.rules.may_read(topic):
                continue
            ids = [subscription.identifier] if subscription.identifier is not None else []
            session.deliver(message, min(message.qos, subscription.options.qos), True, ids)


@dataclass
class _SharedGroup:
    """The sessions subscribed to one ``$share/<group>/<filter>``, and whose turn is next."""

    levels: tuple[str, ...]
    members: list[Session] = field(default_factory=list)
    turn: int = 0


def _will_delay(will: p.Will) -> int:
    return p.prop_get(will.properties, p.Prop.WILL_DELAY_INTERVAL, 0)
