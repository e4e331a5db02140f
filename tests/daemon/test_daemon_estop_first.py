"""Stop first, always (issue 12, items 1 and 3): anything on cmd/estop stops a jogging
emulated rig whatever its payload, and is answered ok with a warning; retained commands
never run (the clear of one neither). Against the real hand-daemon --sim and Mosquitto."""

from __future__ import annotations

import asyncio
import json
import subprocess

import pytest
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from daemon_fixtures import Api, DaemonProcess, broker, daemon, status_of, wait_until  # noqa: F401
from mosquitto import Mosquitto

STOPPED_STATES = ("QUICK_STOP_ACTIVE", "SWITCH_ON_DISABLED")


async def publish(api: Api, command: str, payload: bytes, *, retain: bool = False) -> asyncio.Future:
    """A request with any payload, retained or not: the future of its reply (Api.send)."""
    return await api.send(command, payload, retain=retain)


async def jogging(api: Api) -> None:
    """From ready: armed, the gripper enabled and jogging (a 2 s dead-man, renewed by nobody)."""
    await api.jog_gripper()


async def stopped(api: Api) -> None:
    """Quick-stopped, which the jog's dead-man never does (it only commands 0 velocity with
    the power stage on): the drive leaves OPERATION_ENABLED, then its power stage is off."""
    await api.wait_for(lambda: api.telemetry("gripper")[-1]["state"] in STOPPED_STATES, what="gripper quick-stopped")
    await api.wait_for(lambda: api.telemetry("gripper")[-1]["state"] == "SWITCH_ON_DISABLED",
                       what="quick stop complete (power stage off)")


MALFORMED = {
    "not JSON": b"STOP!",
    "reason of 300 characters": json.dumps({"reason": "x" * 300}).encode(),
    "unknown field": json.dumps({"reason": "test", "force": True}).encode(),
    "a JSON array": b"[1, 2]",
    "nested 50,000 deep": b"[" * 50_000,
    "a 5000-digit integer": b'{"reason": ' + b"9" * 5000 + b"}",
    "not UTF-8": b"\xff\xfe\x00STOP",
}


@pytest.mark.parametrize("what", list(MALFORMED) + ["retained"])
async def test_anything_on_estop_stops_a_jogging_rig_and_is_answered_ok_with_a_warning(broker, daemon, what):
    async with Api(broker, "t1") as api:
        await api.subscribe("telemetry/gripper")
        await api.wait_for(lambda: api.telemetry("gripper"), what="gripper telemetry")
        await jogging(api)
        if what == "retained":
            reply = await asyncio.wait_for(await publish(api, "estop", b'{"reason": "retained test"}', retain=True), 20)
        else:
            reply = await asyncio.wait_for(await publish(api, "estop", MALFORMED[what]), 20)
        await stopped(api)
        assert reply["ok"] and reply["result"]["state"] == "estop", reply
        assert "warning" in reply["result"], reply
        if what == "retained":
            assert "retained" in reply["result"]["warning"], reply
            # The clear (an empty retained message) is an estop too: it stops (already stopped) and is answered.
            clear = await asyncio.wait_for(await publish(api, "estop", b"", retain=True), 20)
            assert clear["ok"] and clear["result"]["state"] == "estop", clear
        else:
            assert "the payload was not used" in reply["result"]["warning"], reply
        assert status_of(broker, "t1")["state"] == "estop"
        assert (await api.ok("reset"))["state"] == "ready"


async def test_a_valid_estop_reason_is_the_status_reason_and_no_warning(broker, daemon):
    async with Api(broker, "t1") as api:
        result = await api.ok("estop", {"reason": "operator pressed the button"})
        assert result == {"state": "estop"}, result
        await api.wait_for(lambda: (status_of(broker, "t1") or {}).get("reason") == "operator pressed the button",
                           what="the reason in the retained status")
        assert (await api.ok("reset"))["state"] == "ready"


async def test_a_retained_arm_is_refused_never_runs_and_its_clear_is_not_run_as_empty_params(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.subscribe("events/refused")
        assert status_of(broker, "t1")["state"] == "ready"
        reply = await asyncio.wait_for(await publish(api, "arm", b"{}", retain=True), 20)
        assert not reply["ok"] and reply["error"]["code"] == "retained", reply
        clear = await asyncio.wait_for(await publish(api, "arm", b"", retain=True), 20)
        assert not clear["ok"] and clear["error"]["code"] == "retained", clear
        assert "clear" in clear["error"]["message"], clear
        refused = await api.wait_for(lambda: len(api.messages.get("events/refused", [])) >= 2 and
                                     api.messages["events/refused"], what="two refused events")
        assert [e["code"] for e in refused[-2:]] == ["retained", "retained"] and refused[-1]["command"] == "arm"
        info = await api.ok("info")
        assert info["state"] == "ready", info                 # never armed
        assert status_of(broker, "t1")["state"] == "ready"


@pytest.fixture
def own_broker(tmp_path):
    m = Mosquitto(tmp_path / "own-broker").start()
    yield m
    m.stop()


async def test_a_retained_arm_does_not_re_arm_a_disarmed_rig_when_the_link_comes_back(own_broker, tmp_path):
    """The broker keeps a retained command for whoever subscribes next, and the daemon
    subscribes again on every reconnect: a retained arm in the broker when the daemon's link
    comes back must not arm it (retain handling 2: not sent; were it sent, refused)."""
    broker, rig = own_broker, "tret"
    d = DaemonProcess(broker, rig, tmp_path)
    try:
        d.wait_ready()
        broker.stop()                       # the daemon's link drops
        broker.start()                      # same port; the retained arm is stored at once
        subprocess.run(["mosquitto_pub", *broker.auth("operator"), "-q", "1", "-r", "-t",
                        f"handbus/v1/{rig}/cmd/arm", "-m", "{}"], check=True, timeout=10)
        await wait_until(lambda: (status_of(broker, rig) or {}).get("pid") == d.proc.pid,
                         "the daemon reconnected (status republished)", 60)
        # Requests are served in order: a stored arm delivered at the subscription would have
        # run before this info, which was sent after it.
        async with Api(broker, rig) as api:
            assert (await api.ok("info"))["state"] == "ready", d.log()
        assert status_of(broker, rig)["state"] == "ready", d.log()
    finally:
        subprocess.run(["mosquitto_pub", *broker.auth("operator"), "-r", "-n", "-t", f"handbus/v1/{rig}/cmd/arm"],
                       timeout=10)
        assert d.terminate() == 0, d.log()


async def test_a_reply_goes_only_under_reply_and_a_request_pointing_elsewhere_is_not_run(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.subscribe("events/refused")
        await api.subscribe("status")
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic = "handbus/v1/t1/status"          # would overwrite the retained status
        props.CorrelationData = b"x"
        await api._client.publish("handbus/v1/t1/cmd/arm", b"{}", qos=1, properties=props)
        refused = await api.wait_for(lambda: api.messages.get("events/refused"), what="a refused event")
        assert refused[-1]["command"] == "arm" and "Response Topic" in refused[-1]["message"], refused
        info = await api.ok("info")
        # Not armed (a fault the loaded machine's emulator may raise meanwhile is not the point here).
        assert info["state"] in ("ready", "fault"), info
        assert all("ok" not in m for m in api.messages.get("status", [])), api.messages["status"]
