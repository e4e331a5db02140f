"""A small MQTT v5 client of hand-daemon's API, for handctl and tests.

    from handbus.handctl.tools.daemon_client import DaemonClient, DaemonError

    async with DaemonClient(url, rig="reference") as daemon:      # url: --mqtt or HANDBUS_MQTT_URL
        info = await daemon.request("info")                       # the result dict
        await daemon.request("jog", {"axis": "gripper", "velocity": 1.0})
        async for device, sample in daemon.telemetry("ft_left"):  # or "+" for every device
            ...

Requests follow the shared contract (handbus.daemon.api.topics): PUBLISH to
``handbus/v1/<rig>/cmd/<command>`` with the JSON parameters, an MQTT v5 Response Topic
(``handbus/v1/<rig>/reply/<client id>``) and a Correlation Data of our own; the daemon
answers there with ``{"ok": true, "result": ...}`` or ``{"ok": false, "error": {"code",
"message"}}``. An error answer raises DaemonError carrying the daemon's code and message;
no answer within the timeout, or no broker, raises DaemonUnavailable saying what to check.

One background task reads the connection and routes each message: replies to the waiting
request (by correlation data), everything else to the telemetry/status subscribers'
bounded queues (a slow reader loses the oldest telemetry, never blocks the connection).

The broker URL: ``mqtt://[user:pass@]host[:port]`` or ``mqtts://...`` (TLS, system CAs;
``?ca=/path/ca.crt`` for a private CA, ``&insecure=1`` to skip the host name check), from
``--mqtt`` or the ``HANDBUS_MQTT_URL`` environment variable, else mqtt://localhost:1883
(where ``hand-daemon``'s embedded broker listens by default).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
import ssl
from collections.abc import AsyncIterator
from dataclasses import dataclass
from urllib.parse import parse_qs, unquote, urlsplit

from handbus.daemon.api import topics
from handbus.cli_common import BadInput
from handbus.errors import HandbusError

__all__ = ["DaemonClient", "DaemonError", "DaemonUnavailable", "BrokerAddress", "parse_mqtt_url",
           "mqtt_url", "add_daemon_arguments", "DEFAULT_URL"]

DEFAULT_URL = "mqtt://localhost:1883"
ENV_URL = "HANDBUS_MQTT_URL"


class DaemonError(HandbusError):
    """The daemon answered a request with an error: ``code`` (snake_case) and its message."""

    def __init__(self, command: str, code: str, message: str):
        super().__init__(f"{command}: {message} ({code})")
        self.command = command
        self.code = code
        self.message = message


class DaemonUnavailable(HandbusError):
    """No broker at the address, or no daemon answering for the rig: the message says which."""


@dataclass(frozen=True)
class BrokerAddress:
    host: str
    port: int
    username: str | None = None
    password: str | None = None
    tls: bool = False
    ca_file: str | None = None
    insecure: bool = False

    def describe(self) -> str:
        who = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{who}{self.host}:{self.port}"


def mqtt_url(given: str | None = None) -> str:
    """The broker URL to use: ``given`` (--mqtt), else $HANDBUS_MQTT_URL, else the default."""
    return given or os.environ.get(ENV_URL) or DEFAULT_URL


def parse_mqtt_url(url: str) -> BrokerAddress:
    """``mqtt://user:pass@host:port`` -> BrokerAddress; BadInput saying what is wrong."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts"):
        raise BadInput(f"--mqtt {url!r}: use mqtt://[user:pass@]host[:port] or mqtts://... "
                       f"(scheme {parts.scheme or 'missing'!r})")
    try:
        port = parts.port
    except ValueError:
        raise BadInput(f"--mqtt {url!r}: the port must be a number 1..65535") from None
    if not parts.hostname:
        raise BadInput(f"--mqtt {url!r}: no host name (mqtt://localhost:1883)")
    query = parse_qs(parts.query)
    tls = parts.scheme == "mqtts"
    return BrokerAddress(
        host=parts.hostname, port=port or (8883 if tls else 1883),
        username=unquote(parts.username) if parts.username else None,
        password=unquote(parts.password) if parts.password else None,
        tls=tls, ca_file=query.get("ca", [None])[0],
        insecure=query.get("insecure", ["0"])[0] in ("1", "true", "yes"))


def add_daemon_arguments(parser) -> None:
    """--mqtt and --rig-id (which daemon to talk to) for a handctl command."""
    parser.add_argument("--mqtt", metavar="URL",
                        help=f"broker of the daemon: mqtt://user:pass@host:port or mqtts://... "
                             f"(default: ${ENV_URL}, else {DEFAULT_URL})")
    parser.add_argument("--rig-id", metavar="ID",
                        help="the daemon's rig id (default: the --rig file's [rig] name, else the one "
                             "daemon found on the broker)")
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S",
                        help="seconds to wait for the daemon's answer (default 5; long commands such as "
                             "grasp, enable and tare, which answer when done, wait at least 60)")


