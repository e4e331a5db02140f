"""Kept sessions, offline queueing, redelivery, session and message expiry, and QoS 2 under
Receive Maximum (issue 12 item 10), on the wire with a raw MQTT v5 client.

Where the standard leaves no choice, each scenario also runs against Mosquitto (the
``target`` fixture), so the embedded broker is held to what an MQTT v5 client sees from
the reference broker, not to its own idea of it. Behaviour the standard leaves open, or
that Mosquitto 2.0 does not do (DISCONNECT 0x93 for a client over the Receive Maximum),
runs against the embedded broker only.
"""

from __future__ import annotations

import asyncio

from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import PASSWORDS, RawClient, make_password_file, next_message, v5_client, wait_until
from broker_targets import KEEP, expiring, quiet, subscribe, target  # noqa: F401  (fixture)

# -- offline queueing and redelivery ------------------------------------------------------

async def test_offline_messages_are_queued_and_delivered_when_the_session_resumes(target):
    raw, connack = await RawClient.connect(target.port, "keeper", properties=KEEP)
    assert connack.session_present is False
    await subscribe(raw, "queue/#", 2)
    raw.send(p.Disconnect())
    await raw.until_closed()
    async with v5_client(target, "pub") as pub:
        for qos in (0, 1, 2):
            await pub.publish(f"queue/{qos}", f"qos {qos}".encode(), qos=qos)
    raw, connack = await RawClient.connect(target.port, "keeper", clean_start=False, properties=KEEP)
    assert connack.session_present is True
    first, second = await raw.recv(), await raw.recv()
    # QoS 0 is not queued for an offline session (Mosquitto: queue_qos0_messages false)
    assert [(m.topic, m.qos, m.dup) for m in (first, second)] == [("queue/1", 1, False),
                                                                   ("queue/2", 2, False)]
    raw.send(p.Ack(p.PacketType.PUBACK, first.packet_id))
    raw.send(p.Ack(p.PacketType.PUBREC, second.packet_id))
    assert await raw.recv() == p.Ack(p.PacketType.PUBREL, second.packet_id)
    raw.send(p.Ack(p.PacketType.PUBCOMP, second.packet_id))
    await quiet(raw)
    raw.send(p.Disconnect())
    await raw.until_closed()
    if target.embedded is not None:
        assert target.embedded.stats.sessions_resumed == 1


async def test_aiomqtt_client_with_a_kept_session_gets_what_it_missed(target):
    """The same with a stock client (aiomqtt on paho): Clean Start 0 and a Session
    Expiry Interval on CONNECT, nothing else."""
    connect_props = Properties(PacketTypes.CONNECT)
    connect_props.SessionExpiryInterval = 60

    def client():
        return v5_client(target, "stock", clean_start=False, properties=connect_props)

    async with client() as away:
        await away.subscribe("stock/#", qos=1)
    async with v5_client(target, "pub") as pub:
        await pub.publish("stock/missed", b"while you were away", qos=1)
    async with client() as back:
        message = await next_message(back)
        assert (str(message.topic), message.payload) == ("stock/missed", b"while you were away")


