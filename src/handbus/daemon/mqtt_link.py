"""The daemon's MQTT v5 session (aiomqtt): requests in, replies/status/events/telemetry out.

- Last will: ``{"api": 1, "rig": id, "state": "offline"}`` retained on the status topic, so
  a daemon that dies (kill -9, cable pulled) reads offline to everyone; a clean stop
  publishes the same itself before disconnecting.
- Status is retained and republished on every change and on every (re)connect.
- It subscribes to its own rig's ``cmd/+`` only: another rig's commands never reach it.
- Its client id is random, made once per link (``session_client_id``) and published nowhere;
  replies go only to Response Topics under its rig's ``reply/`` (``topics.is_reply_topic``).
- Stop first: a message on ``cmd/estop`` calls ``on_estop`` the moment the link receives it
  (in aiomqtt's incoming queue, ``_StopFirstQueue``), before its payload is decoded and
  ahead of every request already waiting; ``on_request`` then answers it like any other.
- Retained commands: the subscription asks for Retain As Published (a retained command
  arrives with its retain flag, ``Request.retained``, for the daemon to refuse) and retain
  handling 2 (the broker does not replay stored retained commands at subscribe), and No
  Local (the daemon never hears its own publishes). The session is clean start with session
  expiry 0: nothing queued while the daemon was away is delivered late.
- Reconnects forever with exponential backoff (``min_backoff_s`` doubling to
  ``max_backoff_s``, back to the minimum after a successful connect).
- Outgoing queues are bounded. Telemetry: drop the oldest when full (a stale sample is worth
  less than a new one), counted in ``stats["telemetry_dropped"]``. Events: the same, counted.
  Replies to commands are never dropped for telemetry; they wait for the broker (a reply is
  only made for a command that arrived, so they cannot pile up while the broker is away;
  a hard cap of ``REPLY_CAP`` guards against a flood anyway, counted). Status is a single
  slot (only the newest matters).

Nothing here can block the control loop: publishing only appends to a deque and wakes the
writer task; the broker being away only means the queues fill and the oldest telemetry goes.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import secrets
import socket
import ssl
from collections import deque
from dataclasses import dataclass
from typing import Callable
from urllib.parse import unquote, urlsplit

import aiomqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.subscribeoptions import SubscribeOptions

from handbus.daemon.api import topics

log = logging.getLogger(__name__)

REPLY_CAP = 10_000
#: Messages handed to paho per write: enough to carry a burst, small enough to interleave replies.
BATCH = 200
DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}
#: paho does not set TCP_NODELAY: with Nagle's algorithm against the peer's delayed ACK every
#: small reply waits ~40 ms per hop for the previous segment's ACK (measured: a request/reply
#: round trip of 90 ms through Mosquitto on loopback, ~2 ms with it).
NO_DELAY = ((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),)


@dataclass(frozen=True)
class BrokerUrl:
    scheme: str
    host: str
    port: int
    username: str | None = None
    password: str | None = None

    @property
    def tls(self) -> bool:
        return self.scheme == "mqtts"

    def redacted(self) -> str:
        user = f"{self.username}:***@" if self.username else ""
        return f"{self.scheme}://{user}{self.host}:{self.port}"


def parse_broker_url(url: str) -> BrokerUrl:
    """``mqtt://user:pass@host:port`` or ``mqtts://...`` (default ports 1883 / 8883)."""
    parts = urlsplit(url)
    if parts.scheme not in DEFAULT_PORTS:
        raise ValueError(f"--mqtt {url!r}: the scheme must be mqtt:// or mqtts:// "
                         f"(e.g. mqtt://operator:secret@127.0.0.1:1883)")
    if not parts.hostname:
        raise ValueError(f"--mqtt {url!r}: no host (e.g. mqtt://127.0.0.1:1883)")
    try:
        port = parts.port or DEFAULT_PORTS[parts.scheme]
    except ValueError:
        raise ValueError(f"--mqtt {url!r}: the port must be a number 1..65535") from None
    return BrokerUrl(parts.scheme, parts.hostname, port,
                     unquote(parts.username) if parts.username else None,
                     unquote(parts.password) if parts.password else None)


@dataclass(frozen=True)
class TlsOptions:
    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    insecure: bool = False     # skip the host name check (a lab CA on an IP address)

    def params(self) -> aiomqtt.TLSParameters:
        return aiomqtt.TLSParameters(ca_certs=self.ca, certfile=self.cert, keyfile=self.key,
                                     cert_reqs=ssl.CERT_REQUIRED, tls_version=ssl.PROTOCOL_TLS_CLIENT)


