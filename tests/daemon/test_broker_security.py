"""Accounts from a mosquitto_passwd file and the contract's ACL, with real clients: the
viewer can watch and receive replies but its commands never reach the daemon."""

import aiomqtt
import pytest

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import (ACL_TEXT, CMD, PASSWORDS, REPLY, RawClient, make_password_file,
                             mosquitto_pub, mosquitto_sub, next_message, read_lines, stop_process,
                             v5_client, wait_for_subscription)


@pytest.fixture
async def secured(tmp_path):
    acl = tmp_path / "acl"
    acl.write_text(ACL_TEXT)
    passwd = make_password_file(tmp_path / "passwd")
    async with EmbeddedBroker(password_file=passwd, acl_file=acl) as broker:
        yield broker


def account(broker, user, identifier, password=None):
    return v5_client(broker, identifier, username=user,
                     password=PASSWORDS[user] if password is None else password)


async def test_good_password_accepted_bad_or_missing_refused_with_v5_codes(secured):
    async with account(secured, "operator", "op"):
        assert secured.sessions["op"].username == "operator"
    with pytest.raises(aiomqtt.MqttCodeError) as err:
        async with account(secured, "operator", "op2", password="wrong"):
            pass
    assert err.value.rc.value == p.Reason.BAD_USERNAME_OR_PASSWORD
    with pytest.raises(aiomqtt.MqttCodeError) as err:
        async with v5_client(secured, "anon"):
            pass
    assert err.value.rc.value == p.Reason.NOT_AUTHORIZED
    assert secured.stats.auth_failures == 2


async def test_mosquitto_clients_authenticate_in_311_and_5(secured):
    code, out = await mosquitto_pub(secured, "-u", "operator", "-P", "op-secret", "-t", f"{CMD}/info",
                                    "-m", "{}")
    assert code == 0, out
    code, out = await mosquitto_pub(secured, "-u", "operator", "-P", "nope", "-t", f"{CMD}/info", "-m", "{}")
    assert code != 0 and "bad user name or password" in out.lower(), out
    code, out = await mosquitto_pub(secured, "-V", "mqttv5", "-u", "viewer", "-P", "wrong",
                                    "-t", f"{REPLY}/x", "-m", "{}")
    assert code != 0 and "bad user name or password" in out.lower(), out
    raw = await RawClient.open(secured.port, p.MQTT_311)
    raw.send(p.Connect("anon311", p.MQTT_311))
    assert await raw.until_closed() == [p.Connack(5)]          # 3.1.1: not authorised


async def test_viewer_cannot_command_the_rig_but_operator_can(secured):
    async with account(secured, "daemon", "hand-daemon") as daemon, \
            account(secured, "viewer", "viewer-1") as viewer, \
            account(secured, "operator", "operator-1") as operator:
        await daemon.subscribe(f"{CMD}/+", qos=1)
        await daemon.subscribe(f"{REPLY}/#", qos=1)
        # QoS 1 from the viewer is acknowledged (0x87 in v5, see the raw test) and dropped;
        # once its PUBACK is back the broker has already decided, so ordering proves it.
        await viewer.publish(f"{CMD}/jog", b'{"axis": "finger", "velocity": 1}', qos=1)
        await viewer.publish(f"{CMD}/grasp", b"{}", qos=0)
        await viewer.publish(f"{REPLY}/viewer-1", b"viewer may write its reply topic", qos=1)
        await operator.publish(f"{CMD}/jog", b'{"axis": "finger", "velocity": 0.5}', qos=1)
        first, second = await next_message(daemon), await next_message(daemon)
        assert (str(first.topic), first.payload) == (f"{REPLY}/viewer-1", b"viewer may write its reply topic")
        assert (str(second.topic), second.payload) == (f"{CMD}/jog", b'{"axis": "finger", "velocity": 0.5}')
    assert secured.stats.acl_denied_publishes == 2


async def test_viewer_gets_puback_0x87_and_suback_0x87_on_a_raw_v5_connection(secured):
    raw, connack = await RawClient.connect(secured.port, "viewer-raw", username="viewer",
                                           password=b"view-secret")
    assert connack.reason_code == 0
    raw.send(p.Publish(f"{CMD}/estop", b"{}", 1, False, False, 5))
    assert await raw.recv() == p.Ack(p.PacketType.PUBACK, 5, p.Reason.NOT_AUTHORIZED)
    raw.send(p.Publish(f"{CMD}/estop", b"{}", 2, False, False, 6))
    assert await raw.recv() == p.Ack(p.PacketType.PUBREC, 6, p.Reason.NOT_AUTHORIZED)
    raw.send(p.Subscribe(7, [("handbus/v1/rig1/#", p.SubscriptionOptions(1)),
                             ("#", p.SubscriptionOptions(1)),
                             ("other/topic", p.SubscriptionOptions(0))]))
    assert await raw.recv() == p.Suback(7, [1, p.Reason.NOT_AUTHORIZED, p.Reason.NOT_AUTHORIZED])
    raw.close()


async def test_viewer_watches_with_mosquitto_sub_and_cannot_publish_with_mosquitto_pub(secured):
    watcher = await mosquitto_sub(secured, "-V", "mqttv5", "-u", "viewer", "-P", "view-secret",
                                  "-t", "handbus/v1/rig1/#", "-v", "-i", "viewer-sub")
    try:
        await wait_for_subscription(secured, "handbus/v1/rig1/#")
        code, out = await mosquitto_pub(secured, "-V", "mqttv5", "-u", "viewer", "-P", "view-secret",
                                        "-t", f"{CMD}/grasp", "-m", "from viewer", "-q", "1")
        assert "not authorized" in out.lower(), out        # its PUBACK carried 0x87
        async with account(secured, "operator", "operator-1") as operator:
            await operator.publish(f"{CMD}/grasp", b"from operator", qos=1)
        assert await read_lines(watcher, 1) == [f"{CMD}/grasp from operator"]
    finally:
        await stop_process(watcher)
    assert secured.stats.acl_denied_publishes == 1


async def test_anonymous_allowed_explicitly_gets_only_the_anonymous_section(tmp_path):
    acl = tmp_path / "acl"
    acl.write_text("topic read handbus/v1/+/status\n" + ACL_TEXT)
    passwd = make_password_file(tmp_path / "passwd")
    async with EmbeddedBroker(password_file=passwd, acl_file=acl, allow_anonymous=True) as broker:
        raw, connack = await RawClient.connect(broker.port, "anon")
        assert connack.reason_code == 0
        raw.send(p.Subscribe(1, [("handbus/v1/+/status", p.SubscriptionOptions(0)),
                                 ("handbus/v1/rig1/telemetry/#", p.SubscriptionOptions(0))]))
        assert await raw.recv() == p.Suback(1, [0, p.Reason.NOT_AUTHORIZED])
        raw.close()
