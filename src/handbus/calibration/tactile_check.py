"""Baseline and dead/stuck taxel detection of a tactile array.

Input: the raw pressure codes (0..255, the array's LSB per code: READ_SCALE, 0.5 kPa unless
the array says otherwise) of images taken unloaded (the baseline) and under two or more
different even loads on the pad. The classification works on codes; the LSB only converts
what is reported to Pa. Each taxel is then

- **dead** when it reads (about) zero whatever the load: it does not respond (a broken trace
  or sensing element);
- **stuck** when it reads the same nonzero code whatever the load (a shorted element, a
  latched ADC channel); **saturated** is the stuck case at the top code 255, already there
  unloaded, where no load can move it;
- **ok** when its reading follows the load: it rises by at least ``MIN_RESPONSE`` of the
  median taxel's rise between the lightest and the heaviest load.

Comparing each taxel with the median of the array rather than a fixed number keeps the
check independent of how hard the pad was pressed. Two load levels, not one, tell a stuck
taxel from one that happens to read what it should at one load.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from handbus.protocol.tactile_layout import CODE_MAX, PRESSURE_LSB_PA, TAXEL_COUNT

#: A healthy taxel's rise is at least this fraction of the median taxel's.
MIN_RESPONSE = 0.25
#: Mean code at or below this counts as "reads zero".
ZERO_CODE = 0.5


class TactileCheckError(ValueError):
    """The images cannot judge the taxels (no load reached the pad, too few levels)."""


@dataclass(frozen=True)
class TaxelReport:
    baseline_pa: np.ndarray                   # (86,) mean unloaded pressure, Pa
    response_pa: np.ndarray                   # (86,) rise from the lightest to the heaviest load, Pa
    dead: list[int] = field(default_factory=list)
    stuck: list[tuple[int, int]] = field(default_factory=list)       # (taxel, code it sits at)
    saturated: list[int] = field(default_factory=list)
    pressure_lsb_pa: float = PRESSURE_LSB_PA  # Pa per code of the array the codes came from

    @property
    def healthy(self) -> bool:
        return not (self.dead or self.stuck or self.saturated)

    @property
    def bad(self) -> list[int]:
        return sorted(set(self.dead) | {t for t, _ in self.stuck} | set(self.saturated))


def classify(baseline_codes: np.ndarray, loaded_codes: list[np.ndarray], *,
             pressure_lsb_pa: float = PRESSURE_LSB_PA) -> TaxelReport:
    """``baseline_codes``: (n, 86) unloaded images; ``loaded_codes``: one (m, 86) per load level,
    lightest first; ``pressure_lsb_pa``: the array's Pa per code, for the report's pressures."""
    base = np.asarray(baseline_codes, dtype=float).reshape(-1, TAXEL_COUNT)
    levels = [np.asarray(c, dtype=float).reshape(-1, TAXEL_COUNT) for c in loaded_codes]
    if len(levels) < 2 or any(len(level) == 0 for level in levels) or len(base) == 0:
        raise TactileCheckError("need unloaded images and images at two or more load levels, each non-empty")
    base_mean = base.mean(axis=0)
    means = [level.mean(axis=0) for level in levels]
    rise = means[-1] - means[0]
    typical = float(np.median(rise))
    if typical <= 1.0:
        raise TactileCheckError(
            f"the median taxel rose by only {typical:.2f} codes between the lightest and the heaviest load: "
            f"the loads did not reach the pad (press it evenly with two clearly different forces)")
    stays = rise < MIN_RESPONSE * typical
    dead, stuck, saturated = [], [], []
    for t in np.flatnonzero(stays):
        t = int(t)
        if base_mean[t] >= CODE_MAX - ZERO_CODE:
            saturated.append(t)
        elif max(m[t] for m in means) <= ZERO_CODE:
            dead.append(t)
        else:
            stuck.append((t, int(round(means[-1][t]))))
    lsb = float(pressure_lsb_pa)
    return TaxelReport(base_mean * lsb, rise * lsb, dead, stuck, saturated, pressure_lsb_pa=lsb)


def describe_scale(report: TaxelReport) -> str:
    """The array's scale the report's pressures were converted with."""
    lsb = report.pressure_lsb_pa
    return f"scale: {lsb:g} Pa per code (0..{CODE_MAX * lsb / 1000:.1f} kPa)"


def describe(report: TaxelReport) -> str:
    lines = [describe_scale(report),
             f"baseline: mean {report.baseline_pa.mean():.0f} Pa, largest {report.baseline_pa.max():.0f} Pa "
             f"(taxel {int(np.argmax(report.baseline_pa))})",
             f"response to the load: median {np.median(report.response_pa):.0f} Pa"]
    if report.healthy:
        lines.append(f"all {TAXEL_COUNT} taxels respond: none dead, none stuck")
        return "\n".join(lines)
    if report.dead:
        lines.append(f"dead (no response to a load, read 0): taxel(s) {', '.join(map(str, report.dead))}")
    if report.stuck:
        lines.append("stuck (constant regardless of the load): " + ", ".join(
            f"taxel {t} at code {c} ({c * report.pressure_lsb_pa:.0f} Pa)" for t, c in report.stuck))
    if report.saturated:
        lines.append(f"saturated (at code {CODE_MAX} even unloaded): taxel(s) {', '.join(map(str, report.saturated))}")
    return "\n".join(lines)
