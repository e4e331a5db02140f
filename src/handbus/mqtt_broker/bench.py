"""Request/response round-trip latency through the embedded broker, as the daemon's API uses it.

    python -m handbus.mqtt_broker.bench [--round-trips 500] [--qos 1] [--mosquitto]

A responder (standing in for hand-daemon) subscribes to ``cmd/+`` and answers each request
on its Response Topic with its Correlation Data; a requester sends one request at a time
and waits for the answer. Both are aiomqtt MQTT v5 clients in one process, so the figure
includes two client stacks as well as the broker. ``--mosquitto`` runs the same
measurement against a Mosquitto started on a free port, for comparison.
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import aiomqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from .broker import EmbeddedBroker

_RIG = "bench"
_CMD = f"handbus/v1/{_RIG}/cmd/info"
_REPLY = f"handbus/v1/{_RIG}/reply/bench-requester"
#: Without TCP_NODELAY on the clients, a client's second small write (a reply right after
#: its PUBACK) waits in Nagle's buffer for the broker's delayed ACK: ~40 ms per hop at QoS 1.
NODELAY = ((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),)


def _percentile(sorted_values: list[float], fraction: float) -> float:
    index = min(len(sorted_values) - 1, max(0, round(fraction * (len(sorted_values) - 1))))
    return sorted_values[index]


async def _responder(port: int, ready: asyncio.Event, qos: int, options) -> None:
    async with aiomqtt.Client("127.0.0.1", port, identifier="bench-responder",
                              protocol=aiomqtt.ProtocolVersion.V5, socket_options=options) as client:
        await client.subscribe(f"handbus/v1/{_RIG}/cmd/+", qos=qos)
        ready.set()
        async for message in client.messages:
            request = message.properties
            reply = Properties(PacketTypes.PUBLISH)
            reply.CorrelationData = request.CorrelationData
            await client.publish(request.ResponseTopic, b'{"ok": true, "result": {}}', qos=qos,
                                 properties=reply)


async def measure_round_trips(port: int, round_trips: int = 500, qos: int = 1,
                              nodelay: bool = True) -> dict:
    """Round trips through the broker on ``port``: p50/p99/max/mean in milliseconds.
    ``nodelay`` sets TCP_NODELAY on both clients (as the daemon and handctl should)."""
    options = NODELAY if nodelay else ()
    ready = asyncio.Event()
    responder = asyncio.create_task(_responder(port, ready, qos, options))
    try:
        async with asyncio.timeout(10):
            await ready.wait()
        times: list[float] = []
        async with aiomqtt.Client("127.0.0.1", port, identifier="bench-requester",
                                  protocol=aiomqtt.ProtocolVersion.V5,
                                  socket_options=options) as client:
            await client.subscribe(_REPLY, qos=qos)
            replies = client.messages
            for index in range(round_trips):
                props = Properties(PacketTypes.PUBLISH)
                props.ResponseTopic = _REPLY
                props.CorrelationData = index.to_bytes(4, "big")
                start = time.perf_counter()
                await client.publish(_CMD, b"{}", qos=qos, properties=props)
                async with asyncio.timeout(10):
                    reply = await anext(replies)
                times.append(time.perf_counter() - start)
                if reply.properties.CorrelationData != props.CorrelationData:
                    raise RuntimeError(f"round trip {index}: reply carries correlation data "
                                       f"{reply.properties.CorrelationData!r}, expected "
                                       f"{props.CorrelationData!r}")
    finally:
        responder.cancel()
        await asyncio.gather(responder, return_exceptions=True)
    ordered = sorted(times)
    return {"round_trips": round_trips, "qos": qos, "nodelay": nodelay,
            "p50_ms": 1e3 * _percentile(ordered, 0.50), "p99_ms": 1e3 * _percentile(ordered, 0.99),
            "max_ms": 1e3 * ordered[-1], "mean_ms": 1e3 * statistics.fmean(ordered)}


async def bench_embedded(round_trips: int, qos: int, nodelay: bool = True) -> dict:
    async with EmbeddedBroker("127.0.0.1", 0) as broker:
        return await measure_round_trips(broker.port, round_trips, qos, nodelay)


async def bench_mosquitto(round_trips: int, qos: int, nodelay: bool = True) -> dict:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "bench.conf"
        # set_tcp_nodelay: Mosquitto leaves Nagle on by default, which alone costs ~40 ms
        # per QoS 1 round trip; compare like with like (the embedded broker sets it).
        conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\nset_tcp_nodelay true\n")
        process = subprocess.Popen(["mosquitto", "-c", str(conf)], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        try:
            for _ in range(100):
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
                    break
                except OSError:
                    await asyncio.sleep(0.05)
            return await measure_round_trips(port, round_trips, qos, nodelay)
        finally:
            process.terminate()
            process.wait(timeout=5)


def _print(name: str, figures: dict) -> None:
    delay = "" if figures["nodelay"] else ", clients without TCP_NODELAY"
    print(f"{name:<10} {figures['round_trips']} round trips at QoS {figures['qos']}{delay}: "
          f"p50 {figures['p50_ms']:.2f} ms, p99 {figures['p99_ms']:.2f} ms, "
          f"max {figures['max_ms']:.2f} ms, mean {figures['mean_ms']:.2f} ms")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m handbus.mqtt_broker.bench",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--round-trips", type=int, default=500, help="requests to time (default 500)")
    parser.add_argument("--qos", type=int, choices=(0, 1, 2), default=1,
                        help="QoS of requests and replies (default 1)")
    parser.add_argument("--nagle", action="store_true",
                        help="leave Nagle's algorithm on in the clients (aiomqtt's default)")
    parser.add_argument("--mosquitto", action="store_true",
                        help="also measure a Mosquitto broker started on a free port")
    args = parser.parse_args(argv)
    if args.round_trips < 1:
        parser.error(f"--round-trips {args.round_trips}: give at least 1")
    nodelay = not args.nagle
    _print("embedded", asyncio.run(bench_embedded(args.round_trips, args.qos, nodelay)))
    if args.mosquitto:
        if shutil.which("mosquitto") is None:
            print("mosquitto is not on PATH: skipped the comparison", file=sys.stderr)
            return 1
        _print("mosquitto", asyncio.run(bench_mosquitto(args.round_trips, args.qos, nodelay)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