async def test_unacknowledged_publish_and_pubrel_are_sent_again_on_reconnect(target):
    """v5.0 section 4.4: a resumed session resends unacknowledged PUBLISHes (DUP set, same
    packet id) and the PUBRELs of QoS 2 flows the client had not completed."""
    raw, _ = await RawClient.connect(target.port, "flaky", properties=KEEP)
    await subscribe(raw, "again/#", 2)
    async with v5_client(target, "pub") as pub:
        await pub.publish("again/1", b"one", qos=1)
        await pub.publish("again/2", b"two", qos=2)
    one, two = await raw.recv(), await raw.recv()
    assert (one.payload, two.payload) == (b"one", b"two")
    raw.send(p.Ack(p.PacketType.PUBREC, two.packet_id))          # QoS 1 left unacknowledged
    assert await raw.recv() == p.Ack(p.PacketType.PUBREL, two.packet_id)
    raw.drop()                                                    # ... and no PUBCOMP
    if target.embedded is not None:
        await wait_until(lambda: not target.embedded.sessions["flaky"].connected)
    else:
        await asyncio.sleep(0.3)
    raw, connack = await RawClient.connect(target.port, "flaky", clean_start=False, properties=KEEP)
    assert connack.session_present is True
    again = [await raw.recv(), await raw.recv()]
    assert again == [p.Publish("again/1", b"one", 1, False, True, one.packet_id),
                     p.Ack(p.PacketType.PUBREL, two.packet_id)]
    raw.send(p.Ack(p.PacketType.PUBACK, one.packet_id))
    raw.send(p.Ack(p.PacketType.PUBCOMP, two.packet_id))
    await quiet(raw)
    raw.close()


async def test_unreleased_incoming_qos2_survives_the_reconnect_and_is_delivered_once(target):
    """The client's side of 4.4: the broker routed a QoS 2 message at PUBLISH; after a
    reconnect the client's resent PUBLISH (DUP) and PUBREL complete it without a copy."""
    async with v5_client(target, "sub") as sub:
        await sub.subscribe("once/#", qos=2)
        raw, _ = await RawClient.connect(target.port, "sender", properties=KEEP)
        raw.send(p.Publish("once/x", b"exactly once", 2, False, False, 5))
        assert await raw.recv() == p.Ack(p.PacketType.PUBREC, 5)
        raw.drop()
        await asyncio.sleep(0.2)
        raw, connack = await RawClient.connect(target.port, "sender", clean_start=False, properties=KEEP)
        assert connack.session_present is True
        raw.send(p.Publish("once/x", b"exactly once", 2, False, True, 5))
        assert await raw.recv() == p.Ack(p.PacketType.PUBREC, 5)
        raw.send(p.Ack(p.PacketType.PUBREL, 5))
        assert await raw.recv() == p.Ack(p.PacketType.PUBCOMP, 5)
        await sub.publish("once/marker", b"m", qos=2)
        received = [(await next_message(sub)).payload, (await next_message(sub)).payload]
        assert received == [b"exactly once", b"m"]
        raw.close()


# -- session expiry -------------------------------------------------------------------------

async def test_session_expiry_interval_decides_whether_the_session_is_there(target):
    # Session Expiry 0 (the default): nothing is kept, even with Clean Start 0.
    raw, _ = await RawClient.connect(target.port, "brief", clean_start=False)
    await subscribe(raw, "brief/#", 1)
    raw.send(p.Disconnect())
    await raw.until_closed()
    raw, connack = await RawClient.connect(target.port, "brief", clean_start=False)
    assert connack.session_present is False
    raw.send(p.Disconnect())
    await raw.until_closed()
    # Session Expiry 1 s: kept for one second, then gone with its subscription and queue.
    raw, _ = await RawClient.connect(target.port, "short", properties=[(p.Prop.SESSION_EXPIRY_INTERVAL, 1)])
    await subscribe(raw, "short/#", 1)
    raw.send(p.Disconnect())
    await raw.until_closed()
    async with v5_client(target, "pub") as pub:
        await pub.publish("short/lost", b"for an expired session", qos=1)
    await asyncio.sleep(2.5)        # Mosquitto checks expiry about once a second
    raw, connack = await RawClient.connect(target.port, "short", clean_start=False, properties=KEEP)
    assert connack.session_present is False
    await quiet(raw)
    async with v5_client(target, "pub") as pub:
        await pub.publish("short/after", b"no subscription any more", qos=1)
    await quiet(raw)
    raw.close()
    if target.embedded is not None:
        assert target.embedded.stats.sessions_expired == 1


