"""hand-validate: prove, through the drivers, that the emulated rig is the rig of the papers.

    hand-validate                              # all three experiments, figures in out/validation
    hand-validate --out DIR --only plant_response
    hand-validate --rig rigs/reference.toml --period 0.001

Each experiment brings up its own emulated rig on a private in-process link (the
experiments' runner: lock-step, host drivers and emulator in this process), runs, and draws its figure. The
command writes the PNGs and validation.json (every check with its numbers) to --out and
prints a table of the checks; the exit status is 0 only if every check passed (1 if one
failed, 2 if the rig could not be run at all).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Callable

from handbus.errors import HandbusError
from handbus.progress import Progress
from handbus.rig_file import load_rig
from handbus.rig_validation import plant_response, slip_threshold, weight_quantisation
from handbus.rig_validation.results import ExperimentResult
from handbus.rig_validation.session import REFERENCE_RIG

Experiment = Callable[..., ExperimentResult]

EXPERIMENTS: dict[str, Experiment] = {
    plant_response.NAME: plant_response.run,
    weight_quantisation.NAME: weight_quantisation.run,
    slip_threshold.NAME: slip_threshold.run,
}


def check_table(results: list[ExperimentResult]) -> str:
    rows = [("experiment", "check", "measured", "tolerance", "result")]
    for result in results:
        for check in result.checks:
            rows.append((result.name, check.name, f"{check.measured:.5g} {check.unit}", check.tolerance,
                         "PASS" if check.passed else "FAIL"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def run_all(names: list[str], out: Path, *, rig_path: Path, period_s: float | None) -> list[ExperimentResult]:
    results = []
    # a bar on a terminal, a line per experiment in a log (handbus.progress)
    with Progress("hand-validate", total=len(names), unit="experiment") as progress:
        for name in names:
            progress.set_phase(name)
            started = time.monotonic()
            result = EXPERIMENTS[name](out, rig_path=rig_path, period_s=period_s)
            result.numbers["wall_time_s"] = round(time.monotonic() - started, 2)
            results.append(result)
            progress.update()
            progress.write(f"{name}: {'PASS' if result.passed else 'FAIL'} "
                           f"({len(result.checks) - len(result.failures)}/{len(result.checks)} checks, "
                           f"{result.numbers['wall_time_s']:g} s) -> {', '.join(str(f) for f in result.figures)}")
    return results


def main(argv: list[str] | None = None) -> int:
    doc = __doc__.split("\n\n")
    p = argparse.ArgumentParser(prog="hand-validate", description=doc[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(doc[1:]))
    p.add_argument("--out", type=Path, default=Path("out/validation"),
                   help="directory for the figures and validation.json (default: out/validation)")
    p.add_argument("--only", choices=sorted(EXPERIMENTS), action="append",
                   help="run only this experiment (repeatable; default: all)")
    p.add_argument("--rig", type=Path, default=REFERENCE_RIG,
                   help=f"rig TOML file (default: {REFERENCE_RIG})")
    p.add_argument("--period", type=float, default=None,
                   help="SYNC period in s (default: the rig file's; a multiple of its physics_dt)")
    args = p.parse_args(argv)
    names = args.only or list(EXPERIMENTS)
    try:
        period = args.period or load_rig(args.rig).clock.period_s
        results = run_all(names, args.out, rig_path=args.rig, period_s=args.period)
    except HandbusError as exc:
        print(f"hand-validate: {exc}", file=sys.stderr)
        return 2
    report = {"rig": str(args.rig), "period_s": period, "passed": all(r.passed for r in results),
              "experiments": [r.to_json() for r in results]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "validation.json").write_text(json.dumps(report, indent=1, default=float))
    print(check_table(results))
    failed = [c for r in results for c in r.failures]
    print(f"\n{'ALL PASS' if not failed else f'{len(failed)} FAILED'}: "
          f"{sum(len(r.checks) for r in results)} checks; figures and validation.json in {args.out}")
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
