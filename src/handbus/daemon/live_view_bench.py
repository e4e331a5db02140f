"""What the Foxglove live view costs the control loop: ``python -m handbus.daemon.live_view_bench``.

Starts ``hand-daemon --sim`` (embedded broker) twice, without and with ``--foxglove``; with
it, a WebSocket viewer subscribes to every channel the daemon advertises (as the Foxglove
app does with a layout open). Over ``--window`` s of each run, from the daemon's own 1 Hz
``telemetry/loop`` messages: the loop's period error (the p99 of how late ticks came, per
second: median and worst second), its overruns and late ticks; from /proc: the daemon's
CPU; and what the viewer received per second. Figures only, no verdict: the machine's other
load counts in every one of them, so compare runs made one after the other. The live
view's own cost, less dependent on that load: its publisher thread's CPU time per second
(from the daemon's log line at exit).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from handbus.daemon.bench import Client, free_port, proc_figures, spawn_daemon, stop, wait_port, wait_ready

RIG = "lvbench"


class LoopClient(Client):
    """The bench's MQTT client, keeping the loop telemetry messages."""

    def __init__(self, port: int, rig: str):
        super().__init__(port, rig)
        self.loop: list[dict] = []

    async def _read(self, client) -> None:
        async for message in client.messages:
            if str(message.topic) == self.reply_topic:
                fut = self.pending.pop(message.properties.CorrelationData, None)
                if fut is not None:
                    fut.set_result(json.loads(message.payload))
            elif str(message.topic).endswith("/telemetry/loop"):
                self.loop.append(json.loads(message.payload))


async def viewer(port: int, counts: dict, stop_event: asyncio.Event) -> None:
    """Subscribe to every advertised channel and count the messages received."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        subscribed: set[int] = set()
        next_id = 1

        async def read():
            nonlocal next_id
            async for raw in ws:
                if isinstance(raw, bytes):
                    if raw[0] == 0x01:
                        counts["messages"] += 1
                        counts["bytes"] += len(raw)
                    continue
                msg = json.loads(raw)
                if msg["op"] == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        if ch["id"] not in subscribed:
                            subscribed.add(ch["id"])
                            subs.append({"id": next_id, "channelId": ch["id"]})
                            next_id += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    counts["channels"] = len(subscribed)

        task = asyncio.create_task(read())
        await stop_event.wait()
        task.cancel()


async def one_run(label: str, tmp: Path, args) -> dict:
    mqtt_port = free_port()
    extra = ["--broker-port", str(mqtt_port)]
    ws_port = None
    if label == "foxglove":
        ws_port = free_port()
        extra += ["--foxglove", str(ws_port), "--foxglove-rate", str(args.rate)]
    daemon = spawn_daemon(RIG, *extra, log=tmp / f"{label}.log")
    counts = {"messages": 0, "bytes": 0, "channels": 0}
    stop_viewer = asyncio.Event()
    try:
        wait_port(mqtt_port)
        await wait_ready(mqtt_port, RIG, daemon)
        client = LoopClient(mqtt_port, RIG)
        view = asyncio.create_task(viewer(ws_port, counts, stop_viewer)) if ws_port else None

        async def body(mqtt):
            await mqtt.subscribe(f"handbus/v1/{RIG}/telemetry/loop")
            await client.request(mqtt, "arm")
            await client.request(mqtt, "enable", {"device": "gripper"})
            await asyncio.sleep(2.0)                    # settle; the viewer subscribes
            client.loop.clear()
            n0 = counts["messages"]
            cpu0, _ = proc_figures(daemon.pid)
            t0 = time.perf_counter()
            await asyncio.sleep(args.window)
            elapsed = time.perf_counter() - t0
            cpu1, _ = proc_figures(daemon.pid)
            return elapsed, 100.0 * (cpu1 - cpu0) / elapsed, counts["messages"] - n0

        elapsed, cpu, received = await client.run(body)
        stop_viewer.set()
        if view is not None:
            await asyncio.wait_for(view, 10)
    finally:
        stop_viewer.set()
        stop(daemon)
    import re
    found = re.search(r"\(([0-9.]+) ms/s\)", (tmp / f"{label}.log").read_text(errors="replace"))
    loop = client.loop
    p99 = np.asarray([m["period_error_p99_s"] for m in loop if m.get("period_error_p99_s") is not None]) * 1e6
    return {"run": label, "seconds": len(loop),
            "period_error_p99_us_median": round(float(np.median(p99)), 1) if p99.size else None,
            "period_error_p99_us_worst": round(float(p99.max()), 1) if p99.size else None,
            "overruns": loop[-1]["overruns"] - loop[0]["overruns"] if loop else None,
            "late_ticks": loop[-1]["late_ticks"] - loop[0]["late_ticks"] if loop else None,
            "rate_hz": round(float(np.median([m["rate_hz"] for m in loop])), 1) if loop else None,
            "daemon_cpu_percent": round(cpu, 1), "viewer_channels": counts["channels"],
            "viewer_msgs_per_s": round(received / elapsed, 1),
            "publisher_cpu_ms_per_s": float(found.group(1)) if found else None}


async def run(args) -> list[dict]:
    results = []
    with tempfile.TemporaryDirectory(prefix="live-view-bench-") as tmp:
        for _ in range(args.repeat):
            for label in ("off", "foxglove"):
                results.append(await one_run(label, Path(tmp), args))
                print(json.dumps(results[-1]), flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m handbus.daemon.live_view_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--window", type=float, default=15.0, help="s measured per run (default 15)")
    p.add_argument("--rate", type=float, default=20.0, help="--foxglove-rate of the live run (default 20 Hz)")
    p.add_argument("--repeat", type=int, default=1, help="off/foxglove pairs (default 1)")
    args = p.parse_args(argv)
    # (the same start as daemon/bench.py's main: parse, run, then a table of its own columns)
    results = asyncio.run(run(args))
    print()
    print(f"{'run':9} {'p99 err median':>15} {'p99 err worst':>14} {'overruns':>9} {'late':>6} {'loop Hz':>8} "
          f"{'CPU %':>6} {'channels':>9} {'viewer msg/s':>13} {'publisher ms/s':>15}")
    for r in results:
        print(f"{r['run']:9} {r['period_error_p99_us_median']:13.1f}us {r['period_error_p99_us_worst']:12.1f}us "
              f"{r['overruns']:9d} {r['late_ticks']:6d} {r['rate_hz']:8.1f} {r['daemon_cpu_percent']:6.1f} "
              f"{r['viewer_channels']:9d} {r['viewer_msgs_per_s']:13.1f} "
              f"{'-' if r['publisher_cpu_ms_per_s'] is None else format(r['publisher_cpu_ms_per_s'], '.2f'):>15}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