async def test_clean_start_ends_a_kept_session(target):
    raw, _ = await RawClient.connect(target.port, "fresh", properties=KEEP)
    await subscribe(raw, "fresh/#", 1)
    raw.send(p.Disconnect())
    await raw.until_closed()
    raw, connack = await RawClient.connect(target.port, "fresh", clean_start=True, properties=KEEP)
    assert connack.session_present is False
    async with v5_client(target, "pub") as pub:
        await pub.publish("fresh/x", b"old subscription is gone", qos=1)
    await quiet(raw)
    raw.close()


async def test_disconnect_may_shorten_the_session_expiry_but_not_start_one(target):
    raw, _ = await RawClient.connect(target.port, "shorten", properties=KEEP)
    await subscribe(raw, "shorten/#", 1)
    raw.send(p.Disconnect(0, [(p.Prop.SESSION_EXPIRY_INTERVAL, 0)]))   # "forget me now"
    await raw.until_closed()
    raw, connack = await RawClient.connect(target.port, "shorten", clean_start=False, properties=KEEP)
    assert connack.session_present is False
    raw.send(p.Disconnect())
    await raw.until_closed()
    # v5.0 3.14.2.2.2: Session Expiry 0 at CONNECT, non-zero at DISCONNECT: protocol error
    raw, _ = await RawClient.connect(target.port, "cheat")
    raw.send(p.Disconnect(0, [(p.Prop.SESSION_EXPIRY_INTERVAL, 60)]))
    assert await raw.until_closed() == [p.Disconnect(p.Reason.PROTOCOL_ERROR)]


async def test_connack_states_the_session_expiry_granted_and_the_limits():
    async with EmbeddedBroker(max_session_expiry=10) as broker:
        raw, connack = await RawClient.connect(broker.port, "greedy", properties=KEEP)
        props = dict(connack.properties)
        assert props[p.Prop.SESSION_EXPIRY_INTERVAL] == 10      # asked 60: kept at most 10 s
        assert props[p.Prop.RECEIVE_MAXIMUM] == broker.receive_maximum
        assert props[p.Prop.MAXIMUM_PACKET_SIZE] == broker.max_packet_size
        assert props[p.Prop.TOPIC_ALIAS_MAXIMUM] == broker.topic_alias_maximum
        assert props[p.Prop.SHARED_SUBSCRIPTION_AVAILABLE] == 1
        assert props[p.Prop.SUBSCRIPTION_IDENTIFIER_AVAILABLE] == 1
        assert props[p.Prop.WILDCARD_SUBSCRIPTION_AVAILABLE] == 1
        assert props[p.Prop.RETAIN_AVAILABLE] == 1
        assert p.Prop.MAXIMUM_QOS not in props                  # absent: QoS 2 is supported
        raw.close()
        raw, connack = await RawClient.connect(broker.port, "modest",
                                               properties=[(p.Prop.SESSION_EXPIRY_INTERVAL, 5)])
        assert p.prop_get(connack.properties, p.Prop.SESSION_EXPIRY_INTERVAL) is None  # granted as asked
        raw.close()
    async with EmbeddedBroker(max_session_expiry=0) as broker:     # a broker that keeps nothing
        raw, connack = await RawClient.connect(broker.port, "hopeful", properties=KEEP)
        assert p.prop_get(connack.properties, p.Prop.SESSION_EXPIRY_INTERVAL) == 0
        raw.send(p.Disconnect())
        await raw.until_closed()
        raw, connack = await RawClient.connect(broker.port, "hopeful", clean_start=False, properties=KEEP)
        assert connack.session_present is False
        raw.close()


