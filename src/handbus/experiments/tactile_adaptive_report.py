"""tactile-adaptive-grasp: what one lift recorded, the checks on it, and the figure.

Pure functions over recorded traces (no rig, no bus), so the evaluation and the figure are
tested on their own. A `LiftTrace` is one grasp-and-lift, one sample per control period,
time from the start of the grasp (the paper's t = 0; the lift starts at 0.6 s).

The checks follow the third paper's Sec. IV-C:
- Figs. 13-14: the steady desired grasp force F_CNTy^cmd grows in proportion to the mass
  (a straight line through the masses: slope > 0, R^2 near 1, an intercept small against the
  heaviest steady force), and every cylinder is lifted without being dropped;
- Fig. 15: the slippery cube is held by the slip-driven law (eqs. 21-22) and dropped by
  the constant-force comparison.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.experiments.base import Check

#: A lift is "held" when the object ends within this of the height the hand lifted it to
#: (the object slid at most this far out of the fingers) ...
HELD_SLIP_M = 5e-3
#: ... and every fingertip still presses on it with at least this (N).
HELD_CONTACT_N = 0.02
#: Proportionality: R^2 of the straight line through (mass, steady force) at least this ...
FIT_MIN_R2 = 0.95
#: ... and its intercept at most this share of the heaviest mass's steady force.
FIT_MAX_INTERCEPT_SHARE = 0.25


@dataclass
class LiftTrace:
    """One grasp-and-lift. Per-sample lists; per-finger values in finger order (thumb first)."""

    label: str                      # e.g. "cylinder 52 g + 100 g"
    object_kind: str                # "cylinder" or "cube"
    controller: str                 # "adaptive (eqs. 14-20)", "eq. 21", "constant force"
    mass: float                     # kg, the whole object (cylinder + added weight)
    friction: float                 # Coulomb mu of the object's contacts
    lift_height: float              # m, what the hand lifts
    lift_start: float               # s
    lift_end: float                 # s
    t: list[float] = field(default_factory=list)
    desired: list[float] = field(default_factory=list)        # F_CNTy^cmd, thumb (N)
    thumb_force: list[float] = field(default_factory=list)    # measured thumb normal force, F/T (N)
    pad_force: list[list[float]] = field(default_factory=list)  # f_i from the tactile arrays (N)
    e_sx: list[list[float]] = field(default_factory=list)     # eq. 15, slip axis, per pad
    e_bar_sx: list[float] = field(default_factory=list)       # moving average, thumb
    slip_term: list[float] = field(default_factory=list)      # F_slip of eq. 16 (N per paper step)
    height: list[float] = field(default_factory=list)         # object rise (m), emulator world
    hand_height: list[float] = field(default_factory=list)    # hand rise (m)
    end_contact_forces: tuple[float, ...] = ()                 # N per fingertip at the end (world)
    simulated_s: float = 0.0
    shares: tuple[float, ...] = (1.0, 0.5, 0.5)                # each pad's normal force / the thumb's

    def arrays(self) -> dict[str, np.ndarray]:
        names = ("t", "desired", "thumb_force", "pad_force", "e_sx", "e_bar_sx", "slip_term", "height",
                 "hand_height")
        return {k: np.asarray(getattr(self, k), dtype=float) for k in names}

    @property
    def slipped(self) -> float:
        """How far (m) the object ended below the height the hand lifted it to."""
        a = self.arrays()
        if not a["t"].size:
            return math.inf
        return float(a["hand_height"][-1] - a["height"][-1])

    @property
    def held(self) -> bool:
        contacts = self.end_contact_forces
        return (self.slipped < HELD_SLIP_M and bool(contacts)
                and min(contacts) >= HELD_CONTACT_N)


@dataclass(frozen=True)
class LinearFit:
    slope: float           # N/kg
    intercept: float       # N
    r2: float

    def __call__(self, mass):
        return self.slope * np.asarray(mass, dtype=float) + self.intercept


def linear_fit(masses, forces) -> LinearFit:
    """Least-squares line force = slope * mass + intercept and its R^2 (needs >= 2 masses)."""
    x, y = np.asarray(masses, dtype=float), np.asarray(forces, dtype=float)
    if x.size < 2 or np.ptp(x) <= 0.0:
        raise ValueError(f"a fit needs at least two different masses, got {x.tolist()}")
    slope, intercept = np.polyfit(x, y, 1)
    residual = float(np.sum((y - (slope * x + intercept)) ** 2))
    spread = float(np.sum((y - y.mean()) ** 2))
    # Forces that do not vary with mass (all at a cap, say) explain nothing: R^2 = 0, not
    # the ratio of two rounding errors.
    r2 = 1.0 - residual / spread if spread > 1e-12 * max(1.0, float(np.sum(y * y))) else 0.0
    return LinearFit(float(slope), float(intercept), float(r2))


def steady_force(trace: LiftTrace, steady_from: float) -> float:
    """Mean desired force from ``steady_from`` (s) to the end (the paper's steady value)."""
    a = trace.arrays()
    window = a["t"] >= steady_from
    if not window.any():
        raise ValueError(f"{trace.label}: no samples after steady_from = {steady_from:g} s "
                         f"(the run ended at {a['t'][-1] if a['t'].size else 0:g} s)")
    return float(np.mean(a["desired"][window]))


def peak_force(trace: LiftTrace) -> tuple[float, float]:
    """(maximum desired force (N), when (s))."""
    a = trace.arrays()
    k = int(np.argmax(a["desired"]))
    return float(a["desired"][k]), float(a["t"][k])


def minimum_holding_force(mass: float, friction: float, shares=(1.0, 0.5, 0.5), gravity: float = 9.81) -> float:
    """The thumb force below which friction cannot carry the weight: the pads' normal forces
    are F * shares, so friction holds mu F sum(shares) >= m g."""
    return mass * gravity / (friction * float(sum(shares)))


def _held_text(trace: LiftTrace) -> str:
    contacts = "/".join(f"{f:.2f}" for f in trace.end_contact_forces) or "none"
    return f"{'held' if trace.held else 'DROPPED'}: slid {1e3 * trace.slipped:.1f} mm, pads {contacts} N"


def evaluate_cylinders(traces: list[LiftTrace], steady_from: float) -> tuple[dict, list[Check]]:
    """Figs. 13-14: steady and peak desired force per mass, the fit, nothing dropped."""
    masses = [t.mass for t in traces]
    steady = [steady_force(t, steady_from) for t in traces]
    peaks = [peak_force(t) for t in traces]
    per_mass = {}
    for trace, s, (p, when) in zip(traces, steady, peaks):
        need = minimum_holding_force(trace.mass, trace.friction, trace.shares)
        a = trace.arrays()
        window = a["t"] >= steady_from
        per_mass[f"{1e3 * trace.mass:g} g"] = {
            "mass_kg": trace.mass, "steady_desired_N": s, "peak_desired_N": p, "peak_at_s": when,
            "minimum_holding_N": need, "steady_over_minimum": s / need,
            "slid_mm": 1e3 * trace.slipped, "held": trace.held,
            "end_contact_forces_N": list(trace.end_contact_forces),
            # what kept F_cmd where it is: the thumb's slip signal in the steady window
            "steady_thumb_e_sx_median": float(np.median(a["e_sx"][window, 0])),
            "steady_thumb_e_bar_sx_median": float(np.median(a["e_bar_sx"][window]))}
    checks = [Check(f"{trace.label}: lifted, not dropped (world)", trace.held, _held_text(trace),
                    f"slid < {1e3 * HELD_SLIP_M:g} mm, every pad >= {HELD_CONTACT_N:g} N")
              for trace in traces]
    metrics: dict = {"per_mass": per_mass}
    if len(traces) >= 2:
        fit = linear_fit(masses, steady)
        peak_fit = linear_fit(masses, [p for p, _ in peaks])
        metrics["steady_fit"] = {"slope_N_per_kg": fit.slope, "intercept_N": fit.intercept, "r2": fit.r2}
        metrics["peak_fit"] = {"slope_N_per_kg": peak_fit.slope, "intercept_N": peak_fit.intercept,
                               "r2": peak_fit.r2}
        rising = bool(np.all(np.diff(np.array(steady)[np.argsort(masses)]) > 0.0))
        top = max(steady)
        checks += [
            Check("steady desired force rises with mass (Fig. 14)", rising and fit.slope > 0.0,
                  ", ".join(f"{1e3 * m:g} g: {s:.2f} N" for m, s in sorted(zip(masses, steady))),
                  "increasing in mass"),
            Check("steady desired force proportional to mass (Fig. 14)",
                  fit.r2 >= FIT_MIN_R2 and abs(fit.intercept) <= FIT_MAX_INTERCEPT_SHARE * top,
                  f"F = {fit.slope:.2f} N/kg * m {fit.intercept:+.3f} N, R^2 = {fit.r2:.3f}",
                  f"R^2 >= {FIT_MIN_R2:g}, |intercept| <= {100 * FIT_MAX_INTERCEPT_SHARE:g} % of {top:.2f} N"),
        ]
    return metrics, checks


def evaluate_cube(adaptive: LiftTrace, constant: LiftTrace) -> tuple[dict, list[Check]]:
    """Fig. 15: the slip-driven force holds the slippery cube; the constant force drops it."""
    need = minimum_holding_force(adaptive.mass, adaptive.friction, adaptive.shares)
    peak, when = peak_force(adaptive)
    metrics = {
        "mass_kg": adaptive.mass, "friction": adaptive.friction, "minimum_holding_N": need,
        "adaptive": {"controller": adaptive.controller, "peak_desired_N": peak, "peak_at_s": when,
                     "final_desired_N": float(adaptive.desired[-1]), "slid_mm": 1e3 * adaptive.slipped,
                     "held": adaptive.held},
        "constant": {"controller": constant.controller, "desired_N": float(np.mean(constant.desired)),
                     "slid_mm": 1e3 * constant.slipped, "held": constant.held},
    }
    checks = [
        Check(f"slippery cube held by {adaptive.controller} (Fig. 15)", adaptive.held,
              f"{_held_text(adaptive)}; F_cmd rose to {peak:.2f} N", f"held; needs >= {need:.2f} N"),
        Check(f"slippery cube dropped by the {constant.controller} comparison (Fig. 15)", not constant.held,
              _held_text(constant), "dropped (slid >= 5 mm or lost a pad)"),
    ]
    return metrics, checks


# -- figure -------------------------------------------------------------------------------
def plot(cylinders: list[LiftTrace], cube: tuple[LiftTrace, LiftTrace] | None, steady_from: float,
         path: Path, *, title: str = "", force_cap: float | None = None) -> Path:
    """Figs. 13-15 on one sheet: F_cmd over time per mass (13), steady and peak F_cmd against
    mass with the fit (14), the cube's F_cmd for both controllers (15) and how far each
    lifted the cube; a strip of the thumb's slip signal e_Sx under Fig. 13 (the paper's
    Fig. 12 shows it for 200 g)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13.0, 9.6))
    grid = fig.add_gridspec(3, 2, height_ratios=[2.2, 1.0, 2.2], hspace=0.42, wspace=0.22)
    ax13 = fig.add_subplot(grid[0, 0])
    ax12 = fig.add_subplot(grid[1, 0], sharex=ax13)
    ax14 = fig.add_subplot(grid[0:2, 1])
    ax15 = fig.add_subplot(grid[2, 0])
    axh = fig.add_subplot(grid[2, 1], sharex=ax15)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, max(1, len(cylinders))))

    for trace, colour in zip(sorted(cylinders, key=lambda t: t.mass), colours):
        a = trace.arrays()
        ax13.plot(a["t"], a["desired"], color=colour, lw=1.5, label=trace.label)
        ax13.plot(a["t"], a["thumb_force"], color=colour, lw=0.6, alpha=0.5)
        ax12.plot(a["t"], a["e_sx"][:, 0] if a["e_sx"].ndim == 2 else a["e_sx"], color=colour, lw=0.8)
    if cylinders:
        ref = cylinders[0]
        for axis in (ax13, ax12):
            axis.axvspan(ref.lift_start, ref.lift_end, color="0.93", zorder=0)
            axis.axvline(steady_from, color="0.4", ls=":", lw=0.9)
        ax13.text(steady_from, 0.93, " steady window", transform=ax13.get_xaxis_transform(), fontsize=8,
                  color="0.3")
    ax13.set_title("Fig. 13: desired grasp force F_CNTy^cmd (thick) and measured thumb force (thin)",
                   fontsize=10)
    ax13.set_ylabel("thumb force [N]")
    ax13.legend(loc="lower right", fontsize=8, ncol=2)
    ax12.set_yscale("symlog", linthresh=0.1)
    ax12.set_ylim(bottom=0.0)
    ax12.set_ylabel("thumb e_Sx (symlog)")
    ax12.set_xlabel("time [s] (shaded: the hand lifts 40 mm)")
    ax12.set_title("slip extractor, thumb (eq. 15; cf. Fig. 12)", fontsize=9)

    if cylinders:
        masses = np.array([t.mass for t in cylinders])
        steady = np.array([steady_force(t, steady_from) for t in cylinders])
        peaks = np.array([peak_force(t)[0] for t in cylinders])
        needed = np.array([minimum_holding_force(t.mass, t.friction, t.shares) for t in cylinders])
        ax14.plot(1e3 * masses, peaks, "^", color="C1", ms=8, label="maximum F_cmd")
        ax14.plot(1e3 * masses, steady, "o", color="C0", ms=8, label=f"steady F_cmd (t >= {steady_from:g} s)")
        ax14.plot(1e3 * masses, needed, "x", color="C3", ms=7, label="least force friction needs")
        if len(cylinders) >= 2:
            span = np.linspace(0.0, masses.max() * 1.1, 50)
            fit = linear_fit(masses, steady)
            ax14.plot(1e3 * span, fit(span), color="C0", lw=1.0,
                      label=f"fit: {fit.slope:.2f} N/kg x m {fit.intercept:+.3f} N, R^2 = {fit.r2:.3f}")
            peak_fit = linear_fit(masses, peaks)
            ax14.plot(1e3 * span, peak_fit(span), color="C1", lw=0.8, ls="--")
        ax14.set_xlim(0.0, 1e3 * masses.max() * 1.1)
        top = max(float(np.max(peaks)), force_cap or 0.0)
        ax14.set_ylim(0.0, 1.25 * top)
    if force_cap is not None:
        for axis in (ax13, ax14, ax15):
            axis.axhline(force_cap, color="0.5", ls="-.", lw=0.8)
        ax14.text(0.02, force_cap + 0.04 * (force_cap or 1.0), "F_cmd cap (Table I: thumb maximum)",
                  transform=ax14.get_yaxis_transform(), va="bottom", fontsize=8, color="0.4")
    ax14.set_title("Fig. 14: desired grasp force against object mass", fontsize=10)
    ax14.set_xlabel("object mass [g]")
    ax14.set_ylabel("thumb force [N]")
    ax14.legend(loc="lower right", fontsize=8)
    ax14.grid(True, alpha=0.3)

    if cube is not None:
        for trace, colour in zip(cube, ("C2", "C3")):
            a = trace.arrays()
            state = "held" if trace.held else "dropped"
            ax15.plot(a["t"], a["desired"], color=colour, lw=1.5, label=f"{trace.controller} ({state})")
            ax15.plot(a["t"], a["thumb_force"], color=colour, lw=0.6, alpha=0.5)
            axh.plot(a["t"], 1e3 * a["height"], color=colour, lw=1.5, label=f"cube, {trace.controller}")
        a = cube[0].arrays()
        axh.plot(a["t"], 1e3 * a["hand_height"], color="0.3", ls=":", lw=1.0, label="hand")
        need = minimum_holding_force(cube[0].mass, cube[0].friction, cube[0].shares)
        ax15.axhline(need, color="k", ls="--", lw=0.8, label=f"least force friction needs ({need:.2f} N)")
        for axis in (ax15, axh):
            axis.axvspan(cube[0].lift_start, cube[0].lift_end, color="0.93", zorder=0)
        ax15.set_title(f"Fig. 15: slippery cube ({1e3 * cube[0].mass:g} g, mu {cube[0].friction:g}): "
                       f"F_CNTy^cmd", fontsize=10)
    ax15.set_ylabel("thumb force [N]")
    ax15.set_xlabel("time [s]")
    ax15.legend(loc="center right", fontsize=8)
    axh.set_title("cube height (emulator world): held or dropped", fontsize=10)
    axh.set_ylabel("rise [mm]")
    axh.set_xlabel("time [s]")
    axh.legend(loc="center right", fontsize=8)
    for axis in (ax13, ax12, ax15, axh):
        axis.grid(True, alpha=0.3)
    fig.suptitle(title or "tactile-adaptive-grasp (third paper, Figs. 13-15)", fontsize=10.5)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
