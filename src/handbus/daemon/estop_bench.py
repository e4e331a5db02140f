"""The e-stop's latency, end to end: ``python -m handbus.daemon.estop_bench``.

``hand-daemon --sim`` (the emulated reference rig, free-running clock: the emulator paces
itself to wall time, and the daemon sends SYNC at 500 Hz) behind a broker; each round the
gripper jogs and the table is enabled, then a client publishes ``cmd/estop`` and a listener
of its own on the emulated CAN bus (udp_multicast, the daemon's --sim-port) reads every
drive's TPDO1 statusword. Two figures per round, from the publish:

- ``stopping``: every drive has left OPERATION_ENABLED (quick stop active, or further);
- ``disabled``: every drive reports SWITCH_ON_DISABLED (the reference drives' quick-stop
  option: power stage off once the ramp is done). This includes the drive's own ramp down.

p50/p99/max over ``--rounds`` (100). The clock is the bench's: publish time to the moment
the listener thread receives the frame, so MQTT, the daemon, the bus and the emulator all
count. The machine's other load counts too: run it on a quiet machine to compare figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import paho.mqtt.client as mqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from handbus.bus.config import free_udp_port
from handbus.daemon.bench import REFERENCE_RIG, add_scheduling_argument, chosen_scheduling, daemon_on_broker, operator_login
from handbus.protocol.cia402 import PowerState, decode_state
from handbus.protocol.pdo import decode_tpdo1
from handbus.rig_file import load_rig

RIG = "estop-bench"


class BusWatch:
    """Every drive's power state from its TPDO1, as (receive time, state) per node id."""

    def __init__(self, channel: str, port: int, node_ids: list[int]):
        self.node_ids = node_ids
        self.states: dict[int, list[tuple[float, PowerState]]] = {n: [] for n in node_ids}
        self._lock = threading.Lock()
        self._bus = can.Bus(interface="udp_multicast", channel=channel, port=port)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, name="bus-watch", daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        cob_ids = {0x180 + n: n for n in self.node_ids}
        while not self._stop.is_set():
            msg = self._bus.recv(0.1)
            if msg is None or msg.arbitration_id not in cob_ids:
                continue
            now = time.monotonic()
            try:
                state = decode_state(decode_tpdo1(bytes(msg.data))[0])
            except Exception:
                continue
            node = cob_ids[msg.arbitration_id]
            with self._lock:
                seen = self.states[node]
                if not seen or seen[-1][1] != state:      # only the changes
                    seen.append((now, state))

    def current(self, node: int) -> PowerState | None:
        with self._lock:
            return self.states[node][-1][1] if self.states[node] else None

    def first_after(self, node: int, since: float, test) -> float | None:
        with self._lock:
            return next((t for t, s in self.states[node] if t >= since and test(s)), None)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._bus.shutdown()


class Requests:
    """A paho client (MQTT v5): requests with response topic and correlation data."""

    def __init__(self, port: int, rig: str, login: tuple[str, str] | None = None):
        """``login``: (user, password); the embedded broker takes commands only from the local
        operator (``operator_login``). Replies come under reply/<user>/<client id>, the only
        replies the broker's ACL lets a client read."""
        self.root = f"handbus/v1/{rig}"
        client_id = f"estop-bench-{uuid.uuid4().hex[:6]}"
        self.reply_topic = f"{self.root}/reply/{login[0] if login else 'anonymous'}/{client_id}"
        self.replies: dict[bytes, dict] = {}
        self.state: str | None = None
        self._cond = threading.Condition()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5)
        if login:
            self.client.username_pw_set(*login)
        self.client.on_message = self._on_message
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()
        self.client.subscribe([(self.reply_topic, 1), (f"{self.root}/status", 1)])
        time.sleep(0.3)

    def _on_message(self, client, userdata, message) -> None:
        body = json.loads(message.payload)
        with self._cond:
            if message.topic == self.reply_topic:
                self.replies[message.properties.CorrelationData] = body
            else:
                self.state = body.get("state")
            self._cond.notify_all()

    def send(self, command: str, params: dict | None = None) -> bytes:
        corr = uuid.uuid4().bytes
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic, props.CorrelationData = self.reply_topic, corr
        self.client.publish(f"{self.root}/cmd/{command}", json.dumps(params or {}), qos=1, properties=props)
        return corr

    def request(self, command: str, params: dict | None = None, timeout_s: float = 30.0) -> dict:
        corr = self.send(command, params)
        with self._cond:
            if not self._cond.wait_for(lambda: corr in self.replies, timeout_s):
                raise RuntimeError(f"no reply to {command} within {timeout_s:g} s")
            return self.replies.pop(corr)

    def ok(self, command: str, params: dict | None = None) -> dict:
        reply = self.request(command, params)
        if not reply["ok"]:
            raise RuntimeError(f"{command} {params or {}}: {reply['error']}")
        return reply["result"]

    def wait_state(self, state: str, timeout_s: float = 120.0) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: self.state == state, timeout_s):
                raise RuntimeError(f"status not {state} within {timeout_s:g} s (last: {self.state})")

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


