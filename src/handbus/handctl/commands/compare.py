"""handctl compare: every paper's grasp controller on the same seeded objects, one table.

    handctl compare                                  # 8 objects, seed 1, all controllers
    handctl compare --objects 20 --seed 7 --out out/cmp20
    handctl compare --controllers eq12-pi,flc        # some of them (--list names them)

Each object (mass, friction, table acceleration, a force pulse or an added weight during the
hold) is drawn from the seed; every controller runs on each on a fresh emulated reference
rig in lock-step, on the same timeline (handbus/experiments/grasp_scenario.py says what
each metric means and how the emulator's world measures it). Prints a line per object and a
summary per controller (drops, peak and holding grasp force over the minimum m g / (2 mu),
slip distance, reaction time from slip onset to force increase), writes compare.json and
compare.png to --out (default out/compare). Exit status 0 when every run finished, 1 when a
run could not (its row says why), 2 for bad input (found before anything moves).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput

NAME = "compare"
HELP = "run every paper's grasp controller on the same seeded objects and tabulate"
ORDER = 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    from handbus.experiments.compare import DEFAULT_OBJECTS, DEFAULT_SEED, MAX_OBJECTS

    p.add_argument("--objects", type=int, default=DEFAULT_OBJECTS, metavar="N",
                   help=f"how many random objects (1..{MAX_OBJECTS}, default {DEFAULT_OBJECTS})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, metavar="S",
                   help=f"seed of the object set (default {DEFAULT_SEED}): the same seed, the same objects")
    p.add_argument("--out", type=Path, help="directory for compare.json and compare.png (default out/compare)")
    p.add_argument("--controllers", metavar="A,B,...", help="comma-separated controllers (default: all; --list)")
    p.add_argument("--list", action="store_true", help="list the controllers and exit")


class _Progress:
    """A tqdm bar on stderr over the whole comparison (fraction 0..1, phase text)."""

    def __init__(self):
        from tqdm import tqdm
        self._bar = tqdm(total=100, file=sys.stderr, desc="compare", dynamic_ncols=True,
                         bar_format="{desc:<52}|{bar}| {percentage:3.0f}% [{elapsed}<{remaining}]")
        self._last = 0.0

    def __call__(self, phase: str, fraction: float) -> None:
        self._last = min(1.0, max(self._last, fraction))
        self._bar.set_description_str(phase, refresh=False)
        self._bar.n = round(100 * self._last, 1)
        self._bar.refresh()

    def close(self) -> None:
        self._bar.close()


def describe_contenders() -> str:
    from handbus.experiments.grasp_contenders import CONTENDERS

    width = max(len(n) for n in CONTENDERS)
    lines = []
    for c in CONTENDERS.values():
        lines.append(f"{c.name:<{width}}  ({c.paper})")
        lines.append(f"{'':<{width}}  {c.summary}")
        lines.append(f"{'':<{width}}  " + ", ".join(f"{k} = {v}" for k, v in c.parameters.items()))
    return "\n".join(lines) + "\n"


def run(args) -> int:
    import asyncio

    from handbus.experiments.compare import objects_table, prepare_request, run_compare, summary_table

    if args.list:
        if args.controllers:
            raise BadInput("--list takes no --controllers")
        sys.stdout.write(describe_contenders())
        return EXIT_PASSED
    try:
        cases, contenders = prepare_request(args.objects, args.seed, args.controllers)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    out_dir = args.out if args.out is not None else Path("out") / "compare"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out_dir}: cannot create the directory ({exc.strerror})") from None

    progress = _Progress()
    try:
        outcome = asyncio.run(run_compare(cases, contenders, out_dir, seed=args.seed, progress=progress))
    finally:
        progress.close()
    doc = outcome.document
    print(f"\n{len(contenders)} controllers x {len(cases)} objects (seed {args.seed}), emulated reference rig, "
          f"lock-step\n")
    print(objects_table(doc))
    print("\nper object: held/DROP, peak grasp force over the minimum m g/(2 mu) (with any added weight), "
          "largest slip\n")
    print(summary_table(doc))
    print("\nmedian (range) over the objects; reaction: slip onset to force increase, over the objects "
          "that slipped (negative: the force rose first)")
    speed = outcome.wall_s / outcome.simulated_s if outcome.simulated_s > 0 else float("nan")
    print(f"\nwall time {outcome.wall_s:.1f} s for {outcome.simulated_s:.1f} s simulated "
          f"({speed:.1f} s of wall time per simulated second, lock-step)")
    print(f"wrote {outcome.json_path}" + (f" and {outcome.figure}" if outcome.figure is not None else ""))
    errors = [(name, r["case"], r["error"]) for name, rows in doc["results"].items() for r in rows
              if r.get("error") is not None]
    for name, case, error in errors:
        print(f"{name} on object {case + 1} did not finish: {error}", file=sys.stderr)
    return EXIT_FAILED if errors else EXIT_PASSED