@dataclass
class Request:
    """One command as it arrived: ``name`` from the topic, the raw payload, and where
    (and with which correlation data) the reply goes. ``retained``: it came with the retain
    flag (published retained, or a broker replaying a stored one); ``stopped``: an estop
    whose ``on_estop`` already ran on receipt."""

    name: str
    payload: bytes
    response_topic: str | None
    correlation_data: bytes | None
    retained: bool = False
    stopped: bool = False


#: How the daemon subscribes to its commands (MQTT v5 subscription options): QoS 1; Retain
#: As Published, so a retained command is told from a live one; retain handling 2, so the
#: broker sends no stored retained command at subscribe; No Local, so nothing the daemon
#: publishes itself comes back to it as a command.
COMMAND_SUBSCRIPTION = SubscribeOptions(qos=1, noLocal=True, retainAsPublished=True,
                                        retainHandling=SubscribeOptions.RETAIN_DO_NOT_SEND)


def _clean_session() -> dict:
    """aiomqtt.Client arguments for a session that starts clean every time and ends with the
    connection (session expiry 0): the broker keeps nothing for the daemon while it is away,
    so no command published meanwhile reaches it late."""
    props = Properties(PacketTypes.CONNECT)
    props.SessionExpiryInterval = 0
    return {"clean_start": True, "properties": props}


class _StopFirstQueue(asyncio.Queue):
    """aiomqtt's incoming-message queue, with the e-stop taken out of line: a message on the
    estop topic runs ``stop(message)`` synchronously as it is put (from paho's receive
    callback, before anything decodes it) and goes to the front of the queue for its reply;
    every other message waits its turn."""

    def __init__(self, maxsize: int = 0, *, estop_topic: str, stop: Callable[[aiomqtt.Message], None]):
        super().__init__(maxsize)
        self._estop_topic = estop_topic
        self._stop = stop

    def _put(self, message: aiomqtt.Message) -> None:
        if str(message.topic) == self._estop_topic:
            self._stop(message)
            self._queue.appendleft(message)
        else:
            self._queue.append(message)


def session_client_id() -> str:
    """The daemon's client id: 128 random bits, published nowhere (not in the status, not in
    any topic), so no client can name the daemon's session to take it over (Mosquitto 2.0 lets
    any authenticated client take over any client id). One per link, the same at every
    reconnect: the reconnect then takes over a half-dead earlier connection at once, whose
    offline will is published before the new status; a new id would leave that connection to
    time out later and its will would overwrite the ready status."""
    return f"hand-daemon-{secrets.token_hex(16)}"


def _json(payload: dict) -> bytes:
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


