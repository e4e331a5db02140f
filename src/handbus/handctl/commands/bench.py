"""handctl bench: measured figures of the control loop and of the experiments.

    handctl bench loop                       # 250, 500, 1000 Hz free-running over udp_multicast
    handctl bench loop --rates 500 --seconds 10
    handctl bench experiments                # every experiment in lock-step: wall vs simulated time
    handctl bench experiments --only force-step fuzzy-slip
    handctl bench goals                      # every performance figure beside its goal (issue 15's table)
    handctl bench goals --quick --parts daemon loop

`loop`: for each rate, hand-sim runs the reference rig free-running in its own process on a
private udp_multicast port, and the host closes on the object and holds it with the first
paper's controller (eq. 12 + Fig. 7) in a ControlLoop paced by PacedTicker, SYNC period =
loop period. Printed per rate: the achieved loop rate, the p50/p99/max of the period error
|interval - T|, late ticks and overruns, the grasp force against eq. 12. A rate the reference
rig's 1 Mbit/s bus cannot carry (1 kHz: see docs/design-decisions.md) is still measured over
udp_multicast, and flagged "over budget".

`goals`: every figure of docs/performance.md's table in one run, each beside its goal with
a verdict (handbus.handctl.bench.goals says where each comes from); --test-suite adds the
host test suite's wall time.

`experiments`: runs each experiment once (lock-step, its default parameters) and prints its
wall time against its simulated duration. Figures depend on the machine's load; --json FILE
keeps them.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import itertools
import sys
import tempfile
from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput
from handbus.controllers.runtime.timer_ticker import PACING_MODES
from handbus.handctl.bench.goals import PARTS as GOAL_PARTS

NAME = "bench"
HELP = "measure the loop rate/period error (free-running) and the experiments' wall time"
ORDER = 90


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    loop = sub.add_parser("loop", help="loop rate and period error, free-running over udp_multicast")
    loop.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0, 1000.0], metavar="HZ")
    loop.add_argument("--seconds", type=float, default=5.0, help="hold time measured per rate (wall s)")
    loop.add_argument("--pacing", choices=PACING_MODES, nargs="+", default=["timerfd"],
                      help="how the loop is clocked: the kernel's timerfd, the sleep-and-spin, or both "
                           "(one row each) (default: timerfd)")
    loop.add_argument("--json", type=Path, help="also write the figures here")
    goals = sub.add_parser("goals", help="every performance figure beside its goal, in one run")
    goals.add_argument("--parts", nargs="+", choices=GOAL_PARTS, default=list(GOAL_PARTS),
                       help="which figures (default: all)")
    goals.add_argument("--experiments", nargs="+", metavar="NAME", help="experiments timed (default: all)")
    goals.add_argument("--quick", action="store_true", help="fewer samples, one experiment (a smoke run)")
    goals.add_argument("--test-suite", action="store_true", help="also time the host test suite (minutes)")
    goals.add_argument("--json", type=Path, help="also write the figures here")
    exp = sub.add_parser("experiments", help="wall time of each experiment against its simulated time")
    exp.add_argument("--only", nargs="+", metavar="NAME", help="just these experiments")
    exp.add_argument("--json", type=Path, help="also write the figures here")


def run(args) -> int:
    if args.what == "loop":
        return _loop(args)
    if args.what == "goals":
        return _goals(args)
    return _experiments(args)


def _goals(args) -> int:
    from handbus.experiments import get_experiment
    from handbus.handctl.bench.goals import collect, render

    try:
        for name in args.experiments or ():
            get_experiment(name)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    rows = collect(args)
    print(render(rows))
    if args.json:
        args.json.write_text(json.dumps([r.as_dict() for r in rows], indent=1) + "\n")
    return EXIT_PASSED


def _loop(args) -> int:
    from handbus.bus.config import free_udp_port
    from handbus.handctl.bench.free_running import REFERENCE_RIG, hand_sim_process, run_free_running_grasp

    if not args.rates or any(not (1.0 <= r <= 5000.0) for r in args.rates):
        raise BadInput(f"--rates: each rate must be 1..5000 Hz, got {args.rates}")
    if not 0.5 <= args.seconds <= 600:
        raise BadInput(f"--seconds must be 0.5..600, got {args.seconds:g}")
    rows = []
    print(f"{'pacing':>8} {'rate Hz':>8} {'achieved':>9} {'err p50 us':>11} {'err p99 us':>11} {'err max us':>11} "
          f"{'late':>6} {'overruns':>9} {'grasp N':>8} {'eq.12 N':>8}  bus")
    for pacing, rate in itertools.product(args.pacing, args.rates):
        port = free_udp_port()
        with hand_sim_process(REFERENCE_RIG, port, 1.0 / rate):
            result = asyncio.run(run_free_running_grasp(rate, args.seconds, port=port, allow_over_budget=True,
                                                        pacing=pacing))
        p, lp = result.pacing, result.loop
        bus = "OVER BUDGET on 1 Mbit/s (udp carries it)" if result.over_budget else "fits"
        print(f"{pacing:>8} {rate:>8g} {p['achieved_hz']:>9} {p['period_error_p50_us']:>11} {p['period_error_p99_us']:>11} "
              f"{p['period_error_max_us']:>11} {lp['ticker'].get('late_ticks', 0):>6} {lp['overruns']:>9} "
              f"{result.grasp_force_n:>8} {result.reference_n:>8}  {bus}", flush=True)
        rows.append({"pacing_mode": pacing, **result.as_dict()})
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=str) + "\n")
    return EXIT_PASSED if all(r["touched"] for r in rows) else EXIT_FAILED


def _experiments(args) -> int:
    from handbus.experiments import EXPERIMENTS, get_experiment
    from handbus.experiments.runner import run_experiment

    try:
        chosen = [get_experiment(n) for n in args.only] if args.only else list(EXPERIMENTS.values())
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    rows = []
    print(f"{'experiment':<26} {'wall s':>8} {'simulated s':>12} {'wall/sim':>9}  checks")
    with tempfile.TemporaryDirectory(prefix="handctl-bench-") as tmp:
        for exp in chosen:
            outcome = run_experiment(exp, {}, Path(tmp) / exp.name)
            r = outcome.result
            ratio = outcome.wall_s / r.simulated_s if r.simulated_s else float("nan")
            passed = sum(c.passed for c in r.checks)
            print(f"{exp.name:<26} {outcome.wall_s:>8.1f} {r.simulated_s:>12.2f} {ratio:>9.2f}  "
                  f"{passed}/{len(r.checks)}", flush=True)
            rows.append({"experiment": exp.name, "wall_s": round(outcome.wall_s, 2),
                         "simulated_s": round(r.simulated_s, 3), "passed": r.passed})
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return EXIT_PASSED if all(r["passed"] for r in rows) else EXIT_FAILED


