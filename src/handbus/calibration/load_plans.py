"""The known loads of an F/T calibration: which wrenches, in what order, and how to say them.

Rated spans (fourth paper, Table 1, the NITTA sensor of the hand): Fx, Fy 25 N, Fz 50 N,
Mx, My, Mz 30 N*cm = 0.3 N*m. Three plans use them:

- ``gain_plan``: each axis at + and - its rated load, alone. The gains are chosen so the
  worst of these uses most of each channel's range (ft_gain_tuning).
- ``fit_plan``: each axis at + and - 60 % of rated alone, plus two mixed loads: 14 loads for
  36 unknowns in 6 rows of 6, so each row has 14 - 6 = 8 degrees of freedom left for the
  residuals (ft_matrix_fit).
- ``verify_plan``: each axis at + and - 50 % and + 100 % of rated alone (ft_verify).

On the real rig a person applies each load (``KnownLoad.prompt``: the mass to hang, or the
mass on a lever for a moment); on the emulated rig the tool applies it itself.
``parse_load`` reads the ``--load Fx=10,My=-0.1`` form of the command line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handbus.ft_calibration import AXES

#: Fourth paper, Table 1: Fx, Fy 25 N; Fz 50 N; Mx, My, Mz 30 N*cm.
RATED = (25.0, 25.0, 50.0, 0.3, 0.3, 0.3)
UNITS = ("N", "N", "N", "N*m", "N*m", "N*m")
STANDARD_GRAVITY = 9.80665
#: The lever a moment is applied with on the real rig, m (the prompt says which mass to hang).
LEVER_M = 0.1


@dataclass(frozen=True)
class KnownLoad:
    """One known wrench at the sensor origin, sensor frame: Fx Fy Fz [N], Mx My Mz [N*m]."""

    wrench: tuple[float, ...]

    @property
    def name(self) -> str:
        parts = [f"{AXES[i]} {v:+g} {UNITS[i]}" for i, v in enumerate(self.wrench) if v != 0.0]
        return ", ".join(parts) if parts else "no load"

    def prompt(self) -> str:
        """What a person at the real rig is asked to do."""
        steps = []
        for i, v in enumerate(self.wrench):
            if v == 0.0:
                continue
            sign = "+" if v > 0 else "-"
            if i < 3:
                steps.append(f"hang {abs(v) / STANDARD_GRAVITY:.3f} kg pulling along {sign}{AXES[i]}")
            else:
                steps.append(f"hang {abs(v) / (STANDARD_GRAVITY * LEVER_M):.3f} kg on the {LEVER_M:g} m "
                             f"lever turning about {sign}{AXES[i]}")
        if not steps:
            return "remove every load from the sensor"
        return "; ".join(steps)


def single_axis(axis: int, value: float) -> KnownLoad:
    w = [0.0] * 6
    w[axis] = float(value)
    return KnownLoad(tuple(w))


def check_rated(rated) -> tuple[float, ...]:
    r = tuple(float(x) for x in rated)
    if len(r) != 6 or not all(math.isfinite(x) and x > 0 for x in r):
        raise ValueError(f"rated loads must be 6 positive numbers (Fx Fy Fz N, Mx My Mz N*m), got {list(rated)}")
    return r


def gain_plan(rated=RATED) -> list[KnownLoad]:
    r = check_rated(rated)
    return [single_axis(a, s * r[a]) for a in range(6) for s in (1.0, -1.0)]


def fit_plan(rated=RATED, fraction: float = 0.6) -> list[KnownLoad]:
    r = check_rated(rated)
    loads = [single_axis(a, s * fraction * r[a]) for a in range(6) for s in (1.0, -1.0)]
    # two mixed loads, each axis at 30 %: they tie the rows together (cross-talk terms)
    loads.append(KnownLoad(tuple(0.3 * x for x in r)))
    loads.append(KnownLoad(tuple(0.3 * x * s for x, s in zip(r, (1, -1, 1, -1, 1, -1)))))
    return loads


def verify_plan(rated=RATED) -> list[KnownLoad]:
    r = check_rated(rated)
    return [single_axis(a, s * r[a]) for a in range(6) for s in (0.5, -0.5, 1.0)]


def parse_load(text: str) -> KnownLoad:
    """``"Fx=10,Mz=-0.1"`` -> KnownLoad; ValueError saying what is wrong."""
    w = [0.0] * 6
    names = {a.lower(): i for i, a in enumerate(AXES)}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        key = key.strip().lower()
        if not sep or key not in names:
            raise ValueError(f"--load {text!r}: write AXIS=VALUE pairs separated by commas, AXIS one of "
                             f"{', '.join(AXES)} (N, N*m), e.g. --load Fz=20,Mx=0.1")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--load {text!r}: {value.strip()!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--load {text!r}: {key} must be finite")
        w[names[key]] = v
    return KnownLoad(tuple(w))


def wrench_matrix(loads: list[KnownLoad]) -> np.ndarray:
    return np.array([ld.wrench for ld in loads], dtype=float).reshape(-1, 6)
