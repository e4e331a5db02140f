"""Client Topic Aliases and shared subscriptions (issue 18 item 6), on the wire, each
scenario also against Mosquitto where the standard decides what a client sees."""

from __future__ import annotations

import asyncio

import pytest

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import RawClient, next_message, v5_client, wait_until
from broker_targets import KEEP, quiet, subscribe, target  # noqa: F401  (fixture)


def alias(number: int) -> p.Properties:
    return [(p.Prop.TOPIC_ALIAS, number)]


# -- topic aliases (v5.0 section 3.3.2.3.4) -------------------------------------------------

async def test_publish_by_topic_alias_alone_is_delivered_on_the_aliased_topic(target):
    async with v5_client(target, "sub") as sub:
        await sub.subscribe("alias/#", qos=1)
        raw, connack = await RawClient.connect(target.port, "aliaser")
        assert p.prop_get(connack.properties, p.Prop.TOPIC_ALIAS_MAXIMUM) >= 2
        raw.send(p.Publish("alias/first", b"1", 1, False, False, 1, alias(1)))   # sets alias 1
        raw.send(p.Publish("", b"2", 1, False, False, 2, alias(1)))              # alias alone
        raw.send(p.Publish("alias/second", b"3", 0, False, False, None, alias(2)))
        raw.send(p.Publish("", b"4", 0, False, False, None, alias(2)))
        raw.send(p.Publish("alias/moved", b"5", 1, False, False, 3, alias(1)))   # remapped
        raw.send(p.Publish("", b"6", 1, False, False, 4, alias(1)))
        for packet_id in (1, 2, 3, 4):
            assert await raw.recv() == p.Ack(p.PacketType.PUBACK, packet_id)
        received = [await next_message(sub) for _ in range(6)]
        assert [(str(m.topic), m.payload) for m in received] == [
            ("alias/first", b"1"), ("alias/first", b"2"), ("alias/second", b"3"),
            ("alias/second", b"4"), ("alias/moved", b"5"), ("alias/moved", b"6")]
        # the alias is the publisher's connection's business: subscribers never see it
        assert all(getattr(m.properties, "TopicAlias", None) is None for m in received)
        raw.close()


async def test_topic_aliases_do_not_outlive_the_connection(target):
    raw, _ = await RawClient.connect(target.port, "forgetful", properties=KEEP)
    raw.send(p.Publish("alias/x", b"set", 0, False, False, None, alias(1)))
    await quiet(raw)
    raw.send(p.Disconnect())
    await raw.until_closed()
    raw, connack = await RawClient.connect(target.port, "forgetful", clean_start=False, properties=KEEP)
    assert connack.session_present is True          # the session is back, its aliases are not
    raw.send(p.Publish("", b"unknown alias", 0, False, False, None, alias(1)))
    assert await raw.until_closed() == [p.Disconnect(p.Reason.PROTOCOL_ERROR)]


@pytest.mark.parametrize("number", [0, "maximum + 1"])
async def test_topic_alias_outside_the_maximum_is_disconnected_with_0x94(target, number):
    raw, connack = await RawClient.connect(target.port, "over")
    maximum = p.prop_get(connack.properties, p.Prop.TOPIC_ALIAS_MAXIMUM, 0)
    value = maximum + 1 if number == "maximum + 1" else number
    raw.send(p.Publish("alias/x", b"x", 0, False, False, None, alias(value)))
    # The standard forbids alias 0 (MQTT-3.3.2-8) without naming the code; 0x94 "Topic
    # Alias invalid" says what is wrong. Mosquitto 2.0 calls it malformed (0x81).
    expected = p.Reason.MALFORMED_PACKET if value == 0 and target.kind == "mosquitto" \
        else p.Reason.TOPIC_ALIAS_INVALID
    assert await raw.until_closed() == [p.Disconnect(expected)]


async def test_a_broker_configured_without_aliases_says_so_and_refuses_them():
    async with EmbeddedBroker(topic_alias_maximum=0) as broker:
        raw, connack = await RawClient.connect(broker.port, "none")
        assert p.prop_get(connack.properties, p.Prop.TOPIC_ALIAS_MAXIMUM) == 0
        raw.send(p.Publish("alias/x", b"x", 0, False, False, None, alias(1)))
        assert await raw.until_closed() == [p.Disconnect(p.Reason.TOPIC_ALIAS_INVALID)]
        assert broker.stats.messages_received == 0