async def test_v311_clean_session_0_keeps_the_session_too(target):
    raw, connack = await RawClient.connect(target.port, "old-keeper", p.MQTT_311, clean_start=False)
    assert connack.session_present is False
    await subscribe(raw, "old/#", 1)
    raw.close()
    await raw.until_closed()
    async with v5_client(target, "pub") as pub:
        await pub.publish("old/queued", b"while away", qos=1)
    raw, connack = await RawClient.connect(target.port, "old-keeper", p.MQTT_311, clean_start=False)
    assert connack.session_present is True
    message = await raw.recv()
    assert (message.topic, message.payload, message.properties) == ("old/queued", b"while away", [])
    raw.send(p.Ack(p.PacketType.PUBACK, message.packet_id))
    raw.close()


async def test_offline_queue_is_bounded_and_counts_what_it_drops():
    async with EmbeddedBroker(max_pending_messages=3) as broker:
        raw, _ = await RawClient.connect(broker.port, "full", properties=KEEP)
        await subscribe(raw, "full/#", 1)
        raw.send(p.Disconnect())
        await raw.until_closed()
        async with v5_client(broker, "pub") as pub:
            for index in range(5):
                await pub.publish("full/x", str(index).encode(), qos=1)
        assert broker.stats.offline_queue_full == 2
        raw, connack = await RawClient.connect(broker.port, "full", clean_start=False, properties=KEEP)
        assert connack.session_present is True
        received = [await raw.recv() for _ in range(3)]
        assert [m.payload for m in received] == [b"0", b"1", b"2"]      # the oldest are kept
        for message in received:
            raw.send(p.Ack(p.PacketType.PUBACK, message.packet_id))
        await quiet(raw)
        raw.close()


async def test_kept_sessions_are_bounded_in_number():
    async with EmbeddedBroker(max_offline_sessions=2) as broker:
        for name in ("s1", "s2", "s3"):
            raw, _ = await RawClient.connect(broker.port, name, properties=KEEP)
            raw.send(p.Disconnect())
            await raw.until_closed()
            await wait_until(lambda: not broker.sessions[name].connected)
        assert sorted(broker.sessions) == ["s2", "s3"]       # the one away longest ended
        assert broker.stats.sessions_offline == 2


async def test_only_the_same_user_resumes_a_kept_session(tmp_path):
    """A kept session holds what its owner may read: another user who connects with its
    client id is refused (CONNACK 0x85, auth.may_take_over) and neither gets nor ends it; the
    owner then resumes it and receives what was queued."""
    passwords = make_password_file(tmp_path / "passwd")
    async with EmbeddedBroker(password_file=passwords) as broker:
        owner = dict(username="operator", password=PASSWORDS["operator"].encode())
        raw, _ = await RawClient.connect(broker.port, "one-id", properties=KEEP, **owner)
        await subscribe(raw, "private/#", 1)
        raw.send(p.Disconnect())
        await raw.until_closed()
        async with v5_client(broker, "pub", username="operator", password=PASSWORDS["operator"]) as pub:
            await pub.publish("private/x", b"for the operator", qos=1)
        other, connack = await RawClient.connect(
            broker.port, "one-id", clean_start=False, properties=KEEP,
            username="viewer", password=PASSWORDS["viewer"].encode())
        assert connack.reason_code == p.Reason.CLIENT_IDENTIFIER_NOT_VALID
        assert connack.session_present is False
        other.close()
        raw, connack = await RawClient.connect(broker.port, "one-id", clean_start=False,
                                               properties=KEEP, **owner)
        assert connack.session_present is True      # the other user's attempt changed nothing
        message = await raw.recv()
        assert message.topic == "private/x" and message.payload == b"for the operator"
        raw.close()


# -- message expiry -------------------------------------------------------------------------

