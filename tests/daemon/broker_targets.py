"""The broker a protocol scenario runs against, and small raw-client steps.

``target`` is parametrised: the embedded broker, and Mosquitto (anonymous, no persistence,
on a free port) so a scenario shows the embedded broker does what the reference broker
does. Use it as a fixture (``from broker_targets import target``).
"""

from __future__ import annotations

import asyncio
import subprocess
from dataclasses import dataclass

import pytest
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import RawClient
from mosquitto import free_tcp_port, mosquitto_binary

KEEP = [(p.Prop.SESSION_EXPIRY_INTERVAL, 60)]       # "keep my session for 60 s"


@dataclass
class Target:
    """What ``broker_fixtures.v5_client`` and ``RawClient.connect`` need (``port``), and
    the embedded broker itself when it is the one under test (for its stats)."""

    kind: str
    port: int
    embedded: EmbeddedBroker | None = None


@pytest.fixture(params=["embedded", "mosquitto"])
async def target(request, tmp_path):
    if request.param == "embedded":
        async with EmbeddedBroker() as broker:
            yield Target("embedded", broker.port, broker)
        return
    binary = mosquitto_binary()
    if binary is None:
        pytest.skip("mosquitto is not installed: nothing to compare with")
    port = free_tcp_port()
    conf = tmp_path / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
    proc = subprocess.Popen([binary, "-c", str(conf)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        for _ in range(200):
            try:
                _, writer = await asyncio.open_connection("127.0.0.1", port)
                writer.close()
                break
            except OSError:
                await asyncio.sleep(0.05)
        yield Target("mosquitto", port)
    finally:
        proc.kill()
        proc.wait(10)


async def quiet(raw: RawClient) -> None:
    """Nothing else is on its way: a PINGREQ is answered before any other packet."""
    raw.send(p.Pingreq())
    assert await raw.recv() == p.Pingresp()


async def subscribe(raw: RawClient, topic_filter: str, qos: int, packet_id: int = 1) -> None:
    raw.send(p.Subscribe(packet_id, [(topic_filter, p.SubscriptionOptions(qos))]))
    assert await raw.recv() == p.Suback(packet_id, [qos])


def expiring(seconds: int) -> Properties:
    props = Properties(PacketTypes.PUBLISH)
    props.MessageExpiryInterval = seconds
    return props
