"""Helpers for the embedded broker tests: real clients only.

- ``RawClient``: an MQTT client on a plain asyncio socket, built on the broker's own codec,
  for what aiomqtt will not do (malformed bytes, silence, dropping the socket, reading the
  exact reason codes);
- ``mosquitto_sub``/``mosquitto_pub``: the independent Mosquitto command-line clients, run
  as asyncio subprocesses so the broker keeps serving on the test's event loop;
- ``make_password_file``: a password file written by ``mosquitto_passwd -c -b``.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
from pathlib import Path

import aiomqtt

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

RIG = "rig1"
CMD = f"handbus/v1/{RIG}/cmd"
REPLY = f"handbus/v1/{RIG}/reply"

#: The accounts of the contract's example ACL (config/mosquitto/acl).
ACL_TEXT = """\
# anonymous clients get nothing
user operator
topic readwrite handbus/v1/#

user viewer
topic read handbus/v1/#
topic write handbus/v1/+/reply/#

user daemon
topic readwrite handbus/v1/#

pattern readwrite clients/%u/%c
"""
PASSWORDS = {"operator": "op-secret", "viewer": "view-secret", "daemon": "d-secret"}


def make_password_file(path: Path, users: dict[str, str] = PASSWORDS) -> Path:
    first = True
    for user, password in users.items():
        args = ["mosquitto_passwd"] + (["-c"] if first else []) + ["-b", str(path), user, password]
        subprocess.run(args, check=True, capture_output=True)
        first = False
    return path


def v5_client(broker: EmbeddedBroker, identifier: str | None = None, **kwargs) -> aiomqtt.Client:
    return aiomqtt.Client("127.0.0.1", broker.port, identifier=identifier,
                          protocol=aiomqtt.ProtocolVersion.V5, **kwargs)


async def next_message(client: aiomqtt.Client, timeout: float = 10.0) -> aiomqtt.Message:
    async with asyncio.timeout(timeout):
        return await anext(client.messages)


async def wait_until(condition, timeout: float = 10.0, what: str = "condition") -> None:
    try:
        async with asyncio.timeout(timeout):
            while not condition():
                await asyncio.sleep(0.01)
    except TimeoutError:
        raise AssertionError(f"waited {timeout} s for {what}") from None


async def wait_for_subscription(broker: EmbeddedBroker, topic_filter: str, timeout: float = 10.0) -> None:
    """Until some connected client holds a subscription on ``topic_filter``."""
    await wait_until(lambda: any(topic_filter in s.subscriptions for s in broker.sessions.values()),
                     timeout, f"a subscription on {topic_filter}")


class RawClient:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, version: int):
        self.reader = reader
        self.writer = writer
        self.version = version

    @classmethod
    async def open(cls, port: int, version: int = p.MQTT_5, rcvbuf: int | None = None) -> "RawClient":
        sock = socket.socket()
        if rcvbuf is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.setblocking(False)
        await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", port))
        reader, writer = await asyncio.open_connection(sock=sock)
        return cls(reader, writer, version)

    @classmethod
    async def connect(cls, port: int, client_id: str = "raw", version: int = p.MQTT_5,
                      rcvbuf: int | None = None, **connect_fields) -> tuple["RawClient", p.Connack]:
        client = await cls.open(port, version, rcvbuf)
        client.send(p.Connect(client_id, version, **connect_fields))
        connack = await client.recv()
        assert isinstance(connack, p.Connack), connack
        return client, connack

    def send(self, packet: p.Packet) -> None:
        self.writer.write(p.encode(packet, self.version))

    def send_bytes(self, data: bytes) -> None:
        self.writer.write(data)

    async def recv(self, timeout: float = 10.0) -> p.Packet:
        async with asyncio.timeout(timeout):
            first, body = await p.read_packet(self.reader, 1 << 24)
        return p.decode(first, body, self.version)

    async def until_closed(self, timeout: float = 10.0) -> list[p.Packet]:
        """Everything the broker sends until it closes the connection."""
        received = []
        async with asyncio.timeout(timeout):
            while True:
                try:
                    first, body = await p.read_packet(self.reader, 1 << 24)
                except (asyncio.IncompleteReadError, ConnectionError):
                    return received
                received.append(p.decode(first, body, self.version))

    def drop(self) -> None:
        """Vanish without DISCONNECT, as a crashed process would."""
        self.writer.transport.abort()

    def close(self) -> None:
        self.writer.close()


async def mosquitto_sub(broker: EmbeddedBroker, *args: str) -> asyncio.subprocess.Process:
    return await asyncio.create_subprocess_exec(
        "mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker.port), *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)


async def mosquitto_pub(broker: EmbeddedBroker, *args: str, timeout: float = 20.0) -> tuple[int, str]:
    process = await asyncio.create_subprocess_exec(
        "mosquitto_pub", "-h", "127.0.0.1", "-p", str(broker.port), *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    async with asyncio.timeout(timeout):
        out, err = await process.communicate()
    return process.returncode, (out + err).decode()


async def read_lines(process: asyncio.subprocess.Process, count: int, timeout: float = 20.0) -> list[str]:
    lines = []
    async with asyncio.timeout(timeout):
        while len(lines) < count:
            line = await process.stdout.readline()
            if not line:
                err = await process.stderr.read()
                raise AssertionError(f"mosquitto client ended after {lines}: {err.decode()}")
            lines.append(line.decode().rstrip("\n"))
    return lines


async def stop_process(process: asyncio.subprocess.Process) -> None:
    if process.returncode is None:
        process.kill()
    await process.wait()