async def test_queued_message_expires_and_the_rest_carry_the_time_they_have_left(target):
    raw, _ = await RawClient.connect(target.port, "patient", properties=KEEP)
    await subscribe(raw, "expiry/#", 1)
    raw.send(p.Disconnect())
    await raw.until_closed()
    async with v5_client(target, "pub") as pub:
        await pub.publish("expiry/short", b"1 s to live", qos=1, properties=expiring(1))
        await pub.publish("expiry/long", b"30 s to live", qos=1, properties=expiring(30))
    await asyncio.sleep(2.2)
    raw, connack = await RawClient.connect(target.port, "patient", clean_start=False, properties=KEEP)
    assert connack.session_present is True
    message = await raw.recv()
    assert message.topic == "expiry/long"
    left = p.prop_get(message.properties, p.Prop.MESSAGE_EXPIRY_INTERVAL)
    assert 1 <= left <= 28          # counted down by the >= 2 s it waited (v5.0 3.3.2.3.3)
    raw.send(p.Ack(p.PacketType.PUBACK, message.packet_id))
    await quiet(raw)                # the expired one never came
    raw.close()
    if target.embedded is not None:
        assert target.embedded.stats.messages_expired == 1


async def test_expired_retained_message_is_not_sent(target):
    async with v5_client(target, "pub") as pub:
        await pub.publish("expiry/retained", b"stale", qos=1, retain=True, properties=expiring(1))
    await asyncio.sleep(2.2)
    raw, _ = await RawClient.connect(target.port, "late-reader")
    await subscribe(raw, "expiry/#", 1)
    await quiet(raw)
    raw.close()


async def test_a_motion_command_that_waited_while_the_daemon_was_away_expires(target):
    """The daemon's side of docs/mqtt_api.md "Commands never run late": a daemon whose
    session is kept while it is away (here a raw client standing in for it) never gets
    a command whose Message Expiry passed while the broker held it. A command sent
    without an expiry is the hazard the rule is there for: it is delivered, late."""
    daemon, _ = await RawClient.connect(target.port, "daemon-stand-in", properties=KEEP)
    await subscribe(daemon, "handbus/v1/rig1/cmd/+", 1)
    daemon.drop()                                       # the daemon's link goes
    await asyncio.sleep(0.2)
    async with v5_client(target, "operator") as operator:
        props = expiring(1)
        props.ResponseTopic = "handbus/v1/rig1/reply/operator"
        props.CorrelationData = b"jog-1"
        await operator.publish("handbus/v1/rig1/cmd/jog", b'{"axis": "gripper", "velocity": 5.0}',
                               qos=1, properties=props)
        await operator.publish("handbus/v1/rig1/cmd/arm", b"{}", qos=1)      # no expiry: waits
    await asyncio.sleep(2.2)                            # the daemon comes back 2 s later
    daemon, connack = await RawClient.connect(target.port, "daemon-stand-in", clean_start=False,
                                              properties=KEEP)
    assert connack.session_present is True
    message = await daemon.recv()
    assert message.topic == "handbus/v1/rig1/cmd/arm"     # the jog expired in the broker
    daemon.send(p.Ack(p.PacketType.PUBACK, message.packet_id))
    await quiet(daemon)
    daemon.close()


# -- QoS 2 under Receive Maximum --------------------------------------------------------------

