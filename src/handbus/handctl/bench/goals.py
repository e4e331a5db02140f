"""`handctl bench goals`: every performance figure of the stack beside its goal, in one run.

The figures and goals are issue 15's table (docs/performance.md keeps the measured ones).
Each comes from the benchmark that owns it, run here one after the other:

- the daemon's CPU and RSS (`handbus.daemon.bench`: hand-daemon --sim behind Mosquitto and
  behind its embedded broker, default telemetry);
- the 1 kHz free-running loop over udp_multicast (`free_running.run_free_running_grasp`,
  the first paper's grasp against hand-sim in another process): period error p99 and late
  ticks per 10,000;
- the PDO cycle latency and the cross-process lock-step real-time factor (hand-bench's
  `measure_over_udp`), the in-process lock-step real-time factor (the experiments' runner,
  virtual bus, every stream on);
- the frame pump against a python-can Notifier + cantools (`pump_throughput`, as a ratio:
  the machine's speed cancels out);
- each experiment's wall time against its simulated time;
- the host test suite's wall time, only with ``--test-suite`` (it takes minutes; .ci/run
  prints it as a stage time anyway).

Wall-clock figures depend on the machine's load: run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import asyncio
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from handbus.progress import Progress


@dataclass
class Row:
    figure: str
    value: str
    goal: str
    met: bool | None        # None: no verdict (not measured, or no goal)

    def as_dict(self) -> dict:
        return dict(vars(self))


def _verdict(met: bool | None) -> str:
    return {True: "met", False: "NOT MET", None: "-"}[met]


def render(rows: list[Row]) -> str:
    head = Row("figure", "value", "goal", None)
    w0 = max(len(r.figure) for r in [head, *rows])
    w1 = max(len(r.value) for r in [head, *rows])
    w2 = max(len(r.goal) for r in [head, *rows])
    lines = [f"{head.figure:<{w0}}  {head.value:>{w1}}  {head.goal:<{w2}}  verdict"]
    lines += [f"{r.figure:<{w0}}  {r.value:>{w1}}  {r.goal:<{w2}}  {_verdict(r.met)}" for r in rows]
    return "\n".join(lines)


# -- the parts ----------------------------------------------------------------------------------
def daemon_rows(window_s: float) -> list[Row]:
    from handbus.daemon import bench as daemon_bench

    args = argparse.Namespace(requests=50, window=window_s, brokers=["mosquitto", "embedded"], pacing=["timerfd"],
                              rate_sets=("default", "full"))
    results = asyncio.run(daemon_bench.run(args))
    by = {(r["rates"], r["broker"]): r for r in results}

    def figures(rates: str, key: str) -> list[float]:
        return [by[(rates, b)][key] for b in ("mosquitto", "embedded")]

    cpu, full, rss = figures("default", "daemon_cpu_percent"), figures("full", "daemon_cpu_percent"), \
        figures("default", "daemon_rss_mb")
    return [Row("daemon CPU, reference rig --sim, default telemetry, ready (Mosquitto / embedded)",
                f"{cpu[0]:.1f} / {cpu[1]:.1f} % of a core", "<= 10 %", max(cpu) <= 10.0),
            Row("  same, the loop at every period (--idle-rate 0: what an armed rig costs)",
                f"{full[0]:.1f} / {full[1]:.1f} % of a core", "<= 10 %", max(full) <= 10.0),
            Row("daemon RSS (Mosquitto / embedded)", f"{rss[0]:.0f} / {rss[1]:.0f} MB", "<= 150 MB", max(rss) <= 150.0)]


def loop_rows(seconds: float) -> list[Row]:
    from handbus.bus.config import free_udp_port
    from handbus.handctl.bench.free_running import REFERENCE_RIG, hand_sim_process, run_free_running_grasp

    rate = 1000.0
    port = free_udp_port()
    with hand_sim_process(REFERENCE_RIG, port, 1.0 / rate):
        result = asyncio.run(run_free_running_grasp(rate, seconds, port=port, allow_over_budget=True))
    p99 = result.pacing["period_error_p99_us"]
    ticker = result.loop.get("ticker", {})
    ticks, late = ticker.get("ticks", 0), ticker.get("late_ticks", 0)
    per_10k = 1e4 * late / ticks if ticks else float("nan")
    return [Row("1 kHz free-running loop over udp_multicast: period error p99", f"{p99:g} us", "<= 150 us",
                p99 <= 150.0),
            Row("  same: late ticks", f"{late} in {ticks:,} ({per_10k:.1f} per 10,000)", "<= 1 in 10,000",
                per_10k <= 1.0 if ticks else None),
            Row("  same: holds the object (eq. 12 grasp force)",
                f"{result.grasp_force_n:g} N for {result.reference_n:g} N", "touched and held", result.touched)]


def cross_process_rows(cycles: int) -> list[Row]:
    from handbus.devices.bench import measure_over_udp
    from handbus.rig_catalog import packaged_rig

    r = asyncio.run(measure_over_udp(str(packaged_rig("reference")), 100, cycles))
    pdo = r["pdo_cycle_latency"]
    rtf = r["lock_step_real_time_factor"]
    return [Row("PDO cycle latency (SYNC sent -> every drive's TPDO2 back) p50 / p99",
                f"{pdo['p50_us']:g} / {pdo['p99_us']:g} us", "p99 <= 1000 us", pdo["p99_us"] <= 1000.0),
            Row("lock-step real-time factor, 2 ms, across processes", f"{rtf:g}", ">= 4", rtf >= 4.0)]


async def _in_process_rtf(cycles: int) -> float:
    from handbus.experiments.runner import open_rig

    emu = await open_rig()
    try:
        await emu.prepare()
        for _ in range(50):
            await emu.step()
        start = time.perf_counter()
        for _ in range(cycles):
            await emu.step()
        return cycles * emu.spec.clock.period_s / (time.perf_counter() - start)
    finally:
        await emu.close()


def in_process_rows(cycles: int) -> list[Row]:
    rtf = asyncio.run(_in_process_rtf(cycles))
    return [Row("lock-step real-time factor, 2 ms, one process (in-process link)", f"{rtf:.2f}", ">= 10", rtf >= 10.0)]


def pump_rows(frames: int) -> list[Row]:
    from handbus.bench.pump_throughput import measure_pump_throughput

    pump = measure_pump_throughput(n_frames=frames, repeats=3)
    x = pump["virtual_speedup"]
    return [Row("frames/s end to end, pump vs python-can Notifier + cantools (virtual bus)", f"{x:g} x", ">= 5 x",
                x >= 5.0)]


def experiment_rows(only: list[str] | None) -> list[Row]:
    from handbus.experiments import EXPERIMENTS, get_experiment
    from handbus.experiments.runner import run_experiment

    chosen = [get_experiment(n) for n in only] if only else list(EXPERIMENTS.values())
    rows = []
    with tempfile.TemporaryDirectory(prefix="handctl-bench-goals-") as tmp:
        for exp in Progress.over(chosen, "experiments"):
            outcome = run_experiment(exp, {}, Path(tmp) / exp.name)
            r = outcome.result
            ratio = outcome.wall_s / r.simulated_s if r.simulated_s else float("nan")
            passed = sum(c.passed for c in r.checks)
            rows.append(Row(f"experiment {exp.name}: wall / simulated time",
                            f"{ratio:.2f} ({outcome.wall_s:.0f} s for {r.simulated_s:.1f} s; checks {passed}/{len(r.checks)})",
                            "<= 0.2", ratio <= 0.2))
    return rows


def suite_rows(run: bool) -> list[Row]:
    if not run:
        return [Row("host test suite", "not run (--test-suite)", "<= 240 s", None)]
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "not socketcan", "-p", "no:cacheprovider"],
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else f"exit {proc.returncode}"
    return [Row("host test suite", f"{wall:.0f} s ({tail})", "<= 240 s", wall <= 240.0 and proc.returncode == 0)]


PARTS = ("daemon", "loop", "pdo", "in-process", "pump", "experiments")


def collect(args) -> list[Row]:
    quick = args.quick
    steps = {
        "daemon": lambda: daemon_rows(5.0 if quick else 15.0),
        "loop": lambda: loop_rows(2.0 if quick else 10.0),
        "pdo": lambda: cross_process_rows(500 if quick else 3000),
        "in-process": lambda: in_process_rows(300 if quick else 2000),
        "pump": lambda: pump_rows(10_000 if quick else 50_000),
        "experiments": lambda: experiment_rows(args.experiments or (["force-step"] if quick else None)),
    }
    rows: list[Row] = []
    for part in args.parts:
        print(f"== {part}", file=sys.stderr, flush=True)
        rows += steps[part]()
    rows += suite_rows(args.test_suite)
    return rows
