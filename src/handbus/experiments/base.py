"""What an experiment is, for `handctl run NAME`.

An experiment module defines one `Experiment` (registered in experiments/__init__.py). It gets
an `ExperimentContext` (a brought-up Rig on the emulated reference rig in lock-step, the output
directory, a progress callback) and its parameters (defaults from the paper, overridable with
`--param NAME VALUE`), and returns an `ExperimentResult`: the metrics (written to
metrics.json), the checks (printed as a pass/fail table; exit status 0 only if all pass) and
the figure it wrote (PNG laid out like the paper's figure).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Awaitable, Callable

from handbus.errors import HandbusError


class ExperimentError(HandbusError):
    """An experiment could not run to its end (the fingers never touched, a controller was
    stopped): not a failed check, a run that produced nothing to check. The message says why."""


@dataclass(frozen=True)
class Param:
    name: str
    default: float | None               # None: not set, the experiment decides (default_label says how)
    unit: str
    help: str
    minimum: float | None = None        # inclusive
    maximum: float | None = None        # inclusive
    exclusive_minimum: float | None = None
    default_label: str = ""             # what `handctl run --list` shows instead of the default

    def describe_default(self) -> str:
        if self.default_label:
            return self.default_label
        return "none" if self.default is None else f"{self.default:g}"

    def describe_range(self) -> str:
        """The accepted values, e.g. "> 0, <= 2" ("" if any number is)."""
        bounds = [f"> {self.exclusive_minimum:g}" if self.exclusive_minimum is not None else "",
                  f">= {self.minimum:g}" if self.minimum is not None else "",
                  f"<= {self.maximum:g}" if self.maximum is not None else ""]
        return ", ".join(b for b in bounds if b)

    def parse(self, text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"--param {self.name}: '{text}' is not a number ({self.help}, {self.unit})") from None
        return self.check(value)

    def check(self, value: float) -> float:
        unit = f" {self.unit}" if self.unit else ""
        if not math.isfinite(value):
            raise ValueError(f"--param {self.name}: must be finite, got {value}")
        if self.exclusive_minimum is not None and value <= self.exclusive_minimum:
            raise ValueError(f"--param {self.name}: must be > {self.exclusive_minimum:g}{unit}, got {value:g}")
        if self.minimum is not None and value < self.minimum:
            raise ValueError(f"--param {self.name}: must be >= {self.minimum:g}{unit}, got {value:g}")
        if self.maximum is not None and value > self.maximum:
            raise ValueError(f"--param {self.name}: must be <= {self.maximum:g}{unit}, got {value:g}")
        return value


@dataclass
class Check:
    name: str
    passed: bool
    measured: str          # the number(s) measured, with units
    expected: str          # the criterion, e.g. "< 2 mm", "within 5 % of eq. 12"


@dataclass
class ExperimentResult:
    metrics: dict[str, Any]
    checks: list[Check]
    figure: Path | None = None
    simulated_s: float = 0.0

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


@dataclass
class ExperimentContext:
    out_dir: Path
    progress: Callable[[str, float], None] = lambda phase, fraction: None   # fraction 0..1
    # Builds a brought-up host Rig on an emulated reference rig with these world overrides
    # (object_mass, object_friction ...), lock-step; the caller closes it with `await rig.close()`
    # and `close_emulator()`. Provided by the runner (handbus/experiments/runner.py): it
    # returns a runner.EmulatedRig, which acts as the Rig (attributes fall through to it) and
    # has `.rig` (the Rig itself), `.world` (the emulator's ground truth), `.prepare()` (home,
    # tare, enable), `.bus_budget()`; its `close()` closes the host rig and the emulator both
    # (`close_emulator()` alone, the emulator; both are idempotent; also `async with`).
    open_rig: Callable[..., Awaitable[Any]] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    name: str
    paper: str                         # e.g. "first paper, Figs. 8-9"
    summary: str
    params: tuple[Param, ...]
    run: Callable[[ExperimentContext, dict[str, float]], Awaitable[ExperimentResult]]
    # Optional check of the parameters together (e.g. the force a mass needs against what the
    # gripper can give, gains against the loop's stability check): raises ValueError naming
    # the parameters at fault and what to change. Runs in resolve(), before anything moves.
    validate: Callable[[dict[str, float | None]], None] | None = None

    def resolve(self, given: dict[str, str]) -> dict[str, float]:
        """Defaults overridden by --param values; unknown names and bad values are refused."""
        known = {p.name: p for p in self.params}
        unknown = sorted(set(given) - set(known))
        if unknown:
            raise ValueError(f"{self.name}: unknown parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(f'{p.name} ({p.unit})' for p in self.params)}")
        values = {p.name: p.default for p in self.params}
        for name, text in given.items():
            values[name] = known[name].parse(text)
        if self.validate is not None:
            self.validate(values)
        return values


async def cycle_while(task: asyncio.Task, cycle: Callable[[], Awaitable[Any]]) -> None:
    """Run the scenario's loop cycles while ``task`` (a table move) runs, then await it (its
    error goes on); cancelled if a cycle raises first."""
    try:
        while not task.done():
            await cycle()
        await task
    finally:
        if not task.done():
            task.cancel()
