"""Last will: published when a client vanishes (killed, dropped, silent past keep-alive),
with its will properties, and not after a normal DISCONNECT."""

import asyncio
import os
import signal

import pytest
import aiomqtt
from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import (RawClient, mosquitto_sub, next_message, stop_process, v5_client,
                             wait_for_subscription, wait_until)

STATUS = "handbus/v1/rig1/status"
OFFLINE = b'{"api": 1, "rig": "rig1", "state": "offline"}'


@pytest.fixture
async def broker():
    async with EmbeddedBroker() as running:
        yield running


async def test_will_of_a_killed_mosquitto_sub_is_published_and_retained(broker):
    doomed = await mosquitto_sub(broker, "-V", "mqttv5", "-i", "doomed", "-t", "keepalive/none",
                                 "--will-topic", STATUS, "--will-payload", OFFLINE.decode(),
                                 "--will-qos", "1", "--will-retain")
    try:
        async with v5_client(broker, "watcher") as watcher:
            await watcher.subscribe(STATUS, qos=1)
            await wait_for_subscription(broker, "keepalive/none")
            os.kill(doomed.pid, signal.SIGKILL)
            message = await next_message(watcher)
            assert (str(message.topic), message.payload, message.qos) == (STATUS, OFFLINE, 1)
    finally:
        await stop_process(doomed)
    assert broker.retained[STATUS].payload == OFFLINE
    assert "doomed" not in broker.sessions


async def test_will_properties_reach_the_subscriber_when_the_socket_drops(broker):
    async with v5_client(broker, "watcher") as watcher:
        await watcher.subscribe("wills/#", qos=1)
        will = p.Will("wills/raw", b"bye", 1, False, [
            (p.Prop.WILL_DELAY_INTERVAL, 0), (p.Prop.CONTENT_TYPE, "application/json"),
            (p.Prop.RESPONSE_TOPIC, "wills/answer"), (p.Prop.CORRELATION_DATA, b"\x01\x02"),
            (p.Prop.USER_PROPERTY, ("rig", "rig1"))])
        raw, _ = await RawClient.connect(broker.port, "dropper", will=will)
        raw.drop()
        message = await next_message(watcher)
        assert message.payload == b"bye"
        props = message.properties
        assert props.ContentType == "application/json"
        assert props.ResponseTopic == "wills/answer"
        assert props.CorrelationData == b"\x01\x02"
        assert props.UserProperty == [("rig", "rig1")]


async def test_no_will_after_normal_disconnect_but_will_after_reason_0x04(broker):
    async with v5_client(broker, "watcher") as watcher:
        await watcher.subscribe("wills/#", qos=1)
        polite = aiomqtt.Client("127.0.0.1", broker.port, identifier="polite",
                                protocol=aiomqtt.ProtocolVersion.V5,
                                will=aiomqtt.Will("wills/polite", b"should not appear", 1))
        async with polite:
            pass                                        # DISCONNECT 0x00 on exit
        await wait_until(lambda: "polite" not in broker.sessions)
        raw, _ = await RawClient.connect(broker.port, "leaver",
                                         will=p.Will("wills/leaver", b"asked for it", 1))
        raw.send(p.Disconnect(p.Reason.DISCONNECT_WITH_WILL))
        message = await next_message(watcher)
        assert message.payload == b"asked for it"     # the polite client's will never came first


async def test_silent_client_is_cut_after_one_and_a_half_keep_alives(broker):
    async with v5_client(broker, "watcher") as watcher:
        await watcher.subscribe("wills/#", qos=1)
        silent, connack = await RawClient.connect(broker.port, "silent", keep_alive=1,
                                                  will=p.Will("wills/silent", b"timed out", 0))
        assert connack.reason_code == 0
        assert await silent.until_closed(timeout=20) == [p.Disconnect(p.Reason.KEEP_ALIVE_TIMEOUT)]
        assert (await next_message(watcher)).payload == b"timed out"
    assert broker.stats.keepalive_timeouts == 1


async def test_client_that_pings_stays_connected():
    async with EmbeddedBroker() as broker:
        raw, _ = await RawClient.connect(broker.port, "pinger", keep_alive=1)
        for _ in range(8):                  # 8 x 0.4 s: twice the 1.5 s allowance
            raw.send(p.Pingreq())
            assert await raw.recv() == p.Pingresp()
            await asyncio.sleep(0.4)
        assert "pinger" in broker.sessions and broker.stats.keepalive_timeouts == 0
        raw.close()


async def test_will_is_subject_to_the_acl(tmp_path):
    acl = tmp_path / "acl"
    acl.write_text("topic read wills/#\ntopic write allowed/#\n")
    async with EmbeddedBroker(acl_file=acl) as broker:
        async with v5_client(broker, "watcher") as watcher:
            await watcher.subscribe("wills/#", qos=1)
            raw, _ = await RawClient.connect(broker.port, "sneaky", will=p.Will("wills/forged", b"x"))
            raw.drop()
            await wait_until(lambda: "sneaky" not in broker.sessions)
            assert broker.stats.acl_denied_publishes == 1
            assert broker.stats.messages_received == 0          # the forged will was never routed
