"""EmbeddedBroker: the MQTT v5 / 3.1.1 broker hand-daemon runs when no --mqtt URL is given.

So that one command brings up a working rig service, without installing or configuring
Mosquitto, while speaking what the daemon's API needs (MQTT v5 Response Topic +
Correlation Data) and reading Mosquitto's own password and ACL files, so a deployment can
move to a real Mosquitto by pointing --mqtt at it with the same files.

    async with EmbeddedBroker("127.0.0.1", 0, password_file=..., acl_file=...) as broker:
        print(broker.port)

Everything runs on the caller's event loop. Routing is a scan of the connected sessions'
subscriptions (a rig has a handful of clients, so a trie would buy nothing). Sessions are
not persistent; see docs/embedded_broker.md for what is and is not supported.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import ssl
import time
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
                 password_file: Path | None = None, acl_file: Path | None = None,
                 allow_anonymous: bool | None = None,
                 max_packet_size: int = 1 << 20,
                 max_pending_messages: int = 1000,
                 max_backlog_bytes: int = 8 << 20,
                 connect_timeout: float = 10.0,
                 ssl_context: ssl.SSLContext | None = None):
        """``password_file``/``acl_file`` are Mosquitto's formats (read now, so a bad file
        fails here with the line to fix). ``allow_anonymous`` defaults to True without a
        password file and False with one, as Mosquitto 2 behaves once a password file is
        configured. A client is disconnected with 0x97 once more than
        ``max_pending_messages`` messages or ``max_backlog_bytes`` bytes wait for it.
        ``ssl_context`` (a server context with its certificate loaded) makes it MQTT over
        TLS, for clients on other machines (mqtts://)."""
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} is not a TCP port (0..65535; 0 picks a free one)")
        if max_packet_size < 64:
            raise ValueError(f"max_packet_size {max_packet_size} is too small (at least 64 bytes)")
        if allow_anonymous is False and password_file is None:
            raise ValueError("allow_anonymous=False needs a password_file to check names "
                             "against (make one with: mosquitto_passwd -c FILE USER)")
        self.host = host
        self._requested_port = port
        self.passwords = PasswordFile.load(password_file) if password_file is not None else None
        self.acl = AccessControl.load(acl_file) if acl_file is not None else None
        self.allow_anonymous = self.passwords is None if allow_anonymous is None else allow_anonymous
        self.max_packet_size = min(max_packet_size, p.VARINT_MAX)
        self.max_pending_messages = max_pending_messages
        self.max_backlog_bytes = max_backlog_bytes
        self.connect_timeout = connect_timeout
        self.ssl_context = ssl_context
        self.receive_maximum = 1024         # QoS 2 messages a client may have unreleased
        self.topic_alias_maximum = 32
        self.stats = BrokerStats()
        self.sessions: dict[str, Session] = {}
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

    def _register(self, session: Session) -> None:
        old = self.sessions.get(session.client_id)
        if old is not None:
            log.info("client id %r connected again: closing the older connection (0x8E)",
                     session.client_id)
            self._kick(old, p.Reason.SESSION_TAKEN_OVER)
        self.sessions[session.client_id] = session
        self.stats.clients_connected = len(self.sessions)

    def _session_ended(self, session: Session, publish_will: bool) -> None:
        session.close()
        if self.sessions.get(session.client_id) is session:
            del self.sessions[session.client_id]
        self.stats.clients_connected = len(self.sessions)
        will = session.will
        if publish_will and will is not None and not self._stopping:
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
