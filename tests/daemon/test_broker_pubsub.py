"""Publish/subscribe through the embedded broker with real clients: aiomqtt (paho) and the
independent Mosquitto command-line clients, MQTT 5 and 3.1.1."""

import json

import aiomqtt
import pytest
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.subscribeoptions import SubscribeOptions

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import (CMD, REPLY, RawClient, mosquitto_pub, mosquitto_sub, next_message,
                             read_lines, stop_process, v5_client, wait_for_subscription)


@pytest.fixture
async def broker():
    async with EmbeddedBroker() as running:
        yield running


async def test_wildcards_deliver_to_mosquitto_sub_v311_and_v5(broker):
    sub311 = await mosquitto_sub(broker, "-t", "handbus/v1/+/telemetry/#", "-v", "-i", "s311")
    sub5 = await mosquitto_sub(broker, "-V", "mqttv5", "-t", "handbus/v1/rig1/#", "-v", "-i", "s5")
    try:
        await wait_for_subscription(broker, "handbus/v1/+/telemetry/#")
        await wait_for_subscription(broker, "handbus/v1/rig1/#")
        async with v5_client(broker, "pub") as client:
            await client.publish("handbus/v1/rig1/telemetry/ft", b"f1", qos=1)
            await client.publish("handbus/v1/rig2/telemetry/ft", b"f2", qos=1)
            await client.publish("handbus/v1/rig1/status", b"s", qos=1)
            await client.publish("$SYS/handbus", b"hidden", qos=1)   # '+' and '#' skip $ topics
            await client.publish("other/x", b"nobody", qos=1)
        assert await read_lines(sub311, 2) == ["handbus/v1/rig1/telemetry/ft f1",
                                               "handbus/v1/rig2/telemetry/ft f2"]
        assert await read_lines(sub5, 2) == ["handbus/v1/rig1/telemetry/ft f1",
                                             "handbus/v1/rig1/status s"]
    finally:
        await stop_process(sub311)
        await stop_process(sub5)


async def test_retained_message_reaches_late_subscribers_until_cleared(broker):
    code, out = await mosquitto_pub(broker, "-t", "handbus/v1/rig1/status", "-m", '{"state":"ready"}',
                                    "-r", "-q", "1")
    assert code == 0, out
    async with v5_client(broker, "late") as client:
        await client.subscribe("handbus/v1/rig1/#", qos=1)
        message = await next_message(client)
        assert (str(message.topic), message.payload, message.retain) == \
            ("handbus/v1/rig1/status", b'{"state":"ready"}', True)
        # a live subscriber gets new retained messages with retain 0 (not retain-as-published)
        await client.publish("handbus/v1/rig1/status", b"", qos=1, retain=True)
        cleared = await next_message(client)
        assert cleared.payload == b"" and cleared.retain is False
    assert "handbus/v1/rig1/status" not in broker.retained
    async with v5_client(broker, "later") as client:
        await client.subscribe("handbus/v1/rig1/#", qos=1)
        await client.publish("handbus/v1/rig1/marker", b"m", qos=1)
        assert (await next_message(client)).payload == b"m"      # nothing retained came first


async def test_qos_1_and_2_both_directions_and_downgrade_to_granted(broker):
    async with v5_client(broker, "sub") as sub, v5_client(broker, "pub") as pub:
        await sub.subscribe("q/two", qos=2)
        await sub.subscribe("q/one", qos=1)
        await pub.publish("q/two", b"exactly-once", qos=2)
        await pub.publish("q/one", b"2-but-granted-1", qos=2)
        await pub.publish("q/two", b"1-stays-1", qos=1)
        received = [await next_message(sub) for _ in range(3)]
        assert [(m.payload, m.qos) for m in received] == [
            (b"exactly-once", 2), (b"2-but-granted-1", 1), (b"1-stays-1", 1)]
    # the broker saw every QoS 2 flow completed in both directions
    assert broker.stats.messages_received == 3 and broker.stats.messages_sent == 3


