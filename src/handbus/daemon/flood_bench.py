"""The control loop under a network flood: ``python -m handbus.daemon.flood_bench``.

``hand-daemon --sim`` on the emulated reference rig with its embedded broker (or a
Mosquitto started here: ``--broker mosquitto``). The 500 Hz loop's period error is read
from the daemon's own ``telemetry/loop`` stream (``period_error_p99_s``: the 99th
percentile of how late each tick came, over the last second) for ``--window`` s idle, then
for ``--window`` s while

- ``--flood-rate`` (10,000) messages/s of 64 bytes, QoS 0, are published at the broker on
  topics nobody subscribes to (``flood/<n>``), by ``--flood-procs`` processes, and
- ``--command-rate`` (2,000) commands/s are published at the daemon (``info``, each with a
  Response Topic: decoded, checked and executed, and answered; refused ``busy`` when more
  than the daemon's in-flight limit wait).

The load comes from mosquitto_pub (``-l``: a line a message) and its replies are read by
mosquitto_sub (``--clients c``, the default where they are installed): C clients, since on
two cores Python ones (``--clients paho``) take most of a core to publish 10,000 messages a
second, and that core is then not the daemon's.

Printed: the rates achieved, the loop's p99 period error idle and flooded (median and
worst of the per-second figures) and their ratio, the loop rate, overruns and late ticks
counted during the flood, replies received (ok / busy), and whether the rig left ready or
a fault event came: the flood must leave it ready. Other load on the machine counts in
every figure; no figure is asserted. The daemon runs with ``--idle-rate 0``: a ready rig's
loop would otherwise tick every fifth period (daemon/idle_clock.py), and this measures the
500 Hz loop.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import paho.mqtt.client as mqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from handbus.daemon.bench import add_scheduling_argument, chosen_scheduling, daemon_on_broker, operator_login
from handbus.daemon.estop_bench import Requests

RIG = "flood-bench"
TICK_S = 0.005       # publishers send their share in bursts this often


def _client(port: int, name: str, login: tuple[str, str] | None = None) -> mqtt.Client:
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"{name}-{uuid.uuid4().hex[:6]}",
                    protocol=mqtt.MQTTv5)
    if login:
        c.username_pw_set(*login)
    c.max_queued_messages_set(0)
    c.max_inflight_messages_set(1000)
    c.connect("127.0.0.1", port, keepalive=30)
    return c


def _paced(rate: float, seconds: float, send) -> int:
    """Call ``send()`` ``rate`` times a second for ``seconds``, in TICK_S bursts; how many."""
    sent, start = 0, time.monotonic()
    while (now := time.monotonic()) - start < seconds:
        due = int((now - start) * rate)
        while sent < due:
            send(sent)
            sent += 1
        time.sleep(TICK_S)
    return sent


def _paced_batches(rate: float, seconds: float, send_batch) -> int:
    """``_paced`` for a sender that takes a burst at once: ``send_batch(n)`` every TICK_S."""
    sent, start = 0, time.monotonic()
    while (now := time.monotonic()) - start < seconds:
        due = int((now - start) * rate)
        if due > sent:
            send_batch(due - sent)
            sent = due
        time.sleep(TICK_S)
    return sent


def _login_args(login: tuple[str, str] | None) -> list[str]:
    # The bench's own temporary daemon's operator credential; on the command line of a
    # child on this machine only, for as long as the bench runs.
    return ["-u", login[0], "-P", login[1]] if login else []


def _c_lines(argv: list[str], rate: float, seconds: float, line: bytes) -> tuple[int, float]:
    """mosquitto_pub -l fed ``rate`` lines a second: each line one message, published by a
    C client (a paho client needs most of a core for 10,000 messages a second here). The
    lines given and the seconds until the client had sent them all: a broker that reads
    slower than the flood comes makes the client queue, and it leaves only when its queue
    is out (at most 120 s)."""
    start = time.monotonic()
    proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        n = _paced_batches(rate, seconds, lambda k: (proc.stdin.write(line * k), proc.stdin.flush()))
    finally:
        proc.stdin.close()
        try:
            proc.wait(120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return n, time.monotonic() - start


def flood_proc_c(port: int, rate: float, seconds: float, index: int, out) -> None:
    n = _c_lines(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(port), "-q", "0", "-l", "-t", f"flood/{index}",
                  "-i", f"flood{index}-{uuid.uuid4().hex[:6]}"], rate, seconds, b"x" * 64 + b"\n")
    out.put(("flood", *n))


def command_proc_c(port: int, rate: float, seconds: float, out, login: tuple[str, str] | None = None) -> None:
    """The command flood from mosquitto_pub, its replies read by mosquitto_sub: the only
    replies a client may read are reply/<user>/<its client id>, so the requests name the
    reader's topic as their Response Topic."""
    root = f"handbus/v1/{RIG}"
    reader = f"replies-{uuid.uuid4().hex[:6]}"
    reply_topic = f"{root}/reply/{login[0] if login else 'anonymous'}/{reader}"
    with tempfile.TemporaryFile() as replies:
        sub = subprocess.Popen(["mosquitto_sub", "-V", "mqttv5", "-h", "127.0.0.1", "-p", str(port), "-i", reader,
                                *_login_args(login), "-t", reply_topic], stdout=replies, stderr=subprocess.DEVNULL)
        time.sleep(0.5)
        n, taken = _c_lines(["mosquitto_pub", "-V", "mqttv5", "-h", "127.0.0.1", "-p", str(port), "-q", "0", "-l",
                      "-i", f"commands-{uuid.uuid4().hex[:6]}", *_login_args(login), "-t", f"{root}/cmd/info",
                      "-D", "publish", "response-topic", reply_topic, "-D", "publish", "correlation-data", "flood"],
                     rate, seconds, b"{}\n")
        time.sleep(3.0)                     # the replies still on their way
        sub.terminate()
        sub.wait(10)
        replies.seek(0)
        counts = {"ok": 0, "busy": 0, "other": 0}
        for line in replies:
            try:
                body = json.loads(line)
            except ValueError:
                counts["other"] += 1
                continue
            key = "ok" if body.get("ok") else ("busy" if body.get("error", {}).get("code") == "busy" else "other")
            counts[key] += 1
    out.put(("commands", n, counts, taken))