def wait(condition, what: str, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.002)
    raise RuntimeError(f"{what} not seen within {timeout_s:g} s")


def one_round(api: Requests, bus: BusWatch, gripper: str, drives: list[int], first: bool) -> tuple[float, float]:
    if not first:
        api.ok("reset")
    api.ok("arm")
    api.ok("enable")                                  # every drive: gripper velocity, table position
    api.ok("jog", {"axis": gripper, "velocity": 20.0, "hold_s": 2.0})
    for node in drives:
        wait(lambda n=node: bus.current(n) == PowerState.OPERATION_ENABLED, f"node {node} enabled")
    time.sleep(0.05)                                  # moving
    t0 = time.monotonic()
    api.client.publish(f"{api.root}/cmd/estop", b"{}", qos=1)     # no reply wanted: the bus says when
    stopping = [wait(lambda n=node: bus.first_after(n, t0, lambda s: s != PowerState.OPERATION_ENABLED),
                     f"node {node} stopping") for node in drives]
    disabled = [wait(lambda n=node: bus.first_after(n, t0, lambda s: s == PowerState.SWITCH_ON_DISABLED),
                     f"node {node} disabled") for node in drives]
    api.wait_state("estop")
    return max(stopping) - t0, max(disabled) - t0


def figures(values_s: list[float]) -> dict:
    ms = np.asarray(values_s) * 1e3
    return {"p50_ms": round(float(np.percentile(ms, 50)), 2), "p99_ms": round(float(np.percentile(ms, 99)), 2),
            "max_ms": round(float(ms.max()), 2)}


def run(args) -> dict:
    spec = load_rig(REFERENCE_RIG)
    drives = [n for n in spec.nodes if n.kind in ("servo_amp", "ball_screw_table")]
    gripper = next(n.name for n in drives if n.kind == "servo_amp")
    sim_port = free_udp_port()
    with tempfile.TemporaryDirectory(prefix="estop-bench-") as tmp:
        tmp = Path(tmp)
        with daemon_on_broker(tmp, RIG, args.broker, "--sim-port", str(sim_port),
                              scheduling=args.scheduling) as (port, _, broker):
            bus = BusWatch(spec.bus["channel"], sim_port, [n.node_id for n in drives])
            api = None
            try:
                api = Requests(port, RIG, None if broker is not None else operator_login(tmp))
                api.wait_state("ready")
                stopping, disabled = [], []
                for i in range(args.rounds):
                    s, d = one_round(api, bus, gripper, [n.node_id for n in drives], first=i == 0)
                    stopping.append(s)
                    disabled.append(d)
                    if (i + 1) % 10 == 0:
                        print(f"  {i + 1} estops: stopping p50 {np.median(stopping) * 1e3:.1f} ms, "
                              f"disabled p50 {np.median(disabled) * 1e3:.1f} ms", file=sys.stderr, flush=True)
                return {"broker": args.broker, "rounds": args.rounds, "drives": [n.name for n in drives],
                        "stopping": figures(stopping), "disabled": figures(disabled)}
            finally:
                if api is not None:
                    api.close()
                bus.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m handbus.daemon.estop_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=100, help="estops measured")
    p.add_argument("--broker", choices=["embedded", "mosquitto"], default="embedded")
    add_scheduling_argument(p)
    args = p.parse_args(argv)
    args.scheduling = chosen_scheduling(args.scheduling, "estop bench")
    result = run(args)
    print(json.dumps(result))
    for what in ("stopping", "disabled"):
        f = result[what]
        print(f"estop -> every drive {what:9} ({args.broker} broker, {args.rounds} estops): "
              f"p50 {f['p50_ms']:.1f} ms  p99 {f['p99_ms']:.1f} ms  max {f['max_ms']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