async def test_qos2_duplicate_before_pubrel_is_delivered_once(broker):
    async with v5_client(broker, "sub") as sub:
        await sub.subscribe("dup/#", qos=2)
        raw, connack = await RawClient.connect(broker.port, "raw-pub")
        assert connack.reason_code == 0
        publish = p.Publish("dup/x", b"once", 2, False, False, 7)
        raw.send(publish)
        assert await raw.recv() == p.Ack(p.PacketType.PUBREC, 7)
        raw.send(p.Publish("dup/x", b"once", 2, False, True, 7))         # resent with DUP
        assert await raw.recv() == p.Ack(p.PacketType.PUBREC, 7)
        raw.send(p.Ack(p.PacketType.PUBREL, 7))
        assert await raw.recv() == p.Ack(p.PacketType.PUBCOMP, 7)
        raw.send(p.Ack(p.PacketType.PUBREL, 99))                         # never published
        assert await raw.recv() == p.Ack(p.PacketType.PUBCOMP, 99, p.Reason.PACKET_IDENTIFIER_NOT_FOUND)
        raw.send(p.Publish("dup/x", b"next", 1, False, False, 8))
        assert await raw.recv() == p.Ack(p.PacketType.PUBACK, 8)
        assert (await next_message(sub)).payload == b"once"
        assert (await next_message(sub)).payload == b"next"
        raw.close()


async def test_request_response_properties_forwarded_unchanged(broker):
    """The daemon's API round trip: a mosquitto_pub request with Response Topic and
    Correlation Data, answered by an aiomqtt responder, read back by mosquitto_sub -F %j."""
    reply_topic = f"{REPLY}/cli-1"
    replies = await mosquitto_sub(broker, "-V", "mqttv5", "-t", reply_topic, "-F", "%j", "-i", "cli-1")
    try:
        async with v5_client(broker, "daemon") as daemon:
            await daemon.subscribe(f"{CMD}/+", qos=1)
            await wait_for_subscription(broker, reply_topic)
            code, out = await mosquitto_pub(
                broker, "-V", "mqttv5", "-t", f"{CMD}/info", "-m", "{}", "-q", "1",
                "-D", "publish", "response-topic", reply_topic,
                "-D", "publish", "correlation-data", "req-42",
                "-D", "publish", "user-property", "who", "tester",
                "-D", "publish", "content-type", "application/json",
                "-D", "publish", "payload-format-indicator", "1",
                "-D", "publish", "message-expiry-interval", "30")
            assert code == 0, out
            request = await next_message(daemon)
            props = request.properties
            assert props.ResponseTopic == reply_topic
            assert props.CorrelationData == b"req-42"
            assert props.UserProperty == [("who", "tester")]
            assert props.ContentType == "application/json"
            assert props.PayloadFormatIndicator == 1
            assert 29 <= props.MessageExpiryInterval <= 30     # counts down while held, never up
            answer = Properties(PacketTypes.PUBLISH)
            answer.CorrelationData = props.CorrelationData
            answer.UserProperty = [("b", "2"), ("a", "1"), ("b", "3")]
            await daemon.publish(props.ResponseTopic, b'{"ok": true, "result": {}}', qos=1,
                                 properties=answer)
        [line] = await read_lines(replies, 1)
    finally:
        await stop_process(replies)
    reply = json.loads(line)
    assert reply["topic"] == reply_topic
    assert json.loads(reply["payload"]) == {"ok": True, "result": {}}
    assert reply["properties"]["correlation-data"] == "req-42"


async def test_user_properties_keep_their_order_and_repeats(broker):
    async with v5_client(broker, "a") as sub, v5_client(broker, "b") as pub:
        await sub.subscribe("order", qos=0)
        props = Properties(PacketTypes.PUBLISH)
        props.UserProperty = [("b", "2"), ("a", "1"), ("b", "3")]
        await pub.publish("order", b"x", properties=props)
        assert (await next_message(sub)).properties.UserProperty == [("b", "2"), ("a", "1"), ("b", "3")]


async def test_no_local_retain_handling_and_retain_as_published(broker):
    async with v5_client(broker, "self") as client, v5_client(broker, "other") as other:
        await other.publish("r/kept", b"old", qos=1, retain=True)
        # no-local: the client's own messages are not echoed; others' still are
        await client.subscribe("n/#", options=SubscribeOptions(qos=1, noLocal=True))
        await client.publish("n/x", b"mine", qos=1)
        await other.publish("n/x", b"theirs", qos=1)
        assert (await next_message(client)).payload == b"theirs"
        # retain handling 1: retained sent for a new subscription only; 2: never
        await client.subscribe("r/#", options=SubscribeOptions(qos=1, retainHandling=1))
        assert (await next_message(client)).payload == b"old"
        await client.subscribe("r/#", options=SubscribeOptions(qos=1, retainHandling=1))
        await client.subscribe("r/+", options=SubscribeOptions(qos=1, retainHandling=2,
                                                              retainAsPublished=True))
        await other.publish("r/new", b"fresh", qos=1, retain=True)
        fresh = await next_message(client)       # overlapping subs: one copy, rap from r/+
        assert (fresh.payload, fresh.retain) == (b"fresh", True)
        await other.publish("n/y", b"marker", qos=1)
        assert (await next_message(client)).payload == b"marker"   # nothing else was queued