def flood_proc(port: int, rate: float, seconds: float, index: int, out) -> None:
    c = _client(port, f"flood{index}")
    c.loop_start()
    body = b"x" * 64
    start = time.monotonic()
    n = _paced(rate, seconds, lambda i: c.publish(f"flood/{index}/{i % 100}", body, qos=0))
    c.loop_stop()
    c.disconnect()
    out.put(("flood", n, time.monotonic() - start))


def command_proc(port: int, rate: float, seconds: float, out, login: tuple[str, str] | None = None) -> None:
    root = f"handbus/v1/{RIG}"
    counts = {"ok": 0, "busy": 0, "other": 0}
    lock = threading.Lock()

    def on_message(client, userdata, message):
        body = json.loads(message.payload)
        key = "ok" if body.get("ok") else ("busy" if body["error"]["code"] == "busy" else "other")
        with lock:
            counts[key] += 1

    c = _client(port, "commands", login)
    # the only replies the broker's ACL lets a client read: reply/<user>/<client id>
    reply_topic = f"{root}/reply/{login[0] if login else 'anonymous'}/{c._client_id.decode()}"
    c.on_message = on_message
    c.loop_start()
    c.subscribe(reply_topic, qos=0)
    time.sleep(0.3)
    props = Properties(PacketTypes.PUBLISH)
    props.ResponseTopic = reply_topic
    props.CorrelationData = b"flood"
    start = time.monotonic()
    n = _paced(rate, seconds, lambda i: c.publish(f"{root}/cmd/info", b"{}", qos=0, properties=props))
    taken = time.monotonic() - start
    time.sleep(3.0)                     # the replies still on their way
    c.loop_stop()
    c.disconnect()
    out.put(("commands", n, dict(counts), taken))


