"""A misbehaving client costs only its own connection: malformed bytes, oversized packets,
protocol errors and not reading at all (slow consumer, cut off with bounded memory)."""

import random

import pytest

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import RawClient, next_message, v5_client, wait_until

GARBAGE = [
    b"\x00\x00\x00\x00",                                   # reserved packet type before CONNECT
    b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",                  # not MQTT at all
    b"\x10\xff\xff\xff\xff\x7f",                           # remaining length over 4 bytes
    b"\x10\x05\x00\x04MQ",                                 # CONNECT cut short, then silence
]


@pytest.fixture
async def broker():
    async with EmbeddedBroker(max_packet_size=4096, connect_timeout=2.0) as running:
        yield running


async def _healthy_pair(broker):
    sub = v5_client(broker, "healthy-sub")
    pub = v5_client(broker, "healthy-pub")
    await sub.__aenter__()
    await pub.__aenter__()
    await sub.subscribe("ok/#", qos=1)
    return sub, pub


async def test_garbage_before_connect_leaves_other_clients_alone(broker):
    sub, pub = await _healthy_pair(broker)
    try:
        for index, junk in enumerate(GARBAGE):
            raw = await RawClient.open(broker.port)
            raw.send_bytes(junk)
            assert await raw.until_closed(timeout=15) == []       # closed, no CONNACK
            await pub.publish("ok/after", str(index).encode(), qos=1)
            assert (await next_message(sub)).payload == str(index).encode()
    finally:
        await pub.__aexit__(None, None, None)
        await sub.__aexit__(None, None, None)
    # type 0 and the 5-byte length are malformed at once; the HTTP request (read as a
    # 69-byte packet of type 4) and the cut CONNECT are closed by the 2 s connect timeout
    assert broker.stats.malformed_disconnects == 2


@pytest.mark.parametrize("packet_bytes,reason", [
    (b"\x30\x03\x00\x05a", p.Reason.MALFORMED_PACKET),              # topic longer than the packet
    (b"\x36\x06\x00\x01a\x00\x01\x00", p.Reason.MALFORMED_PACKET),  # QoS 3
    (b"\x30\x04\x00\x01+\x00", p.Reason.TOPIC_NAME_INVALID),        # wildcard in a topic name
    (b"\x20\x03\x00\x00\x00", p.Reason.PROTOCOL_ERROR),             # CONNACK from a client
    (bytes([0x30]) + p.encode_varint(5000) + b"x" * 5000, p.Reason.PACKET_TOO_LARGE),
    (b"\x30\x07\x00\x01a\x03\x23\x00\x00", p.Reason.TOPIC_ALIAS_INVALID),   # alias 0
], ids=["short-topic", "qos3", "wildcard-topic", "connack", "too-large", "alias-0"])
async def test_bad_packet_after_connect_disconnects_that_client_only(broker, packet_bytes, reason):
    sub, pub = await _healthy_pair(broker)
    try:
        raw, _ = await RawClient.connect(broker.port, "vandal")
        raw.send_bytes(packet_bytes)
        assert await raw.until_closed() == [p.Disconnect(reason)]
        await pub.publish("ok/still", b"fine", qos=1)
        assert (await next_message(sub)).payload == b"fine"
    finally:
        await pub.__aexit__(None, None, None)
        await sub.__aexit__(None, None, None)
    assert "vandal" not in broker.sessions


async def test_random_bytes_never_take_the_broker_down(broker):
    """Fuzz: seeded random byte strings after a valid CONNECT; the broker keeps serving."""
    rng = random.Random(20261214)
    sub, pub = await _healthy_pair(broker)
    try:
        for round_ in range(40):
            raw, _ = await RawClient.connect(broker.port, f"fuzz-{round_}")
            raw.send_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64))))
            raw.close()
        await pub.publish("ok/fuzzed", b"alive", qos=1)
        assert (await next_message(sub)).payload == b"alive"
        await wait_until(lambda: not any(cid.startswith("fuzz-") for cid in broker.sessions))
    finally:
        await pub.__aexit__(None, None, None)
        await sub.__aexit__(None, None, None)


async def test_slow_consumer_is_cut_off_with_bounded_memory_and_counted():
    limit = 256 * 1024
    payload = bytes(32 * 1024)
    async with EmbeddedBroker(max_backlog_bytes=limit) as broker:
        stuck, _ = await RawClient.connect(broker.port, "stuck", rcvbuf=4096)
        stuck.send(p.Subscribe(1, [("bulk/#", p.SubscriptionOptions(0))]))
        assert await stuck.recv() == p.Suback(1, [0])
        # from here on `stuck` reads nothing, like a hung process
        async with v5_client(broker, "reader") as reader, v5_client(broker, "pub") as pub:
            await reader.subscribe("bulk/#", qos=0)
            sent = 0
            while broker.stats.slow_consumer_disconnects == 0 and sent < 4000:   # <= 128 MB
                await pub.publish("bulk/data", payload, qos=1)
                assert len((await next_message(reader)).payload) == len(payload)
                sent += 1
            assert broker.stats.slow_consumer_disconnects == 1, f"never cut off after {sent} messages"
            await wait_until(lambda: "stuck" not in broker.sessions)
            # the broker never held more for it than the limit plus the message that crossed it
            assert broker.stats.peak_backlog_bytes <= limit + len(payload) + 64
            await pub.publish("bulk/data", b"after", qos=1)
            assert (await next_message(reader)).payload == b"after"
        await stuck.until_closed(timeout=15)      # it gets what was buffered, then the end
