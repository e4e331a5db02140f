"""A blocking paho client of hand-daemon's API for tests that send many requests from
ordinary (non-async) test functions, e.g. hypothesis ones: every reply kept by correlation
data (so a second reply to one request is seen), the last retained status, the gripper's
and table's telemetry, and the ``refused`` events."""

from __future__ import annotations

import json
import threading
import time
import uuid

import paho.mqtt.client as mqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from mosquitto import PASSWORDS, Mosquitto


class SyncApi:
    def __init__(self, broker: Mosquitto, rig: str, account: str = "operator"):
        self.rig = rig
        self.root = f"handbus/v1/{rig}"
        self.replies: dict[bytes, list[dict]] = {}
        self.status: dict | None = None
        self.telemetry: dict[str, list[dict]] = {}
        self.refused: list[dict] = []
        self._cond = threading.Condition()
        client_id = f"sync-{uuid.uuid4().hex[:8]}"
        # The ACL lets a client read only the replies under reply/<its user>/<its client id>.
        self.reply_topic = f"{self.root}/reply/{account}/{client_id}"
        self._client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5)
        self._client.username_pw_set(account, PASSWORDS[account])
        self._client.on_message = self._on_message
        self._client.connect("127.0.0.1", broker.port, keepalive=30)
        self._client.loop_start()
        for topic, qos in ((self.reply_topic, 1), (f"{self.root}/status", 1), (f"{self.root}/telemetry/gripper", 0),
                           (f"{self.root}/telemetry/table", 0), (f"{self.root}/events/refused", 1)):
            _, mid = self._client.subscribe(topic, qos)
        time.sleep(0.3)     # let the subscriptions land

    def close(self) -> None:
        self._client.loop_stop()
        self._client.disconnect()

    def _on_message(self, client, userdata, message) -> None:
        topic = message.topic
        try:
            body = json.loads(message.payload)
        except ValueError:
            body = {"undecodable": message.payload[:200].hex()}
        with self._cond:
            if topic == self.reply_topic:
                corr = getattr(message.properties, "CorrelationData", None)
                self.replies.setdefault(corr, []).append(body)
            elif topic.endswith("/status"):
                self.status = body
            elif "/telemetry/" in topic:
                self.telemetry.setdefault(topic.rsplit("/", 1)[1], []).append(body)
            elif topic.endswith("/events/refused"):
                self.refused.append(body)
            self._cond.notify_all()

    def send(self, command: str, payload: bytes, *, retain: bool = False, response_topic: str | None = None) -> bytes:
        """Publish one request; its correlation data (the key of ``replies``)."""
        corr = uuid.uuid4().bytes
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic = response_topic or self.reply_topic
        props.CorrelationData = corr
        info = self._client.publish(f"{self.root}/cmd/{command}", payload, qos=1, retain=retain, properties=props)
        info.wait_for_publish(10)
        return corr

    def request(self, command: str, payload: bytes = b"{}", timeout_s: float = 20.0, **kw) -> dict:
        """One request and its (first) reply; AssertionError if none comes in ``timeout_s``
        (only a guard against hangs)."""
        corr = self.send(command, payload, **kw)
        with self._cond:
            if not self._cond.wait_for(lambda: self.replies.get(corr), timeout_s):
                raise AssertionError(f"no reply to {command} {payload[:80]!r} within {timeout_s:g} s")
            return self.replies[corr][0]

    def ok(self, command: str, params: dict | None = None, **kw) -> dict:
        reply = self.request(command, json.dumps(params or {}).encode(), **kw)
        assert reply["ok"], (command, params, reply)
        return reply["result"]

    def wait(self, condition, what: str, timeout_s: float = 20.0):
        """The first truthy ``condition()`` (called under the client's lock)."""
        with self._cond:
            value = self._cond.wait_for(condition, timeout_s)
        if not value:
            raise AssertionError(f"{what} not reached within {timeout_s:g} s")
        return value