class Watch:
    """telemetry/loop, status and events/fault of the daemon."""

    def __init__(self, port: int):
        self.loop: list[tuple[float, dict]] = []
        self.states: list[str] = []
        self.faults: list[dict] = []
        root = f"handbus/v1/{RIG}"
        self.c = _client(port, "watch")
        self.c.on_message = self._on_message
        self.c.loop_start()
        self.c.subscribe([(f"{root}/telemetry/loop", 0), (f"{root}/status", 1), (f"{root}/events/fault", 1)])

    def _on_message(self, client, userdata, message):
        body = json.loads(message.payload)
        if message.topic.endswith("/telemetry/loop"):
            self.loop.append((time.monotonic(), body))
        elif message.topic.endswith("/status"):
            self.states.append(body["state"])
        else:
            self.faults.append(body)

    def window(self, start: float, end: float) -> list[dict]:
        return [m for t, m in self.loop if start <= t <= end]

    def close(self) -> None:
        self.c.loop_stop()
        self.c.disconnect()


def summary(messages: list[dict]) -> dict:
    p99 = [m["period_error_p99_s"] * 1e3 for m in messages if m.get("period_error_p99_s") is not None]
    rates = [m["rate_hz"] for m in messages]
    if not p99:
        return {"samples": 0}
    return {"samples": len(p99), "p99_ms_median": round(statistics.median(p99), 3), "p99_ms_worst": round(max(p99), 3),
            "rate_hz_min": min(rates), "overruns": messages[-1]["overruns"] - messages[0]["overruns"],
            "late_ticks": messages[-1]["late_ticks"] - messages[0]["late_ticks"]}


