"""Verifying an F/T calibration against known loads, axis by axis.

For each known load the tared wrench the driver reports (mean of the samples) is compared
with the applied one. Errors are in % of the axis's RATED load, not of the applied value:
a 0.05 N error means the same at 5 N and at 25 N, and the unloaded axes (cross-talk,
applied 0) get a meaningful number too. An axis passes when its largest error over all
loads, loaded or not, stays within ``TOLERANCE_PERCENT``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handbus.ft_calibration import AXES

from handbus.calibration.load_plans import UNITS

#: Largest error per axis, % of its rated load, for the calibration to pass.
TOLERANCE_PERCENT = 2.0


@dataclass(frozen=True)
class VerifyRow:
    load: str
    axis: int                 # the axis this row is about
    applied: float
    measured: float
    error_percent: float      # (measured - applied) / rated, in %


@dataclass(frozen=True)
class Verification:
    rows: list[VerifyRow]             # one per load: its loaded axis (largest applied share)
    worst_percent: np.ndarray         # (6,) largest |error| per axis over every load, % of rated
    tolerance_percent: float

    @property
    def passed(self) -> bool:
        return bool(np.all(self.worst_percent <= self.tolerance_percent))

    def failing_axes(self) -> list[str]:
        return [AXES[i] for i in range(6) if self.worst_percent[i] > self.tolerance_percent]


def verify(names: list[str], applied: np.ndarray, measured: np.ndarray, rated,
           tolerance_percent: float = TOLERANCE_PERCENT) -> Verification:
    A = np.asarray(applied, dtype=float).reshape(-1, 6)
    M = np.asarray(measured, dtype=float).reshape(-1, 6)
    r = np.asarray(rated, dtype=float)
    err = (M - A) / r * 100.0
    rows = []
    for k, name in enumerate(names):
        axis = int(np.argmax(np.abs(A[k]) / r))
        rows.append(VerifyRow(name, axis, float(A[k, axis]), float(M[k, axis]), float(err[k, axis])))
    return Verification(rows, np.abs(err).max(axis=0) if len(A) else np.zeros(6), tolerance_percent)


def table(v: Verification) -> str:
    """Applied vs measured per load and the per-axis summary, as aligned text."""
    lines = [f"{'load':<22} {'axis':<4} {'applied':>10} {'measured':>10} {'error':>8}"]
    for row in v.rows:
        unit = UNITS[row.axis]
        lines.append(f"{row.load:<22} {AXES[row.axis]:<4} {row.applied:>10.4g} {row.measured:>10.4g} "
                     f"{row.error_percent:>+7.2f}%  ({unit})")
    lines.append("")
    lines.append("largest error per axis over every load (loaded or not), % of rated: " + "  ".join(
        f"{AXES[i]} {v.worst_percent[i]:.2f}%" for i in range(6)))
    verdict = "PASS" if v.passed else f"FAIL ({', '.join(v.failing_axes())})"
    lines.append(f"tolerance {v.tolerance_percent:g}% of rated: {verdict}")
    return "\n".join(lines)
