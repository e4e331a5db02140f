"""hand-bench: the benchmark figures of the device layer, measured in one run.

    hand-bench                   # all of them
    hand-bench --quick           # fewer samples

1. frames/s decoded and dispatched per core: FramePump + precompiled codecs against a naive
   python-can Notifier + cantools decode (handbus.bench.pump_throughput);
2. SDO round trip over udp_multicast to hand-sim in another process, p50/p99;
3. PDO cycle latency over udp_multicast: SYNC sent -> every drive's TPDO2 back, p50/p99;
4. lock-step real-time factor of the reference rig: simulated seconds per wall second with
   all six nodes streaming (F/T in sync mode, tactile at 38.8 Hz of simulated time).
Figures are printed as a table (figure, value, unit, goal), like `handctl bench`; --json
prints the full JSON instead, --json FILE also writes it to FILE. Tests never assert on the
figures, only on the table's shape.

The goals say what each figure must beat for the rig to work, and why: the pump must keep
up with a saturated bus (1 Mbit/s / 135 bits, the longest standard 8-byte frame with its
worst-case stuffing: 7407 frames/s), a SYNC's answers must be back within one control
period, and lock-step must run at least as fast as real time. The SDO round trip has no
goal (configuration only, never in the loop).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from handbus.bench.pump_throughput import measure_pump_throughput
from handbus.rig_file import load_rig
from handbus.devices.rig import Rig
from handbus.bus.config import free_udp_port


def _percentiles(xs: list[float]) -> dict:
    xs = sorted(xs)
    pick = lambda q: xs[min(len(xs) - 1, int(q * len(xs)))]
    return {"n": len(xs), "p50_us": round(pick(0.50) * 1e6, 1), "p99_us": round(pick(0.99) * 1e6, 1),
            "max_us": round(xs[-1] * 1e6, 1), "mean_us": round(statistics.fmean(xs) * 1e6, 1)}


def _spawn(rig_path: str, port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", rig_path, "--interface", "udp_multicast",
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    raise RuntimeError(proc.stderr.read())


async def measure_over_udp(rig_path: str, n_sdo: int, n_cycles: int) -> dict:
    """SDO round trips, then lock-step cycles with every stream on, against hand-sim in
    another process over udp_multicast: the SDO and PDO-cycle percentiles and the RTF."""
    port = free_udp_port()
    proc = _spawn(rig_path, port)
    try:
        spec = load_rig(rig_path).with_bus(interface="udp_multicast", options={"port": port})
        rig = await Rig.open(spec)
        try:
            await rig.bring_up(presence_timeout_s=10)
            # the SDO round trip to the rig's first servo amp (the gripper; on the hand, thumb_abd)
            gripper = rig.servo(spec.nodes_of("servo_amp")[0].name)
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
    p.add_argument("--json", nargs="?", const="-", metavar="FILE",
                   help="print the figures as JSON instead of the table; with FILE, write them there too")
    args = p.parse_args(argv)
    n = 10_000 if args.quick else 50_000
    print("1/2 frame pump throughput ...", file=sys.stderr, flush=True)
    results = {"pump_throughput": measure_pump_throughput(n_frames=n, repeats=1 if args.quick else 3)}
    print("2/2 SDO, PDO cycle and lock-step RTF over udp_multicast (hand-sim in its own process) ...", file=sys.stderr, flush=True)
    results.update(asyncio.run(measure_over_udp(args.rig, 200 if args.quick else 1000, 500 if args.quick else 3000)))
    text = json.dumps(results, indent=2, default=str)
    if args.json is None:
        print(render_table(figures(results)))
    else:
        print(text)
        if args.json != "-":
            Path(args.json).write_text(text + "\n")
    return 0


#: The longest standard frame (8 data bytes, worst-case bit stuffing) is 135 bits on the wire.
WORST_FRAME_BITS = 135


def figures(results: dict, bitrate: int = 1_000_000) -> list[tuple[str, str, str, str]]:
    """(figure, value, unit, goal) rows of hand-bench's results; goal "-" where none applies."""
    pump = results["pump_throughput"]
    full_bus = bitrate / WORST_FRAME_BITS
    period_us = results["control_period_s"] * 1e6
    sdo, pdo = results["sdo_round_trip"], results["pdo_cycle_latency"]
    return [
        ("frames decoded + dispatched per core (pump)", f"{pump['dispatch_frames_per_s']:,}", "frames/s",
         f">= {full_bus:,.0f} (a full {bitrate / 1e6:g} Mbit/s bus)"),
        ("  naive python-can Notifier + cantools", f"{pump['notifier_cantools_virtual_frames_per_s']:,}",
         "frames/s", "-"),
        ("  speed-up of the pump over it (virtual bus)", f"{pump['virtual_speedup']:g}", "x", "-"),
        ("SDO round trip p50 / p99 (udp_multicast)", f"{sdo['p50_us']:g} / {sdo['p99_us']:g}", "us",
         "- (configuration only)"),
        ("PDO cycle SYNC -> every TPDO2 p50 / p99", f"{pdo['p50_us']:g} / {pdo['p99_us']:g}", "us",
         f"p99 < {period_us:g} (one control period)"),
        ("lock-step real-time factor", f"{results['lock_step_real_time_factor']:g}", "sim s / wall s", ">= 1"),
        ("lock-step cycles per second", f"{results['lock_step_cycles_per_s']:g}", "cycles/s",
         f">= {1 / results['control_period_s']:g}"),
    ]


def render_table(rows: list[tuple[str, str, str, str]]) -> str:
    head = ("figure", "value", "unit", "goal")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(3)]
    line = lambda r: f"{r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}"
    return "\n".join([line(head), *map(line, rows)])


if __name__ == "__main__":
    sys.exit(main())
