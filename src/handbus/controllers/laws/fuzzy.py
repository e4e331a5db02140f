# Fifth paper (Fuzzy Logic Control for Grasping 3D Objects with Sliding Contacts), Tables I and III: FLC1 (x, y, z position errors -> fingertip force) and FLC2 (force, slip rate -> motor voltage), centre-of-gravity defuzzification
"""The fifth paper's two fuzzy controllers per finger, Mamdani inference by hand with numpy.

Inference: AND is min, each rule clips its output set at its strength (min), the clipped
sets are aggregated by max, and the crisp output is the centre of gravity of the aggregate,
the paper's h = sum(h_i mu(h_i)) / sum(mu(h_i)) over the output universe sampled
``resolution`` times per set spacing, with trapezoid end weights (so it is the ratio of the
integrals for a set that is linear between the samples; the breakpoints of every set lie on
the grid). It agrees with scikit-fuzzy's exact piecewise-linear centroid to 1e-4 (tests).

FLC1, Table I (11 rules). The table pairs each x column with the y column under it and the
count of 11 only comes out that way: 3 z rows (neg, zero, pos) x 3 paired columns
(x neg & y neg, x zero & y zero, x pos & y pos) = 9 rules, plus "z ln -> zero" and
"z lp -> lp" whatever x and y are. So a mixed x/y pair (x neg, y pos) fires no rule where z is
within (ln, lp); there FLC1 returns ``no_rule_output`` (0 N by default, a stated choice:
the paper does not say; MATLAB, which the paper used, returns the middle of the output range).

    z \\ (x, y)   neg,neg   zero,zero   pos,pos   any
    ln                                            zero
    neg           zero      zero        sp
    zero          sp        sp          zero
    pos           pos       lp          lp
    lp                                            lp

FLC2, Table III (20 rules, every pair covered):

    slip \\ force   zero   sp    pos    lp
    zero            VVL    M     zero   NVS
    AN              VL     M     VS     zero
    S               L      L     M      S
    M               VL     VL    L      M
    L               VVL    VL    L      M

The paper's figures with the membership functions are lost; only their kinds survive
(triangular, trapezoidal for the actuator's saturation on FLC1's output, triangular for all
of FLC2). Assumed here, each range a constructor parameter:
- inputs: evenly spaced triangles, each reaching its neighbours' peaks (memberships sum to 1);
  a crisp input is clipped to the outermost peaks, so the outer sets act as shoulders:
  x, y errors: neg, zero, pos at -e, 0, +e (e = ``xy_error_range``, default 5 mm);
  z error: ln, neg, zero, pos, lp at -2e_z, -e_z, 0, e_z, 2e_z (e_z = ``z_error_range``/2,
  default 10 mm for lp); error = desired - actual, so z > 0 means short of the object;
  FLC2's applied force: zero, sp, pos, lp at 0, g, 2g, 3g (g = ``force_range``/4);
  slip rate: zero, AN, S, M, L at 0, h, 2h, 3h, 4h (h = ``slip_rate_range``/4, default
  20 mm/s for L), its magnitude is used.
- FLC1's output, the fingertip force: zero, sp, pos triangles peaking at 0, g, 2g and lp a
  trapezoid rising from 2g to 3g and flat to ``force_range`` = 4g (default 8 N), the
  actuator's saturation; the universe starts at -g so that "zero" is symmetric about 0 and
  defuzzifies to exactly 0 N.
- FLC2's output, the motor voltage: NVS, zero, VS, S, M, L, VL, VVL triangles peaking at
  -d, 0, d, ..., 6d (d = ``voltage_range``/6, default 12 V for VVL).
With these, FLC2 gives exactly 0 V at zero slip and the force at the "pos" peak, the state
of a grasp that holds (the paper's Fig. 4: no slip, no torque). At the sp, pos and lp peaks
and above lp the voltage never falls as the slip rate grows. Between the peaks min/max
inference makes it dip against that trend at low slip, by up to 0.50 V (of 12 V) between sp
and pos and 0.11 V between pos and lp (measured on a fine grid), before it rises by several
volts. The "zero" force column of Table III does not rise at all: no contact yet means close
fast, VVL, at any slip.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from . import _checks


def triangle(x, a: float, b: float, c: float) -> np.ndarray:
    """Triangular membership rising from a to 1 at b and falling to 0 at c."""
    x = np.asarray(x, dtype=float)
    rising = (x - a) / (b - a) if b > a else np.where(x >= b, 1.0, 0.0)
    falling = (c - x) / (c - b) if c > b else np.where(x <= b, 1.0, 0.0)
    return np.clip(np.minimum(rising, falling), 0.0, 1.0)


def trapezoid(x, a: float, b: float, c: float, d: float) -> np.ndarray:
    """Trapezoidal membership: rises a->b, 1 on [b, c], falls c->d."""
    x = np.asarray(x, dtype=float)
    rising = (x - a) / (b - a) if b > a else np.where(x >= b, 1.0, 0.0)
    falling = (d - x) / (d - c) if d > c else np.where(x <= c, 1.0, 0.0)
    return np.clip(np.minimum(np.minimum(rising, falling), 1.0), 0.0, 1.0)


def centre_of_gravity(universe: np.ndarray, membership: np.ndarray) -> float | None:
    """The paper's sum(h mu(h)) / sum(mu(h)) over a uniform grid, trapezoid end weights;
    None when the set is empty."""
    weights = np.ones_like(universe)
    weights[0] = weights[-1] = 0.5
    area = float(np.dot(weights, membership))
    if area <= 0.0:
        return None
    return float(np.dot(weights * universe, membership) / area)


@dataclass(frozen=True)
class FuzzyInput:
    """Triangular sets with their peaks at ``peaks`` (evenly spaced), input clipped to them."""

    name: str
    labels: tuple[str, ...]
    peaks: tuple[float, ...]

    def memberships(self, value: float) -> dict[str, float]:
        x = min(max(value, self.peaks[0]), self.peaks[-1])
        step = self.peaks[1] - self.peaks[0]
        return {label: float(triangle(x, peak - step, peak, peak + step))
                for label, peak in zip(self.labels, self.peaks)}


@dataclass(frozen=True)
class FuzzyOutput:
    """Output sets sampled on the universe grid: one membership row per label."""

    name: str
    universe: np.ndarray
    sets: dict[str, np.ndarray]


class Inference(NamedTuple):
    output: float                  # crisp output (``no_rule_output`` if nothing fired)
    strengths: dict[str, float]    # the strongest rule per output set (the clip level)
    aggregate: np.ndarray          # aggregated membership over ``universe``
    universe: np.ndarray


def _infer(output: FuzzyOutput, rules: Sequence[tuple[float, str]], no_rule_output: float) -> Inference:
    strengths = dict.fromkeys(output.sets, 0.0)
    for strength, label in rules:
        strengths[label] = max(strengths[label], strength)
    aggregate = np.zeros_like(output.universe)
    for label, strength in strengths.items():
        if strength > 0.0:
            np.maximum(aggregate, np.minimum(strength, output.sets[label]), out=aggregate)
    crisp = centre_of_gravity(output.universe, aggregate)
    return Inference(no_rule_output if crisp is None else crisp, strengths, aggregate, output.universe)


def _grid(low: float, high: float, steps_per_unit: int, unit: float) -> np.ndarray:
    """A uniform grid from low to high with ``steps_per_unit`` samples per ``unit``, so set
    breakpoints at multiples of ``unit`` lie on it."""
    count = int(round((high - low) / unit * steps_per_unit))
    return np.linspace(low, high, count + 1)


#: Table I, the paired-column rules: (z label, x and y label) -> applied force.
FLC1_PAIRED_RULES: dict[tuple[str, str], str] = {
    ("neg", "neg"): "zero", ("neg", "zero"): "zero", ("neg", "pos"): "sp",
    ("zero", "neg"): "sp", ("zero", "zero"): "sp", ("zero", "pos"): "zero",
    ("pos", "neg"): "pos", ("pos", "zero"): "lp", ("pos", "pos"): "lp",
}
#: Table I, the rules on z alone (the "none" column).
FLC1_Z_RULES: dict[str, str] = {"ln": "zero", "lp": "lp"}

#: Table III: (slip label, force label) -> motor voltage.
FLC2_RULES: dict[tuple[str, str], str] = {
    (slip, force): voltage
    for slip, row in {
        "zero": ("VVL", "M", "zero", "NVS"),
        "AN": ("VL", "M", "VS", "zero"),
        "S": ("L", "L", "M", "S"),
        "M": ("VL", "VL", "L", "M"),
        "L": ("VVL", "VL", "L", "M"),
    }.items()
    for force, voltage in zip(("zero", "sp", "pos", "lp"), row)
}


class FLC1:
    """Fifth paper's FLC1: x, y, z fingertip position errors (m) -> applied fingertip force (N).

    Stateless: ``reset`` has nothing to restore and ``update`` ignores dt beyond checking it.
    """

    def __init__(self, xy_error_range: float = 0.005, z_error_range: float = 0.010,
                 force_range: float = 8.0, resolution: int = 200, no_rule_output: float = 0.0):
        e = _checks.positive("xy_error_range", xy_error_range, "m")
        ez = _checks.positive("z_error_range", z_error_range, "m") / 2.0
        g = _checks.positive("force_range", force_range, "N") / 4.0
        if int(resolution) < 10:
            raise ValueError(f"resolution must be >= 10 samples per set width, got {resolution!r}")
        self.no_rule_output = _checks.finite("no_rule_output", no_rule_output)
        self.x = FuzzyInput("x_error", ("neg", "zero", "pos"), (-e, 0.0, e))
        self.y = FuzzyInput("y_error", ("neg", "zero", "pos"), (-e, 0.0, e))
        self.z = FuzzyInput("z_error", ("ln", "neg", "zero", "pos", "lp"), (-2 * ez, -ez, 0.0, ez, 2 * ez))
        universe = _grid(-g, 4 * g, int(resolution), g)
        self.force = FuzzyOutput("applied_force", universe, {
            "zero": triangle(universe, -g, 0.0, g),
            "sp": triangle(universe, 0.0, g, 2 * g),
            "pos": triangle(universe, g, 2 * g, 3 * g),
            "lp": trapezoid(universe, 2 * g, 3 * g, 4 * g, 4 * g),
        })

    def reset(self, initial_state=None) -> None:
        """Nothing to do: FLC1 is a static map."""

    def infer(self, x_error: float, y_error: float, z_error: float) -> Inference:
        mx = self.x.memberships(_checks.finite("x_error", x_error))
        my = self.y.memberships(_checks.finite("y_error", y_error))
        mz = self.z.memberships(_checks.finite("z_error", z_error))
        rules = [(min(mz[z], mx[xy], my[xy]), out) for (z, xy), out in FLC1_PAIRED_RULES.items()]
        rules += [(mz[z], out) for z, out in FLC1_Z_RULES.items()]
        return _infer(self.force, rules, self.no_rule_output)

    def update(self, x_error: float, y_error: float, z_error: float, dt: float) -> float:
        _checks.period(dt)
        return self.infer(x_error, y_error, z_error).output


class FLC2:
    """Fifth paper's FLC2: applied fingertip force (N) and slip rate (m/s) -> motor voltage (V).

    Stateless, like FLC1.
    """

    def __init__(self, force_range: float = 8.0, slip_rate_range: float = 0.020,
                 voltage_range: float = 12.0, resolution: int = 100):
        g = _checks.positive("force_range", force_range, "N") / 4.0
        h = _checks.positive("slip_rate_range", slip_rate_range, "m/s") / 4.0
        d = _checks.positive("voltage_range", voltage_range, "V") / 6.0
        if int(resolution) < 10:
            raise ValueError(f"resolution must be >= 10 samples per set width, got {resolution!r}")
        self.applied_force = FuzzyInput("applied_force", ("zero", "sp", "pos", "lp"), (0.0, g, 2 * g, 3 * g))
        self.slip_rate = FuzzyInput("slip_rate", ("zero", "AN", "S", "M", "L"), tuple(i * h for i in range(5)))
        universe = _grid(-2 * d, 7 * d, int(resolution), d)
        labels = ("NVS", "zero", "VS", "S", "M", "L", "VL", "VVL")
        self.voltage = FuzzyOutput("motor_voltage", universe, {
            label: triangle(universe, (i - 2) * d, (i - 1) * d, i * d) for i, label in enumerate(labels)
        })

    @property
    def hold_force(self) -> float:
        """The applied force at the "pos" peak: with no slip FLC2 commands 0 V there."""
        return self.applied_force.peaks[2]

    def reset(self, initial_state=None) -> None:
        """Nothing to do: FLC2 is a static map."""

    def infer(self, applied_force: float, slip_rate: float) -> Inference:
        mf = self.applied_force.memberships(_checks.finite("applied_force", applied_force))
        ms = self.slip_rate.memberships(abs(_checks.finite("slip_rate", slip_rate)))
        rules = [(min(ms[s], mf[f]), out) for (s, f), out in FLC2_RULES.items()]
        return _infer(self.voltage, rules, 0.0)

    def update(self, applied_force: float, slip_rate: float, dt: float) -> float:
        _checks.period(dt)
        return self.infer(applied_force, slip_rate).output
