"""handctl run: one of the papers' experiments on the emulated rig.

    handctl run --list                                   # the experiments and their parameters
    handctl run grasp-under-slip                         # first paper, Figs. 8-9, both accelerations
    handctl run grasp-under-slip --param acceleration 2.0 --param mass 0.3 --out out/heavy

A run shows its progress on stderr, writes metrics.json and the figure (PNG) to --out
(default out/NAME), prints each check with PASS/FAIL and the wall time against the simulated
time, and exits 0 only if every check passed (1 if one failed or the run could not finish,
2 for bad input: an unknown experiment or parameter, a value out of range, found before
anything moves).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput

NAME = "run"
HELP = "run one experiment (or --list them)"
ORDER = 10


def add_arguments(run: argparse.ArgumentParser) -> None:
    run.add_argument("name", nargs="?", metavar="NAME", help="the experiment (handctl run --list)")
    run.add_argument("--list", action="store_true", help="list the experiments and their parameters")
    run.add_argument("--param", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"),
                     help="override a parameter (SI units, see --list); repeat for more")
    run.add_argument("--out", type=Path, help="directory for metrics.json and the figure (default: out/NAME)")
    run.add_argument("--clock", default="lock-step", choices=("lock-step",),
                     help="the emulated rig's clock (lock-step: one SYNC = one control period)")


def describe_experiments(experiments) -> str:
    lines = []
    for exp in experiments.values():
        lines.append(f"{exp.name}  ({exp.paper})")
        lines.append(f"    {exp.summary}")
        if exp.params:
            defaults = [p.describe_default() + (f" {p.unit}" if p.unit and p.default is not None else "")
                        for p in exp.params]
            ranges = [p.describe_range() + (f" {p.unit}" if p.unit and p.describe_range() else "")
                      for p in exp.params]
            nw, dw, rw = (max(len(x) for x in col) for col in ([p.name for p in exp.params], defaults, ranges))
            lines.append(f"    {'--param NAME':<{nw + 8}}  {'default':<{dw}}  {'allowed':<{rw}}  meaning")
            for p, default, allowed in zip(exp.params, defaults, ranges):
                lines.append(f"    --param {p.name:<{nw}}  {default:<{dw}}  {allowed:<{rw}}  {p.help}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _given(pairs: list[list[str]]) -> dict[str, str]:
    given: dict[str, str] = {}
    for name, value in pairs:
        if name in given:
            raise ValueError(f"--param {name} given twice ({given[name]} and {value}): give it once")
        given[name] = value
    return given


def check_table(checks) -> str:
    rows = [("check", "measured", "expected", "result")]
    rows += [(c.name, c.measured, c.expected, "PASS" if c.passed else "FAIL") for c in checks]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    out = []
    for i, row in enumerate(rows):
        out.append("  ".join(f"{cell:<{w}}" for cell, w in zip(row[:3], widths)) + "  " + row[3])
        if i == 0:
            out.append("  ".join("-" * w for w in widths) + "  ------")
    return "\n".join(out)


class _Progress:
    """A tqdm bar on stderr over the experiment's progress (fraction 0..1, phase text)."""

    def __init__(self, name: str):
        from tqdm import tqdm
        self._name = name
        self._bar = tqdm(total=100, file=sys.stderr, desc=name, dynamic_ncols=True,
                         bar_format="{desc:<48}|{bar}| {percentage:3.0f}% [{elapsed}]")
        self._last = 0.0

    def __call__(self, phase: str, fraction: float) -> None:
        self._last = min(1.0, max(self._last, fraction))   # never runs backwards
        self._bar.set_description_str(f"{self._name}: {phase}", refresh=False)
        self._bar.n = round(100 * self._last, 1)
        self._bar.refresh()

    def close(self) -> None:
        self._bar.close()


def _checked_request(args):
    """(experiment, params, out_dir) for a run, or BadInput saying what to fix."""
    from handbus.experiments import get_experiment
    from handbus.experiments.runner import resolve_params

    try:
        if not args.name:
            raise ValueError("name the experiment to run (handctl run --list shows them)")
        experiment = get_experiment(args.name)
        params = resolve_params(experiment, _given(args.param), args.clock)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    out_dir = args.out if args.out is not None else Path("out") / experiment.name
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out_dir}: cannot create the directory ({exc.strerror})") from None
    return experiment, params, out_dir


def run(args) -> int:
    from handbus.experiments import EXPERIMENTS
    from handbus.experiments.runner import run_experiment_async

    if args.list:
        if args.name or args.param:
            raise BadInput("--list takes no experiment name or --param")
        sys.stdout.write(describe_experiments(EXPERIMENTS))
        return EXIT_PASSED
    experiment, params, out_dir = _checked_request(args)

    import asyncio
    progress = _Progress(experiment.name)
    try:
        outcome = asyncio.run(run_experiment_async(experiment, params, out_dir, progress=progress))
    finally:
        progress.close()
    result = outcome.result
    print(f"\n{experiment.name} ({experiment.paper})")
    print(check_table(result.checks))
    speed = outcome.wall_s / result.simulated_s if result.simulated_s > 0 else float("nan")
    print(f"\nwall time {outcome.wall_s:.1f} s for {result.simulated_s:.2f} s simulated "
          f"({speed:.1f} s of wall time per simulated second, lock-step)")
    print(f"wrote {outcome.metrics_path}" + (f" and {result.figure}" if result.figure is not None else ""))
    passed = sum(c.passed for c in result.checks)
    print(f"{passed} of {len(result.checks)} checks passed")
    return EXIT_PASSED if result.passed and result.checks else EXIT_FAILED


