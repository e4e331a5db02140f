"""The figure of `handctl compare`: one panel per metric, one column of points per controller.

(a) drops; (b) peak grasp force over the minimum, (c) holding force over the minimum with
the humans' 1.1-1.4 band (fifth paper), (d) slip distance, (e) reaction time, each point an
object (x: dropped, o: held) over the box of all of them (a column without values says why);
(f) the grasp force of every controller on the first object against time, with its minimum
and the disturbance.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from handbus.experiments.grasp_scenario import CaseTrace, Timeline

HUMAN_BAND = (1.1, 1.4)


def _column(ax, x: float, values: list[float], dropped: list[bool], colour: str, rng: np.random.Generator,
            empty: str) -> None:
    values = np.asarray(values, dtype=float)
    dropped = np.asarray(dropped, dtype=bool)
    ok = np.isfinite(values)
    if not ok.any():
        from matplotlib.transforms import blended_transform_factory
        ax.text(x, 0.5, empty, transform=blended_transform_factory(ax.transData, ax.transAxes), ha="center",
                va="center", rotation=90, color=colour, fontsize=9)
        return
    if ok.sum() >= 2:
        ax.boxplot(values[ok], positions=[x], widths=0.5, showfliers=False, manage_ticks=False,
                   medianprops={"color": colour, "lw": 2}, boxprops={"color": "0.5"}, whiskerprops={"color": "0.5"},
                   capprops={"color": "0.5"})
    jitter = rng.uniform(-0.15, 0.15, size=len(values))
    held = ok & ~dropped
    ax.scatter(x + jitter[held], values[held], s=22, color=colour, marker="o", zorder=3)
    ax.scatter(x + jitter[ok & dropped], values[ok & dropped], s=30, color=colour, marker="x", zorder=3)


def plot(document: dict, traces: dict[str, CaseTrace], timeline: Timeline, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    names = [c["name"] for c in document["controllers"]]
    colours = {n: f"C{i}" for i, n in enumerate(names)}
    rows = {n: [r for r in document["results"][n] if r.get("error") is None] for n in names}
    xs = np.arange(len(names))
    rng = np.random.default_rng(0)        # the jitter: the same figure for the same numbers
    fig, axes = plt.subplots(2, 3, figsize=(16.5, 9.5))
    ax = axes[0, 0]
    drops = [sum(r["dropped"] for r in rows[n]) for n in names]
    finished = [len(rows[n]) for n in names]
    ax.bar(xs, finished, color="0.88", label="objects")
    ax.bar(xs, drops, color=[colours[n] for n in names])
    for x, d, f in zip(xs, drops, finished):
        ax.text(x, d + 0.05 * max(finished), f"{d}/{f}", ha="center", fontsize=9)
    ax.set_ylim(0, 1.15 * max(finished + [1]))       # room for the counts above the bars
    ax.set_ylabel("objects")
    ax.set_title("(a) drops (grey: objects run, coloured: dropped)")

    def metric(ax, key: str, title: str, ylabel: str, scale: float = 1.0, only_held: bool = False,
               empty: str = "no values") -> None:
        for x, n in zip(xs, names):
            rs = [r for r in rows[n] if not (only_held and r["dropped"])]
            values = [math.nan if r.get(key) is None else scale * r[key] for r in rs]
            _column(ax, x, values, [r["dropped"] for r in rs], colours[n], rng, empty)
        ax.set_title(title)
        ax.set_ylabel(ylabel)

    metric(axes[0, 1], "peak_over_min", "(b) peak grasp force / minimum", "F_peak / F_min")
    axes[0, 1].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[0, 1].axhspan(*HUMAN_BAND, color="C2", alpha=0.12, label="humans 1.1-1.4 (fifth paper)")
    axes[0, 1].legend(loc="best", fontsize=8)
    metric(axes[0, 2], "hold_over_min", "(c) holding force / minimum (held objects)", "F_hold / F_min",
           only_held=True, empty="held none")
    axes[0, 2].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[0, 2].axhspan(*HUMAN_BAND, color="C2", alpha=0.12, label="humans 1.1-1.4")
    axes[0, 2].legend(loc="best", fontsize=8)
    metric(axes[1, 0], "slip_mm", "(d) slip down the fingertips (world)", "slip [mm]")
    axes[1, 0].set_yscale("log")
    axes[1, 0].axhline(1e3 * timeline.table_distance_m, color="k", lw=0.8, ls=":", label="table travel")
    axes[1, 0].legend(loc="best", fontsize=8)
    metric(axes[1, 1], "reaction_s", "(e) slip onset to force increase", "reaction [ms]", scale=1e3,
           empty="never slid, or force never rose")
    axes[1, 1].axhline(0.0, color="k", lw=0.8, ls=":")
    for ax in (axes[0, 0], axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 1]):
        ax.set_xticks(xs, names)
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.grid(True, axis="y", alpha=0.3)
    marker_legend = [Line2D([], [], marker="o", color="0.3", ls="", label="held"),
                     Line2D([], [], marker="x", color="0.3", ls="", label="dropped")]
    axes[1, 1].legend(handles=marker_legend, loc="best", fontsize=8)

    ax = axes[1, 2]
    first = document["cases"][0] if document["cases"] else None
    for n in names:
        trace = traces.get(n)
        if trace is not None:
            ax.plot(trace.array("t"), trace.array("force"), color=colours[n], lw=1.2, label=n)
    if first is not None:
        ax.axhline(first["min_force_N"], color="k", ls="--", lw=0.9, label="F_min")
        ax.axvspan(0.0, math.sqrt(2 * timeline.table_distance_m / first["table_acceleration_m_s2"]), color="0.92",
                   zorder=0, label="table moving (about)")
        end = timeline.disturbance_at_s + (timeline.pulse_s if first["disturbance"] == "pulse" else
                                           timeline.end_s - timeline.disturbance_at_s)
        ax.axvspan(timeline.disturbance_at_s, end, color="C3", alpha=0.1, zorder=0,
                   label="pulse" if first["disturbance"] == "pulse" else "added weight")
        ax.set_title(f"(f) object 1: m = {first['mass_kg']:.3f} kg, mu = {first['friction']:.2f}, "
                     f"a = {first['table_acceleration_m_s2']:.2f} m/s^2", fontsize=10)
    ax.set_xlabel("time from the table start [s]")
    ax.set_ylabel("grasp force per finger [N] (world)")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"handctl compare: {len(names)} grasp controllers on {document['objects']} seeded objects "
                 f"(seed {document['seed']}), emulated reference rig, lock-step")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