def run(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="flood-bench-") as tmp:
        tmp = Path(tmp)
        with daemon_on_broker(tmp, RIG, args.broker, "--idle-rate", "0",
                              scheduling=args.scheduling) as (port, daemon, broker):
            watch = Watch(port)
            try:
                deadline = time.monotonic() + 120
                while "ready" not in watch.states:
                    if time.monotonic() > deadline or daemon.poll() is not None:
                        raise RuntimeError("hand-daemon did not get ready")
                    time.sleep(0.2)
                time.sleep(2.0)                               # past the start-up's tare
                idle_start = time.monotonic()
                time.sleep(args.window)
                idle_end = time.monotonic()
                out = mp.Queue()
                flooder, commander = (flood_proc_c, command_proc_c) if args.clients == "c" else (flood_proc, command_proc)
                procs = [mp.Process(target=flooder, args=(port, args.flood_rate / args.flood_procs, args.window, i, out))
                         for i in range(args.flood_procs)]
                # The flood is anonymous (read-only on the embedded broker: it may connect, and its
                # publishes cost the broker parsing before the ACL drops them); the commands come
                # from the operator, as a real one's would.
                login = None if broker is not None else operator_login(tmp)
                procs.append(mp.Process(target=commander, args=(port, args.command_rate, args.window, out, login)))
                faults_before, states_before = len(watch.faults), len(watch.states)
                flood_start = time.monotonic()
                for p in procs:
                    p.start()
                results = [out.get(timeout=args.window + 180) for _ in procs]
                flood_end = flood_start + args.window
                for p in procs:
                    p.join(10)
                flooded = sum(r[1] for r in results if r[0] == "flood")
                # what the broker took in: the messages over the time the clients needed to send them
                delivered = sum(r[1] / max(args.window, r[2]) for r in results if r[0] == "flood")
                commands = next(r for r in results if r[0] == "commands")
                idle, busy = summary(watch.window(idle_start, idle_end)), summary(watch.window(flood_start + 1, flood_end))
                ratio = (busy["p99_ms_median"] / idle["p99_ms_median"]
                         if idle.get("p99_ms_median") and busy.get("p99_ms_median") else None)
                log_lines = (tmp / "daemon.log").read_text(errors="replace").splitlines()
                notable = [line for line in log_lines if " ERROR " in line or " CRITICAL " in line or "-> fault" in line]
                time.sleep(2.0)
                api = Requests(port, RIG, login)
                try:
                    # the flood's commands may still be queued at the daemon: "busy" until they drain
                    reply = {"ok": False, "error": {"code": "none", "message": "no reply"}}
                    for _ in range(30):
                        try:
                            reply = api.request("info")
                        except RuntimeError as exc:      # the broker still drains the flood
                            reply = {"ok": False, "error": {"code": "no_reply", "message": str(exc)}}
                            break
                        if reply["ok"] or reply["error"]["code"] != "busy":
                            break
                        time.sleep(1.0)
                    link = reply["result"]["mqtt"] if reply["ok"] else {"error": reply["error"]}
                finally:
                    api.close()
                if args.verbose:
                    print("loop telemetry at (s from the flood's start):",
                          [round(t - flood_start, 1) for t, _ in watch.loop], file=sys.stderr)
                return {"broker": args.broker, "scheduling": args.scheduling.name, "clients": args.clients, "window_s": args.window, "daemon_log_errors": notable[:10],
                        "flood_msgs_per_s": round(flooded / args.window), "commands_per_s": round(commands[1] / args.window),
                        "flood_delivered_per_s": round(delivered),
                        "commands_delivered_per_s": round(commands[1] / max(args.window, commands[3])),
                        "replies": commands[2], "daemon_link": link, "idle": idle, "flooded": busy,
                        "p99_ratio_flooded_to_idle": None if ratio is None else round(ratio, 2),
                        "states_during": sorted(set(watch.states[states_before:])) or ["ready"],
                        "fault_events": len(watch.faults) - faults_before,
                        "faults": [f"{f.get('device')}: {f.get('reason')}" for f in watch.faults[faults_before:]][:5], "daemon_alive": daemon.poll() is None}
            finally:
                watch.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m handbus.daemon.flood_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--broker", choices=["embedded", "mosquitto"], default="embedded")
    p.add_argument("--window", type=float, default=10.0, help="s idle, then s flooded")
    p.add_argument("--flood-rate", type=float, default=10_000.0, help="messages/s at the broker")
    p.add_argument("--flood-procs", type=int, default=2, help="publishing processes sharing the flood")
    p.add_argument("--command-rate", type=float, default=2_000.0, help="commands/s at the daemon")
    p.add_argument("--clients", choices=["c", "paho"], default=None,
                   help="who publishes the load: c (mosquitto_pub/mosquitto_sub, cheap enough to leave the "
                        "machine to the daemon) or paho (Python clients: most of a core at 10,000 msg/s) "
                        "(default: c where mosquitto_pub is installed)")
    add_scheduling_argument(p)
    p.add_argument("-v", "--verbose", action="store_true", help="also the arrival times of the loop telemetry")
    args = p.parse_args(argv)
    if args.clients is None:
        args.clients = "c" if shutil.which("mosquitto_pub") and shutil.which("mosquitto_sub") else "paho"
    elif args.clients == "c" and not (shutil.which("mosquitto_pub") and shutil.which("mosquitto_sub")):
        p.error("--clients c needs mosquitto_pub and mosquitto_sub (apt-get install mosquitto-clients)")
    args.scheduling = chosen_scheduling(args.scheduling, "flood bench")
    r = run(args)
    print(json.dumps(r))
    print(f"{args.broker} broker, daemon scheduled {args.scheduling.name}, {args.clients} clients: flood offered "
          f"{r['flood_msgs_per_s']} msg/s + {r['commands_per_s']} commands/s, taken in by the broker "
          f"{r['flood_delivered_per_s']} + {r['commands_delivered_per_s']} "
          f"(replies {r['replies']})")
    for label in ("idle", "flooded"):
        s = r[label]
        if s.get("samples"):
            print(f"  {label:8} loop p99 period error: median {s['p99_ms_median']:.3f} ms, worst {s['p99_ms_worst']:.3f} ms"
                  f" (rate >= {s['rate_hz_min']} Hz, overruns {s['overruns']}, late ticks {s['late_ticks']})")
    for line in r["daemon_log_errors"]:
        print(f"  daemon log: {line}")
    print(f"  flooded/idle p99: {r['p99_ratio_flooded_to_idle']}x; states during the flood: "
          f"{', '.join(r['states_during'])}; fault events: {r['fault_events']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