async def test_unsubscribe_and_suback_codes_on_a_raw_v5_connection(broker):
    raw, connack = await RawClient.connect(broker.port, "")
    assigned = p.prop_get(connack.properties, p.Prop.ASSIGNED_CLIENT_IDENTIFIER)
    assert assigned and assigned in broker.sessions                 # empty id -> assigned one
    assert p.prop_get(connack.properties, p.Prop.MAXIMUM_PACKET_SIZE) == broker.max_packet_size
    raw.send(p.Subscribe(1, [("ok/+", p.SubscriptionOptions(2)), ("bad/#/x", p.SubscriptionOptions(0)),
                             ("$share/g/t", p.SubscriptionOptions(1))]))
    assert await raw.recv() == p.Suback(1, [2, p.Reason.TOPIC_FILTER_INVALID,
                                            p.Reason.SHARED_SUBSCRIPTIONS_NOT_SUPPORTED])
    raw.send(p.Unsubscribe(2, ["ok/+", "never"]))
    assert await raw.recv() == p.Unsuback(2, [0, p.Reason.NO_SUBSCRIPTION_EXISTED])
    raw.send(p.Pingreq())
    assert await raw.recv() == p.Pingresp()
    raw.send(p.Disconnect())
    assert await raw.until_closed() == []


async def test_subscription_identifiers_and_session_expiry_refused_politely(broker):
    raw, connack = await RawClient.connect(
        broker.port, "subid", properties=[(p.Prop.SESSION_EXPIRY_INTERVAL, 3600)])
    assert p.prop_get(connack.properties, p.Prop.SESSION_EXPIRY_INTERVAL) == 0   # not kept
    assert connack.session_present is False
    raw.send(p.Subscribe(1, [("id/#", p.SubscriptionOptions(0))], [(p.Prop.SUBSCRIPTION_IDENTIFIER, 42)]))
    assert await raw.recv() == p.Suback(1, [0])
    async with v5_client(broker, "pub") as pub:
        await pub.publish("id/x", b"tagged", qos=1)
    message = await raw.recv()
    assert message.payload == b"tagged"
    assert p.prop_get(message.properties, p.Prop.SUBSCRIPTION_IDENTIFIER) == 42
    raw.close()


async def test_client_topic_alias_is_resolved(broker):
    async with v5_client(broker, "sub") as sub:
        await sub.subscribe("alias/#")
        raw, _ = await RawClient.connect(broker.port, "aliaser")
        raw.send(p.Publish("alias/long/topic", b"1", 1, False, False, 1, [(p.Prop.TOPIC_ALIAS, 3)]))
        raw.send(p.Publish("", b"2", 1, False, False, 2, [(p.Prop.TOPIC_ALIAS, 3)]))
        assert [await raw.recv(), await raw.recv()] == [p.Ack(p.PacketType.PUBACK, 1),
                                                         p.Ack(p.PacketType.PUBACK, 2)]
        first, second = await next_message(sub), await next_message(sub)
        assert [str(first.topic), str(second.topic)] == ["alias/long/topic"] * 2
        assert second.properties is None or not hasattr(second.properties, "TopicAlias")
        raw.close()


async def test_second_connection_with_the_same_id_takes_over(broker):
    old, _ = await RawClient.connect(broker.port, "same-id")
    new, connack = await RawClient.connect(broker.port, "same-id")
    assert connack.reason_code == 0
    assert await old.until_closed() == [p.Disconnect(p.Reason.SESSION_TAKEN_OVER)]
    new.send(p.Pingreq())
    assert await new.recv() == p.Pingresp()
    assert broker.sessions["same-id"] is not None and len(broker.sessions) == 1
    new.close()


async def test_v311_refusals_use_311_return_codes(tmp_path):
    async with EmbeddedBroker() as broker:
        raw = await RawClient.open(broker.port, p.MQTT_311)
        raw.send(p.Connect("", p.MQTT_311, clean_start=False))
        assert await raw.recv() == p.Connack(2)                  # identifier rejected
        raw = await RawClient.open(broker.port, p.MQTT_311)
        raw.send_bytes(b"\x10\x0f\x00\x04MQTT\x07\x02\x00\x3c\x00\x03abc")   # level 7
        assert await raw.until_closed() == [p.Connack(1)]        # unacceptable protocol version