# -- shared subscriptions (v5.0 section 4.8.2) -----------------------------------------------

async def test_shared_subscription_gives_each_message_to_one_member(target):
    members = [v5_client(target, f"member{i}") for i in range(2)]
    async with members[0] as first, members[1] as second, v5_client(target, "plain") as plain, \
            v5_client(target, "other-group") as other, v5_client(target, "pub") as pub:
        for client in (first, second):
            await client.subscribe("$share/workers/jobs/#", qos=1)
        await other.subscribe("$share/auditors/jobs/#", qos=1)
        await plain.subscribe("jobs/#", qos=1)
        for index in range(10):
            await pub.publish(f"jobs/{index}", str(index).encode(), qos=1)
        everything = {str(i).encode() for i in range(10)}
        # an ordinary subscriber and the only member of another group get all ten
        assert {(await next_message(plain)).payload for _ in range(10)} == everything
        assert {(await next_message(other)).payload for _ in range(10)} == everything
        got = {first: [], second: []}

        async def drain(client):
            try:
                while True:
                    got[client].append((await next_message(client, timeout=1.0)).payload)
            except TimeoutError:
                pass

        await asyncio.gather(drain(first), drain(second))
        assert sorted(got[first] + got[second]) == sorted(everything)     # each exactly once
        assert got[first] and got[second]                # both members took a share


async def test_unsubscribed_member_leaves_the_group(target):
    async with v5_client(target, "stays") as stays, v5_client(target, "leaves") as leaves, \
            v5_client(target, "pub") as pub:
        for client in (stays, leaves):
            await client.subscribe("$share/g/leave/x", qos=1)
        await leaves.unsubscribe("$share/g/leave/x")
        for index in range(4):
            await pub.publish("leave/x", str(index).encode(), qos=1)
        assert [(await next_message(stays)).payload for _ in range(4)] == [b"0", b"1", b"2", b"3"]


async def test_shared_subscription_gets_no_retained_messages():
    """v5.0 3.3.1.3: retained messages go to a new *Non-shared* Subscription. (Mosquitto
    2.0.11 sends them to a shared one as well, so this runs on the embedded broker only.)"""
    async with EmbeddedBroker() as broker:
        async with v5_client(broker, "pub") as pub:
            await pub.publish("kept/x", b"retained", qos=1, retain=True)
        raw, _ = await RawClient.connect(broker.port, "sharer")
        await subscribe(raw, "$share/g/kept/#", 1)
        await quiet(raw)
        await subscribe(raw, "kept/#", 1, packet_id=2)        # a plain one gets it
        assert (await raw.recv()).payload == b"retained"
        raw.close()


async def test_no_local_on_a_shared_subscription_is_a_protocol_error():
    """MQTT-3.8.3-4 (Mosquitto 2.0.11 accepts it, so embedded broker only)."""
    async with EmbeddedBroker() as broker:
        raw, _ = await RawClient.connect(broker.port, "local")
        raw.send(p.Subscribe(1, [("$share/g/t", p.SubscriptionOptions(1, no_local=True))]))
        assert await raw.until_closed() == [p.Disconnect(p.Reason.PROTOCOL_ERROR)]


async def test_offline_member_with_a_kept_session_is_skipped_while_another_is_connected():
    async with EmbeddedBroker() as broker:
        away, _ = await RawClient.connect(broker.port, "away", properties=KEEP)
        await subscribe(away, "$share/g/turns/#", 1)
        away.send(p.Disconnect())
        await away.until_closed()
        await wait_until(lambda: not broker.sessions["away"].connected)
        async with v5_client(broker, "here") as here, v5_client(broker, "pub") as pub:
            await here.subscribe("$share/g/turns/#", qos=1)
            for index in range(3):
                await pub.publish("turns/x", str(index).encode(), qos=1)
            assert [(await next_message(here)).payload for _ in range(3)] == [b"0", b"1", b"2"]
        # with no member connected the kept session queues the group's message
        async with v5_client(broker, "pub") as pub:
            await pub.publish("turns/x", b"for whoever comes back", qos=1)
        away, connack = await RawClient.connect(broker.port, "away", clean_start=False, properties=KEEP)
        assert connack.session_present is True
        message = await away.recv()
        assert message.payload == b"for whoever comes back"
        away.send(p.Ack(p.PacketType.PUBACK, message.packet_id))
        away.close()
