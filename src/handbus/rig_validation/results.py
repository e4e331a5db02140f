"""What an experiment hands back: named pass/fail checks with their numbers, and its figures."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Check:
    """One pass/fail criterion: ``measured`` against ``limit`` (both in ``unit``).

    ``tolerance`` says the criterion in words (e.g. "<= 3 % of the step"), ``why`` where the
    tolerance comes from, so a reader can judge the number, not just the verdict.
    """

    name: str
    measured: float
    limit: float
    unit: str
    tolerance: str
    passed: bool
    why: str = ""

    @classmethod
    def at_most(cls, name: str, measured: float, limit: float, unit: str, *, why: str = "") -> "Check":
        return cls(name, float(measured), float(limit), unit, f"<= {limit:.4g} {unit}".strip(),
                   math.isfinite(measured) and measured <= limit, why)

    @classmethod
    def at_least(cls, name: str, measured: float, limit: float, unit: str, *, why: str = "") -> "Check":
        return cls(name, float(measured), float(limit), unit, f">= {limit:.4g} {unit}".strip(),
                   math.isfinite(measured) and measured >= limit, why)

    @classmethod
    def above(cls, name: str, measured: float, limit: float, unit: str, *, why: str = "") -> "Check":
        return cls(name, float(measured), float(limit), unit, f"> {limit:.4g} {unit}".strip(),
                   math.isfinite(measured) and measured > limit, why)

    def describe(self) -> str:
        verdict = "PASS" if self.passed else "FAIL"
        return f"{verdict}  {self.name}: {self.measured:.6g} {self.unit} (needs {self.tolerance})"


@dataclass
class ExperimentResult:
    """An experiment's verdict: every check, the figures drawn, and the key numbers measured."""

    name: str
    title: str
    checks: list[Check] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    numbers: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "title": self.title,
            "passed": self.passed,
            "checks": [asdict(c) for c in self.checks],
            "figures": [str(p) for p in self.figures],
            "numbers": self.numbers,
            "notes": self.notes,
        }