class MqttLink:
    def __init__(self, url: BrokerUrl, rig: str, *, on_request: Callable[[Request], None],
                 status: Callable[[], dict], on_estop: Callable[[Request], None] | None = None,
                 tls: TlsOptions | None = None,
                 telemetry_queue: int = 2000, event_queue: int = 500, keepalive_s: int = 10,
                 min_backoff_s: float = 0.2, max_backoff_s: float = 5.0):
        """``on_estop(request)`` is called synchronously for every message on ``cmd/estop``
        as it is received, before its payload is decoded (the request's payload is raw
        bytes, anything at all); ``on_request(request)`` afterwards for every command,
        the estop included, to answer it."""
        self.url = url
        self.rig = topics.check_rig_id(rig)
        self._on_request = on_request
        self._on_estop = on_estop
        self._estop_topic = topics.command(self.rig, "estop")
        self._stopped_on_receipt: set[int] = set()      # id() of estop messages on_estop stopped
        self._status = status
        self._tls = tls if (tls is not None or not url.tls) else TlsOptions()
        self._keepalive = keepalive_s
        self._client_id = session_client_id()      # in no status, topic or reply
        self.min_backoff_s, self.max_backoff_s = min_backoff_s, max_backoff_s
        self._telemetry: deque[tuple[str, bytes]] = deque(maxlen=telemetry_queue)
        self._events: deque[tuple[str, bytes]] = deque(maxlen=event_queue)
        self._replies: deque[tuple[str, bytes, bytes | None]] = deque()
        self._status_dirty = True
        self._wake = asyncio.Event()
        self._client: aiomqtt.Client | None = None
        self._closing = False
        self._task: asyncio.Task | None = None
        self.connected = asyncio.Event()
        self.stats = {"connects": 0, "disconnects": 0, "published": 0, "requests": 0,
                      "telemetry_dropped": 0, "events_dropped": 0, "replies_dropped": 0, "ignored": 0,
                      "replies_refused": 0, "estops": 0, "retained": 0}
        self.last_error: str | None = None

    # -- what the daemon calls (never blocks) ---------------------------------------------
    def publish_telemetry(self, device: str, message: dict) -> None:
        if len(self._telemetry) == self._telemetry.maxlen:
            self.stats["telemetry_dropped"] += 1
        self._telemetry.append((topics.telemetry(self.rig, device), _json(message)))
        self._wake.set()

    def publish_event(self, kind: str, message: dict) -> None:
        if len(self._events) == self._events.maxlen:
            self.stats["events_dropped"] += 1
        self._events.append((topics.event(self.rig, kind), _json(message)))
        self._wake.set()

    def reply(self, request: Request, payload: dict) -> None:
        if not request.response_topic:
            return   # the contract asks for a Response Topic; without one nobody listens
        if not topics.is_reply_topic(self.rig, request.response_topic):
            # A Response Topic of status, cmd/ or another rig would have the daemon publish
            # there with its own rights (a forged status, a command to itself): never.
            self.stats["replies_refused"] += 1
            log.warning("%s: Response Topic %r is not under %s: no reply sent", request.name,
                        request.response_topic[:200], topics.reply(self.rig))
            return
        if len(self._replies) >= REPLY_CAP:
            self.stats["replies_dropped"] += 1
            log.error("reply queue full (%d): dropping the reply to %s", REPLY_CAP, request.name[:64])
            return
        try:
            body = _json(payload)
        except (TypeError, ValueError) as exc:      # a result with NaN or a foreign type: still an answer
            log.error("reply to %s cannot be encoded (%s): %r", request.name[:64], exc, payload)
            body = _json({"ok": False, "error": {"code": "internal", "message": f"{request.name[:64]}: the reply "
                                                 f"could not be encoded as JSON ({exc}); this is a bug"}})
        self._replies.append((request.response_topic, body, request.correlation_data))
        self._wake.set()

    def status_changed(self) -> None:
        self._status_dirty = True
        self._wake.set()

    @property
    def backlog(self) -> dict:
        return {"telemetry": len(self._telemetry), "events": len(self._events), "replies": len(self._replies)}

    # -- session ---------------------------------------------------------------------------
    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="mqtt-link")

    def _make_client(self) -> aiomqtt.Client:
        offline = _json({"api": topics.API_VERSION, "rig": self.rig, "state": "offline"})
        will = aiomqtt.Will(topics.status(self.rig), offline, qos=1, retain=True)
        kwargs = _clean_session()
        if self._tls is not None:
            kwargs["tls_params"] = self._tls.params()
            if self._tls.insecure:
                kwargs["tls_insecure"] = True
        client = aiomqtt.Client(self.url.host, self.url.port, username=self.url.username,
                                password=self.url.password, identifier=self._client_id,
                                protocol=aiomqtt.ProtocolVersion.V5, will=will, keepalive=self._keepalive,
                                max_queued_outgoing_messages=1000, timeout=5, socket_options=NO_DELAY,
                                queue_type=functools.partial(_StopFirstQueue, estop_topic=self._estop_topic,
                                                             stop=self._stop_on_receipt), **kwargs)
        client.pending_calls_threshold = 2 * BATCH + 10     # a batch in flight is expected, not a warning
        return client

    async def _run(self) -> None:
        delay = self.min_backoff_s
        while not self._closing:
            client = self._make_client()
            try:
                async with client:
                    self._client = client
                    self.stats["connects"] += 1
                    delay = self.min_backoff_s
                    await client.subscribe(topics.command(self.rig), options=COMMAND_SUBSCRIPTION)
                    self.connected.set()
                    self.last_error = None
                    # The client id goes only to this log (-v), never to MQTT: knowing it does
                    # not let another account take the session over (the broker refuses, 0x85).
                    log.info("connected to %s as %r (user %r), serving %s", self.url.redacted(), self._client_id,
                             self.url.username, topics.command(self.rig))
                    self._status_dirty = True
                    self._wake.set()
                    await self._serve(client)
            except aiomqtt.MqttError as exc:
                self.last_error = str(exc)
                log.warning("MQTT %s: %s; retrying in %.1f s", self.url.redacted(), exc, delay)
            except asyncio.CancelledError:
                raise
            except Exception as exc:     # a bug must not end the link for good
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.exception("MQTT link failed; retrying in %.1f s", delay)
            finally:
                if self.connected.is_set():
                    self.stats["disconnects"] += 1
                self.connected.clear()
                self._client = None
            if self._closing:
                break
            await asyncio.sleep(delay)
            delay = min(delay * 2.0, self.max_backoff_s)

    async def _serve(self, client: aiomqtt.Client) -> None:
        reader = asyncio.create_task(self._reader(client))
        writer = asyncio.create_task(self._writer(client))
        try:
            done, _ = await asyncio.wait({reader, writer}, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                task.result()
        finally:
            for task in (reader, writer):
                task.cancel()
            await asyncio.gather(reader, writer, return_exceptions=True)

    def _request(self, message: aiomqtt.Message, name: str) -> Request:
        props = message.properties
        response_topic = getattr(props, "ResponseTopic", None) if props is not None else None
        correlation = getattr(props, "CorrelationData", None) if props is not None else None
        payload = message.payload if isinstance(message.payload, bytes) else (
            str(message.payload).encode() if message.payload is not None else b"")
        return Request(name, payload, response_topic, correlation, retained=bool(message.retain))

    def _stop_on_receipt(self, message: aiomqtt.Message) -> None:
        """The estop's stop, inside paho's receive callback: nothing here may raise into it."""
        self.stats["estops"] += 1
        if self._on_estop is None:
            return
        try:
            self._on_estop(self._request(message, "estop"))
        except Exception:
            log.exception("on_estop failed; the request handler stops the rig instead")
        else:
            self._stopped_on_receipt.add(id(message))

    async def _reader(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            name = topics.command_name(self.rig, str(message.topic))
            if name is None:
                self.stats["ignored"] += 1
                continue
            request = self._request(message, name)
            if id(message) in self._stopped_on_receipt:
                self._stopped_on_receipt.discard(id(message))
                request.stopped = True
            self.stats["requests"] += 1
            if request.retained:
                self.stats["retained"] += 1
            try:
                self._on_request(request)
            except Exception:
                log.exception("request handler failed for %s", name[:64])

    async def _writer(self, client: aiomqtt.Client) -> None:
        """Status first, then replies, events, telemetry, each in batches: a batch is handed
        to paho at once (one socket write for many messages) and awaited together, so the
        rate is not one event-loop round trip per message. Each round gives every non-empty
        queue one batch, in that order: a steady stream of replies (a command flood) delays
        events and telemetry by a batch, never starves them."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._status_dirty or self._replies or self._events or self._telemetry:
                if self._status_dirty:
                    self._status_dirty = False
                    await client.publish(topics.status(self.rig), _json(self._status()), qos=1, retain=True)
                    self.stats["published"] += 1
                if self._replies:
                    await self._publish_batch(client, self._replies, qos=1, keep_failed=True)
                if self._events:
                    await self._publish_batch(client, self._events, qos=1, keep_failed=True)
                if self._telemetry:
                    await self._publish_batch(client, self._telemetry, qos=0, keep_failed=False)

    async def _publish_batch(self, client: aiomqtt.Client, queue: deque, *, qos: int, keep_failed: bool) -> None:
        batch = [queue.popleft() for _ in range(min(BATCH, len(queue)))]
        calls = []
        for item in batch:
            topic, body = item[0], item[1]
            props = None
            if len(item) > 2 and item[2] is not None:
                props = Properties(PacketTypes.PUBLISH)
                props.CorrelationData = item[2]
            calls.append(client.publish(topic, body, qos=qos, properties=props))
        results = await asyncio.gather(*calls, return_exceptions=True)
        # A message paho refuses by itself (a bad topic, too large) would fail again in every
        # session: drop it, so one bad message cannot keep the link reconnecting for ever.
        refused = [(item, r) for item, r in zip(batch, results)
                   if isinstance(r, Exception) and not isinstance(r, aiomqtt.MqttError)]
        for item, exc in refused:
            log.error("dropping a message paho refuses on %r: %s", item[0][:80], exc)
            self.stats["replies_dropped" if keep_failed else "telemetry_dropped"] += 1
        results = [None if isinstance(r, Exception) and not isinstance(r, aiomqtt.MqttError) else r for r in results]
        failed = [item for item, r in zip(batch, results) if isinstance(r, BaseException)]
        self.stats["published"] += len(batch) - len(failed) - len(refused)
        if not failed:
            return
        if keep_failed:          # back to the front, in order, for the next session
            queue.extendleft(reversed(failed))
        else:
            self.stats["telemetry_dropped"] += len(failed)
        first = next(r for r in results if isinstance(r, BaseException))
        raise first if isinstance(first, aiomqtt.MqttError) else aiomqtt.MqttError(str(first))

    async def close(self, timeout_s: float = 2.0) -> None:
        """Publish offline (retained) if connected, then disconnect and stop reconnecting."""
        self._closing = True
        client = self._client
        if client is not None and self.connected.is_set():
            offline = _json({"api": topics.API_VERSION, "rig": self.rig, "state": "offline"})
            try:
                await asyncio.wait_for(client.publish(topics.status(self.rig), offline, qos=1, retain=True), timeout_s)
            except (aiomqtt.MqttError, asyncio.TimeoutError) as exc:
                log.warning("could not publish offline: %s", exc)
        if self._task is not None:
            self._task.cancel()
            try:
                await asyncio.wait_for(self._task, timeout_s)
            except (asyncio.CancelledError, asyncio.TimeoutError, Exception):
                pass