async def test_aiomqtt_v311_client_works_too(broker):
    async with aiomqtt.Client("127.0.0.1", broker.port, identifier="old",
                              protocol=aiomqtt.ProtocolVersion.V311) as old, \
            v5_client(broker, "new") as new:
        await old.subscribe("mix/#", qos=2)
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic = "dropped/for/311"
        await new.publish("mix/a", b"to an old client", qos=2, properties=props)
        message = await next_message(old)
        assert (message.payload, message.qos) == (b"to an old client", 2)


async def test_receive_maximum_zero_is_refused_as_a_protocol_error(broker):
    raw = await RawClient.open(broker.port)
    raw.send(p.Connect("zero", properties=[(p.Prop.RECEIVE_MAXIMUM, 0)]))
    assert await raw.until_closed() == [p.Connack(p.Reason.PROTOCOL_ERROR)]


async def test_outgoing_qos1_waits_for_the_clients_receive_maximum(broker):
    """With Receive Maximum 2 the broker has at most two unacknowledged messages out."""
    raw, _ = await RawClient.connect(broker.port, "narrow", properties=[(p.Prop.RECEIVE_MAXIMUM, 2)])
    raw.send(p.Subscribe(1, [("win/#", p.SubscriptionOptions(1))]))
    assert await raw.recv() == p.Suback(1, [1])
    async with v5_client(broker, "pub") as pub:
        for index in range(5):
            await pub.publish("win/x", str(index).encode(), qos=1)
        first, second = await raw.recv(), await raw.recv()
        assert [first.payload, second.payload] == [b"0", b"1"]
        raw.send(p.Ack(p.PacketType.PUBACK, 999))              # unknown id frees nothing
        raw.send(p.Pingreq())
        assert await raw.recv() == p.Pingresp()                # and no third PUBLISH came first
        raw.send(p.Ack(p.PacketType.PUBACK, first.packet_id))
        third = await raw.recv()
        assert third.payload == b"2"
        for packet in (second, third):
            raw.send(p.Ack(p.PacketType.PUBACK, packet.packet_id))
        assert [(await raw.recv()).payload for _ in range(2)] == [b"3", b"4"]
    raw.close()


async def test_outgoing_qos2_flow_with_a_raw_subscriber(broker):
    raw, _ = await RawClient.connect(broker.port, "q2sub")
    raw.send(p.Subscribe(1, [("two", p.SubscriptionOptions(2))]))
    assert await raw.recv() == p.Suback(1, [2])
    async with v5_client(broker, "pub") as pub:
        await pub.publish("two", b"x", qos=2)
        message = await raw.recv()
        assert (message.qos, message.payload) == (2, b"x")
        raw.send(p.Ack(p.PacketType.PUBREC, message.packet_id))
        assert await raw.recv() == p.Ack(p.PacketType.PUBREL, message.packet_id)
        raw.send(p.Ack(p.PacketType.PUBCOMP, message.packet_id))
        await pub.publish("two", b"y", qos=2)
        assert (await raw.recv()).payload == b"y"
    raw.close()


async def test_message_larger_than_the_clients_maximum_packet_size_is_not_sent(broker):
    raw, _ = await RawClient.connect(broker.port, "small", properties=[(p.Prop.MAXIMUM_PACKET_SIZE, 100)])
    raw.send(p.Subscribe(1, [("size/#", p.SubscriptionOptions(0))]))
    assert await raw.recv() == p.Suback(1, [0])
    async with v5_client(broker, "pub") as pub:
        await pub.publish("size/big", bytes(200), qos=1)
        await pub.publish("size/small", b"fits", qos=1)
    assert (await raw.recv()).payload == b"fits"
    assert broker.stats.messages_dropped == 1
    raw.close()


async def test_mqtt_31_mqisdp_client_is_served(broker):
    old, connack = await RawClient.connect(broker.port, "old31", version=p.MQTT_31)
    assert connack == p.Connack(0)
    old.send(p.Subscribe(1, [("legacy/#", p.SubscriptionOptions(1))]))
    assert await old.recv() == p.Suback(1, [1])
    async with v5_client(broker, "pub") as pub:
        await pub.publish("legacy/x", b"hi", qos=1)
    message = await old.recv()
    assert (message.topic, message.payload, message.qos) == ("legacy/x", b"hi", 1)
    old.close()