def _tls_context(address: BrokerAddress) -> ssl.SSLContext | None:
    if not address.tls:
        return None
    ctx = ssl.create_default_context(cafile=address.ca_file)
    if address.insecure:
        ctx.check_hostname = False
    return ctx


class _Subscription:
    """Messages matching a filter, in a bounded queue (oldest dropped when full)."""

    def __init__(self, pattern: str, maxsize: int):
        self.pattern = pattern
        self.queue: asyncio.Queue = asyncio.Queue(maxsize)
        self.dropped = 0

    def offer(self, item) -> None:
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
                self.dropped += 1
        self.queue.put_nowait(item)


class DaemonClient:
    """Requests to and telemetry from the hand-daemon serving ``rig`` (see module docstring).

    ``rig=None``: find it: the one rig with a retained status on the broker (DaemonUnavailable
    if none or several answer, naming them).
    """

    def __init__(self, url: str | None = None, *, rig: str | None = None, timeout_s: float = 5.0,
                 client_id: str | None = None):
        self.url = mqtt_url(url)
        self.address = parse_mqtt_url(self.url)
        if rig is not None:
            try:
                topics.check_rig_id(rig)
            except ValueError as exc:
                raise BadInput(str(exc)) from None
        self.rig = rig
        self.timeout_s = timeout_s
        self.client_id = client_id or f"handctl-{os.getpid()}-{secrets.token_hex(4)}"
        self._client = None
        self._stack: contextlib.AsyncExitStack | None = None
        self._reader: asyncio.Task | None = None
        self._pending: dict[bytes, tuple[str, asyncio.Future]] = {}
        self._subs: list[_Subscription] = []
        self._reply_topic: str | None = None

    # -- connection ---------------------------------------------------------------------
    async def __aenter__(self) -> "DaemonClient":
        import aiomqtt

        a = self.address
        client = aiomqtt.Client(a.host, a.port, username=a.username, password=a.password,
                                identifier=self.client_id, protocol=aiomqtt.ProtocolVersion.V5,
                                tls_context=_tls_context(a), timeout=self.timeout_s)
        stack = contextlib.AsyncExitStack()
        try:
            await stack.enter_async_context(client)
        except aiomqtt.MqttError as exc:
            raise DaemonUnavailable(f"cannot reach the MQTT broker at {a.describe()}: {exc} "
                                    f"(is hand-daemon running? give its broker with --mqtt URL "
                                    f"or ${ENV_URL})") from None
        self._client, self._stack = client, stack
        self._reader = asyncio.create_task(self._read_loop(), name="daemon-client-reader")
        try:
            if self.rig is None:
                self.rig = await self._discover_rig()
            self._reply_topic = topics.reply(self.rig, self.client_id)
            await client.subscribe(self._reply_topic, qos=1)
        except BaseException:
            await self.close()
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader
            self._reader = None
        for _command, fut in self._pending.values():
            if not fut.done():
                fut.set_exception(DaemonUnavailable("the connection to the broker was closed"))
        self._pending.clear()
        if self._stack is not None:
            stack, self._stack = self._stack, None
            with contextlib.suppress(Exception):
                await stack.aclose()

    async def _read_loop(self) -> None:
        import aiomqtt

        try:
            async for message in self._client.messages:
                self._route(message)
        except aiomqtt.MqttError as exc:
            for _command, fut in self._pending.values():
                if not fut.done():
                    fut.set_exception(DaemonUnavailable(f"lost the broker at {self.address.describe()}: {exc}"))

    def _route(self, message) -> None:
        topic = str(message.topic)
        if topic == self._reply_topic:
            corr = getattr(message.properties, "CorrelationData", None) if message.properties else None
            entry = self._pending.pop(bytes(corr), None) if corr is not None else None
            if entry is not None and not entry[1].done():
                entry[1].set_result(message.payload)
            return
        for sub in self._subs:
            if message.topic.matches(sub.pattern):
                sub.offer((topic, message.payload))

    # -- requests -----------------------------------------------------------------------
    async def request(self, command: str, params: dict | None = None, *, timeout_s: float | None = None) -> dict:
        """Send ``command`` with ``params``; the daemon's result dict, or DaemonError."""
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        if self._client is None:
            raise RuntimeError("use DaemonClient as `async with DaemonClient(...) as daemon:`")
        long = command in topics.LONG_COMMANDS
        if timeout_s is not None:
            timeout = timeout_s
        else:   # a long command answers when done: wait for that, not just for "is it there"
            timeout = max(self.timeout_s, topics.LONG_COMMAND_TIMEOUT_S) if long else self.timeout_s
        correlation = secrets.token_bytes(8)
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic = self._reply_topic
        props.CorrelationData = correlation
        fut = asyncio.get_running_loop().create_future()
        self._pending[correlation] = (command, fut)
        try:
            await self._client.publish(topics.command(self.rig, command), json.dumps(params or {}),
                                       qos=1, properties=props)
            raw = await asyncio.wait_for(fut, timeout)
        except asyncio.TimeoutError:
            raise DaemonUnavailable(f"{command}: no answer from a hand-daemon for rig '{self.rig}' "
                                    f"within {timeout:g} s on {self.address.describe()} "
                                    + (f"(a long command: it may still be working; see `handctl daemon "
                                       f"status`, raise --timeout)" if long else
                                       "(is it running with that rig id? --rig-id, --timeout)")) from None
        finally:
            self._pending.pop(correlation, None)
        try:
            answer = json.loads(raw)
        except (ValueError, TypeError):
            raise DaemonError(command, "bad_json", f"the daemon's answer is not JSON: {raw[:200]!r}") from None
        if not isinstance(answer, dict) or "ok" not in answer:
            raise DaemonError(command, "internal", f"unexpected answer shape: {answer!r:.200}")
        if not answer["ok"]:
            err = answer.get("error") or {}
            raise DaemonError(command, str(err.get("code", "internal")), str(err.get("message", "no message")))
        result = answer.get("result")
        return result if isinstance(result, dict) else {"value": result}

    # -- streams ------------------------------------------------------------------------
    @contextlib.asynccontextmanager
    async def _subscribed(self, pattern: str, maxsize: int):
        sub = _Subscription(pattern, maxsize)
        self._subs.append(sub)
        await self._client.subscribe(pattern, qos=0)
        try:
            yield sub
        finally:
            self._subs.remove(sub)
            if not any(s.pattern == pattern for s in self._subs):
                with contextlib.suppress(Exception):
                    await self._client.unsubscribe(pattern)

    async def telemetry(self, device: str = "+", *, maxsize: int = 10_000) -> AsyncIterator[tuple[str, dict]]:
        """(device, message dict) for each telemetry message of ``device`` ("+": all), as they come."""
        prefix = topics.telemetry(self.rig, "")
        async with self._subscribed(topics.telemetry(self.rig, device), maxsize) as sub:
            while True:
                topic, payload = await sub.queue.get()
                try:
                    sample = json.loads(payload)
                except (ValueError, TypeError):
                    continue
                if isinstance(sample, dict):
                    yield topic[len(prefix):], sample

    async def status(self, *, timeout_s: float | None = None) -> dict:
        """The daemon's retained status message (DaemonUnavailable if there is none)."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        async with self._subscribed(topics.status(self.rig), 4) as sub:
            try:
                _topic, payload = await asyncio.wait_for(sub.queue.get(), timeout)
            except asyncio.TimeoutError:
                raise DaemonUnavailable(f"no status of rig '{self.rig}' on {self.address.describe()} "
                                        f"within {timeout:g} s: no hand-daemon has run for it there") from None
        return json.loads(payload)

    async def _discover_rig(self) -> str:
        """The rig id of the one daemon whose retained status says it is not offline."""
        pattern = f"{topics.ROOT}/+/status"
        seen: dict[str, str] = {}
        async with self._subscribed(pattern, 256) as sub:
            # retained messages arrive right after the subscription: collect for a moment
            deadline = asyncio.get_running_loop().time() + min(1.0, self.timeout_s)
            while True:
                left = deadline - asyncio.get_running_loop().time()
                if left <= 0:
                    break
                try:
                    topic, payload = await asyncio.wait_for(sub.queue.get(), left)
                except asyncio.TimeoutError:
                    break
                rig = topic.split("/")[2]
                with contextlib.suppress(ValueError, TypeError, AttributeError):
                    seen[rig] = json.loads(payload).get("state", "?")
        live = sorted(r for r, state in seen.items() if state != "offline")
        if len(live) == 1:
            return live[0]
        if not live:
            raise DaemonUnavailable(f"no hand-daemon is running on {self.address.describe()}"
                                    + (f" (offline: {', '.join(sorted(seen))})" if seen else "")
                                    + "; start one (hand-daemon --rig RIG.toml), or use --direct")
        raise DaemonUnavailable(f"several daemons on {self.address.describe()}: {', '.join(live)}; "
                                f"choose one with --rig-id")
