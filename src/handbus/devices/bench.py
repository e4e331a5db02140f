"""hand-bench: the benchmark figures of the device layer, measured in one run.

    hand-bench                   # all of them
    hand-bench --quick           # fewer samples

1. frames/s decoded and dispatched per core: FramePump + precompiled codecs against a naive
   python-can Notifier + cantools decode (handbus.bench.pump_throughput);
2. SDO round trip over udp_multicast to hand-sim in another process, p50/p99;
3. PDO cycle latency over udp_multicast: SYNC sent -> every drive's TPDO2 back, p50/p99;
4. lock-step real-time factor of the reference rig: simulated seconds per wall second with
   all six nodes streaming (F/T in sync mode, tactile at 38.8 Hz of simulated time).
Figures are printed (and written as JSON with --json); tests never assert on them.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from handbus.bench.pump_throughput import measure_pump_throughput
from handbus.rig_file import load_rig
from handbus.devices.rig import Rig


def _percentiles(xs: list[float]) -> dict:
    xs = sorted(xs)
    pick = lambda q: xs[min(len(xs) - 1, int(q * len(xs)))]
    return {"n": len(xs), "p50_us": round(pick(0.50) * 1e6, 1), "p99_us": round(pick(0.99) * 1e6, 1),
            "max_us": round(xs[-1] * 1e6, 1), "mean_us": round(statistics.fmean(xs) * 1e6, 1)}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def _spawn(rig_path: str, port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", rig_path, "--interface", "udp_multicast",
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    raise RuntimeError(proc.stderr.read())


async def _over_udp(rig_path: str, n_sdo: int, n_cycles: int) -> dict:
    port = _free_port()
    proc = _spawn(rig_path, port)
    try:
        spec = load_rig(rig_path).with_bus(interface="udp_multicast", options={"port": port})
        rig = await Rig.open(spec)
        try:
            await rig.bring_up(presence_timeout_s=10)
            gripper = rig.servo()
            sdo = []
            for _ in range(n_sdo):
                t = time.perf_counter()
                await gripper.sdo.read(0x6041)
                sdo.append(time.perf_counter() - t)
            # lock-step cycles with all streams on: the PDO cycle latency and the RTF
            for _ in range(50):
                await rig.step()
            cycles = []
            start = time.perf_counter()
            for _ in range(n_cycles):
                t = time.perf_counter()
                await rig.step()
                cycles.append(time.perf_counter() - t)
            wall = time.perf_counter() - start
            frames = rig.pump.counters.snapshot()
        finally:
            await rig.close()
    finally:
        proc.terminate()
        proc.wait(10)
    return {"sdo_round_trip": _percentiles(sdo), "pdo_cycle_latency": _percentiles(cycles),
            "lock_step_real_time_factor": round(n_cycles * spec.clock.period_s / wall, 3),
            "lock_step_cycles_per_s": round(n_cycles / wall, 1), "control_period_s": spec.clock.period_s,
            "bus_frames_in": frames.get("frames_in", frames.get("totals", {}))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hand-bench", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--rig", default="reference", help="a packaged rig's name or a rig TOML file (default: reference)")
    p.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    p.add_argument("--json", type=Path, help="also write the figures to this file")
    args = p.parse_args(argv)
    n = 10_000 if args.quick else 50_000
    print("1/2 frame pump throughput ...", file=sys.stderr, flush=True)
    results = {"pump_throughput": measure_pump_throughput(n_frames=n, repeats=1 if args.quick else 3)}
    print("2/2 SDO, PDO cycle and lock-step RTF over udp_multicast (hand-sim in its own process) ...", file=sys.stderr, flush=True)
    results.update(asyncio.run(_over_udp(args.rig, 200 if args.quick else 1000, 500 if args.quick else 3000)))
    print(json.dumps(results, indent=2, default=str))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