async def test_incoming_qos2_quota_is_released_at_pubrel_and_exceeding_it_is_0x93():
    async with EmbeddedBroker(receive_maximum=3) as broker:
        async with v5_client(broker, "sub") as sub:
            await sub.subscribe("rm/#", qos=2)
            raw, connack = await RawClient.connect(broker.port, "burst")
            assert p.prop_get(connack.properties, p.Prop.RECEIVE_MAXIMUM) == 3
            for round_start in (1, 4):                  # twice the quota, released in between
                for packet_id in range(round_start, round_start + 3):
                    raw.send(p.Publish("rm/x", str(packet_id).encode(), 2, False, False, packet_id))
                for packet_id in range(round_start, round_start + 3):
                    assert await raw.recv() == p.Ack(p.PacketType.PUBREC, packet_id)
                for packet_id in range(round_start, round_start + 3):
                    raw.send(p.Ack(p.PacketType.PUBREL, packet_id))
                for packet_id in range(round_start, round_start + 3):
                    # on the wire: type 7, remaining length 2, the packet identifier
                    # (reason code 0x00 and no properties may be omitted: v5.0 3.7.2.1)
                    first, body = await p.read_packet(raw.reader, 1 << 16)
                    assert (first, body) == (0x70, packet_id.to_bytes(2, "big"))
            raw.send(p.Ack(p.PacketType.PUBREL, 99))
            first, body = await p.read_packet(raw.reader, 1 << 16)
            assert (first, body) == (0x70, b"\x00\x63\x92")      # 0x92: packet id not found
            for packet_id in range(10, 14):             # 4 unreleased: one over the quota
                raw.send(p.Publish("rm/y", b"over", 2, False, False, packet_id))
            # the three within the quota are acknowledged, then DISCONNECT 0x93 is read
            # in full before the connection closes (no reset that would lose it)
            assert await raw.until_closed() == [p.Ack(p.PacketType.PUBREC, pid) for pid in (10, 11, 12)] \
                + [p.Disconnect(p.Reason.RECEIVE_MAXIMUM_EXCEEDED)]
            payloads = [(await next_message(sub)).payload for _ in range(9)]
            assert payloads == [str(i).encode() for i in range(1, 7)] + [b"over"] * 3


async def test_default_receive_maximum_burst_like_the_interoperability_suite():
    """The interoperability suite's flow_control2: Receive Maximum + 1 QoS 2 PUBLISHes in
    one go, and only then does the client read, answering each PUBREC with PUBREL as a
    client does. Those PUBRELs reach a connection the broker has ended: they must be read
    and dropped, not answered with a TCP reset, which would make the client's kernel
    discard the PUBRECs and the DISCONNECT 0x93 it has not read yet."""
    async with EmbeddedBroker() as broker:
        raw, connack = await RawClient.connect(broker.port, "flood")
        quota = p.prop_get(connack.properties, p.Prop.RECEIVE_MAXIMUM)
        raw.send_bytes(b"".join(p.encode(p.Publish("flood/x", b"m", 2, False, False, pid))
                                for pid in range(1, quota + 2)))
        await wait_until(lambda: "flood" not in broker.sessions, what="the broker to end it")
        received = []
        async with asyncio.timeout(30):
            while True:
                try:
                    first, body = await p.read_packet(raw.reader, 1 << 16)
                except asyncio.IncompleteReadError:
                    break                               # the broker's FIN, after everything
                packet = p.decode(first, body)
                received.append(packet)
                if isinstance(packet, p.Ack) and packet.kind == p.PacketType.PUBREC:
                    raw.send(p.Ack(p.PacketType.PUBREL, packet.packet_id))
                    await raw.writer.drain()
        assert received == [p.Ack(p.PacketType.PUBREC, pid) for pid in range(1, quota + 1)] \
            + [p.Disconnect(p.Reason.RECEIVE_MAXIMUM_EXCEEDED)]


async def test_outgoing_qos2_holds_the_clients_quota_until_pubcomp(target):
    raw, _ = await RawClient.connect(target.port, "narrow2", properties=[(p.Prop.RECEIVE_MAXIMUM, 1)])
    await subscribe(raw, "narrow/#", 2)
    async with v5_client(target, "pub") as pub:
        await pub.publish("narrow/1", b"first", qos=2)
        await pub.publish("narrow/2", b"second", qos=2)
    first = await raw.recv()
    assert first.payload == b"first"
    raw.send(p.Ack(p.PacketType.PUBREC, first.packet_id))
    assert await raw.recv() == p.Ack(p.PacketType.PUBREL, first.packet_id)
    await quiet(raw)                  # PUBREC does not free the quota: no second PUBLISH yet
    raw.send(p.Ack(p.PacketType.PUBCOMP, first.packet_id))
    second = await raw.recv()
    assert (second.payload, second.qos) == (b"second", 2)
    raw.close()
