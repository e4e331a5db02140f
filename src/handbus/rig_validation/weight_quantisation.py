"""Experiment 2: the held object's weight felt as friction on the F/T boards, and Fx's resolution.

First paper, eq. 9: held by two fingers, m g = f1 + f2 (f the friction force at each
fingertip, the F/T boards' Fx). The F/T boards are tared with the fingers open, the fingers
close and hold the object with twice the minimum grasp force (CST, tau = 2 k2 F), the table
moves down 2 cm so the object hangs in the fingers, and every F/T sample of the hanging
phase is kept (one per SYNC, through the driver's listener).

Resolution (DESIGN.md: "25 N / 4096 = 0.0061 N"): the host converts counts with
Fx = sum_j K[0, j] c_j - b with K = matrix * lsb / gain. Between any two samples in which
gauges 1..5 read the same counts (consecutive or not), Fx can only change by K[0, 0] times a whole number of
gauge-0 counts: matrix[0, 0] lsb / gain = 10 N/V * (5 V / 4096) / 2 = 25/4096 N. That is
checked exactly (to 1e-9 N) on every such pair, with the quantum computed from the board's
calibration file and the gain registers the driver read, and on the histogram of all Fx
samples: they fall on discrete levels one quantum apart, each level smeared only by the
small cross-talk terms K[0, j>0] of the other gauges.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.protocol.cia402 import Mode
from handbus.rig_validation.figures import new_figure, save
from handbus.rig_validation.grasp import close_on_object, hold_with_torque
from handbus.rig_validation.results import Check, ExperimentResult
from handbus.rig_validation.session import Session, emulated_rig

NAME = "weight_quantisation"
BOARDS = ("ft_left", "ft_right")
#: Grasp force per finger, multiple of the minimum m g / (2 mu): a safe margin.
FORCE_MARGIN = 2.0
#: Table travel and acceleration that take the table away from under the object.
TABLE_DROP_M = 0.02
TABLE_ACCELERATION = 0.3
#: Let the hanging object settle, then record, s.
SETTLE_S = 0.2
RECORD_S = 0.8
#: The friction sum must equal m g within this (the first paper's "weight felt").
WEIGHT_TOLERANCE = 0.03
#: Designed resolution of Fx: 25 N full scale over the 12-bit ADC (DESIGN.md).
DESIGN_QUANTUM = 25.0 / 4096.0
#: ΔFx of a gauge-0 change must be a whole number of quanta to this (N): float rounding only.
EXACT_TOLERANCE = 1e-9
#: Pairs with a real gauge-0 step (k != 0) needed for the quantisation check to mean something.
MIN_STEPS = 10


@dataclass
class BoardRecord:
    counts: list[tuple[int, ...]] = field(default_factory=list)
    fx: list[float] = field(default_factory=list)
    sequence: list[int] = field(default_factory=list)


@dataclass
class WeightTrace:
    t: list[float] = field(default_factory=list)
    fx_left: list[float] = field(default_factory=list)
    fx_right: list[float] = field(default_factory=list)
    table_z: list[float] = field(default_factory=list)
    hang_start: float = math.nan
    boards: dict[str, BoardRecord] = field(default_factory=lambda: {b: BoardRecord() for b in BOARDS})
    quantum: dict[str, float] = field(default_factory=dict)
    mass_kg: float = math.nan
    gravity: float = math.nan
    grasp_force_n: float = math.nan
    object_drop_m: float = math.nan


def _quantum(session: Session, board: str) -> float:
    """Fx change of one gauge-0 count: matrix[0, 0] * lsb / gain, from the driver's own
    calibration file and the gain register it read from the board."""
    ft = session.rig.ft(board)
    cal = ft.calibration
    gain = ft.gain_registers[0] / 100.0
    return float(cal.matrix[0, 0] * cal.lsb_volts / gain)


async def measure(*, rig_path=None, period_s=None) -> WeightTrace:
    trace = WeightTrace()
    async with emulated_rig(rig_path, period_s=period_s) as session:
        rig, world = session.rig, session.world
        trace.mass_kg = world.object_mass
        trace.gravity = float(np.linalg.norm(world.model.opt.gravity))
        await session.prepare(gripper_mode=Mode.CYCLIC_SYNC_VELOCITY)
        force = FORCE_MARGIN * world.min_grasp_force()

        def cycle() -> None:
            left, right = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
            trace.t.append(session.time)
            trace.fx_left.append(float(left.wrench[0]))
            trace.fx_right.append(float(right.wrench[0]))
            trace.table_z.append(rig.table().position)

        await close_on_object(session, force, on_cycle=cycle)
        torque = await hold_with_torque(session, force)
        trace.grasp_force_n = world.grasp_geometry().grasp_force_from_torque(torque)
        start_z = world.object_position()[2]
        move = asyncio.create_task(rig.table().move_down(TABLE_ACCELERATION, TABLE_DROP_M))
        while not move.done():
            await rig.step()
            cycle()
        await move
        for _ in range(round(SETTLE_S / session.period_s)):
            await rig.step()
            cycle()
        trace.hang_start = session.time
        trace.quantum = {b: _quantum(session, b) for b in BOARDS}

        def keep(board: str):
            record = trace.boards[board]

            def on_sample(sample) -> None:
                record.counts.append(tuple(int(c) for c in sample.counts))
                record.fx.append(float(sample.wrench[0]))
                record.sequence.append(int(sample.sequence))
            return on_sample

        listeners = {b: rig.ft(b).add_listener(keep(b)) for b in BOARDS}
        try:
            for _ in range(round(RECORD_S / session.period_s)):
                await rig.step()
                cycle()
        finally:
            for board, listener in listeners.items():
                rig.ft(board).remove_listener(listener)
        trace.object_drop_m = float(start_z - world.object_position()[2])
    return trace


def quantisation_pairs(record: BoardRecord, quantum: float) -> tuple[np.ndarray, np.ndarray]:
    """Every sample paired with the first sample whose gauges 1..5 read the very same counts
    (consecutive or not): (ΔFx in whole quanta k, residual ΔFx - k * quantum in N)."""
    counts = np.asarray(record.counts, dtype=np.int64)
    fx = np.asarray(record.fx)
    first: dict[tuple[int, ...], int] = {}
    k, residual = [], []
    for i, row in enumerate(counts):
        key = tuple(row[1:].tolist())
        j = first.setdefault(key, i)
        if j != i:
            dfx = fx[i] - fx[j]
            steps = round(dfx / quantum)
            k.append(steps)
            residual.append(dfx - steps * quantum)
    return np.asarray(k, dtype=float), np.asarray(residual, dtype=float)


def levels(fx: np.ndarray, quantum: float) -> list[tuple[float, float, int]]:
    """The discrete levels of a histogram of Fx: runs of sorted values with gaps < quantum/2.
    Returns (centre, width, samples) per level."""
    values = np.sort(np.asarray(fx))
    breaks = np.flatnonzero(np.diff(values) > quantum / 2.0) + 1
    return [(float(np.mean(g)), float(g[-1] - g[0]), len(g)) for g in np.split(values, breaks)]


def evaluate(trace: WeightTrace) -> tuple[list[Check], dict]:
    mg = trace.mass_kg * trace.gravity
    friction = np.asarray(trace.boards["ft_left"].fx) + np.asarray(trace.boards["ft_right"].fx)
    f_mean = float(np.mean(friction))
    checks = [
        Check.at_most("friction f = Fx_left + Fx_right vs m g while hanging (mean)",
                      100.0 * abs(f_mean - mg) / mg, 100.0 * WEIGHT_TOLERANCE, "% of m g",
                      why="first paper eq. 9: m g = f1 + f2"),
    ]
    numbers: dict = {"m_g_N": mg, "friction_mean_N": f_mean, "friction_std_N": float(np.std(friction)),
                     "grasp_force_per_finger_N": trace.grasp_force_n,
                     "object_drop_while_table_left_m": trace.object_drop_m}
    for board in BOARDS:
        q = trace.quantum[board]
        record = trace.boards[board]
        k, residual = quantisation_pairs(record, q)
        steps = int(np.count_nonzero(k))
        lv = levels(np.asarray(record.fx), q)
        centres = np.array([c for c, _, _ in lv])
        spacing = np.diff(centres) / q
        spacing_error = float(np.max(np.abs(spacing - np.rint(spacing)))) if len(lv) > 1 else math.nan
        widest = max(w for _, w, _ in lv)
        sequence_gaps = int(np.count_nonzero(np.diff(record.sequence) % 256 != 1))
        checks += [
            Check.at_most(f"{board}: one gauge-0 count in Fx = matrix[0,0] lsb/gain vs 25/4096 N",
                          abs(q - DESIGN_QUANTUM), 1e-12, "N",
                          why=f"{q:.7f} N from the calibration file and the board's gain register"),
            Check.at_least(f"{board}: sample pairs with gauges 1-5 identical and a gauge-0 step",
                           steps, MIN_STEPS, "pairs", why="the quantisation check needs real steps"),
            Check.at_most(f"{board}: |ΔFx - k*0.0061 N| over those pairs",
                          float(np.max(np.abs(residual))) if len(residual) else math.inf,
                          EXACT_TOLERANCE, "N", why="Fx moves in whole counts of gauge 0 only"),
            Check.at_least(f"{board}: discrete Fx levels in the histogram", len(lv), 2, "levels",
                           why="a quantised signal with noise spans several levels"),
            Check.at_most(f"{board}: level spacing off a whole number of quanta",
                          spacing_error, 0.1, "quanta", why="levels sit one 25/4096 N count apart"),
            Check.at_most(f"{board}: widest level (cross-talk of gauges 1-5)", widest / q, 0.25, "quanta",
                          why="K[0, j>0] * a few counts is far below one quantum"),
            Check.at_most(f"{board}: samples lost in the hanging phase (sequence gaps)",
                          sequence_gaps, 0, "gaps", why="one sample per SYNC, every one kept"),
        ]
        numbers[board] = {"quantum_N": q, "samples": len(record.fx), "pairs_checked": len(k),
                          "pairs_with_gauge0_step": steps,
                          "max_residual_N": float(np.max(np.abs(residual))) if len(residual) else None,
                          "levels": [{"centre_N": c, "width_N": w, "samples": n} for c, w, n in lv]}
    return checks, numbers


def plot(trace: WeightTrace, directory: Path) -> Path:
    """Both boards visible in every panel (they carry half the weight each and read within
    a count of each other, so drawn the same way one hid the other): the right board dashed
    over the left one's wider line, the zoom with each board on its own level, the
    histogram's bars side by side."""
    fig = new_figure(1, 1, size=(10.0, 8.0))[0]
    fig.clear()
    grid = fig.add_gridspec(2, 2, height_ratios=[1.0, 1.0])
    ax_all = fig.add_subplot(grid[0, :])
    ax_zoom = fig.add_subplot(grid[1, 0])
    ax_hist = fig.add_subplot(grid[1, 1])
    mg = trace.mass_kg * trace.gravity
    t = np.asarray(trace.t)
    fl, fr = np.asarray(trace.fx_left), np.asarray(trace.fx_right)
    ax_all.plot(t, fl + fr, color="k", lw=1.0, label="f = Fx left + Fx right (drivers)")
    ax_all.plot(t, fl, color="C0", lw=2.6, alpha=0.7, label="Fx left")
    ax_all.plot(t, fr, color="C1", lw=1.0, ls="--", label="Fx right (dashed: on top of Fx left)")
    ax_all.axhline(mg, color="C3", ls="--", lw=1.0, label=f"m g = {mg:.4f} N")
    ax_all.axhspan(mg * (1 - WEIGHT_TOLERANCE), mg * (1 + WEIGHT_TOLERANCE), color="C3", alpha=0.1,
                   label=f"m g ± {100 * WEIGHT_TOLERANCE:g} %")
    ax_all.axvspan(trace.hang_start, t[-1], color="0.92", zorder=0, label="recorded: object hanging")
    ax_z = ax_all.twinx()
    ax_z.plot(t, 1000.0 * np.asarray(trace.table_z), color="C2", lw=1.0, ls=":", label="table position")
    ax_z.set_ylabel("table [mm]", color="C2")
    ax_all.set_xlabel("simulated time [s]")
    ax_all.set_ylabel("friction force [N]")
    ax_all.set_title("Weight felt as friction: tared open, closed at 2x the minimum force, table moved 20 mm down")
    handles = ax_all.get_legend_handles_labels()
    extra = ax_z.get_legend_handles_labels()
    ax_all.legend(handles[0] + extra[0], handles[1] + extra[1], loc="center left", fontsize=8)

    q = trace.quantum["ft_left"]
    dt = t[1] - t[0]
    shift = {"ft_left": 0.0, "ft_right": -4.0}        # counts: each board on its own level
    lo = hi = 0.0
    for board, colour in (("ft_left", "C0"), ("ft_right", "C1")):
        fx = np.asarray(trace.boards[board].fx)
        n = min(len(fx), 150)
        ts = trace.hang_start + np.arange(n) * dt
        base = np.median(fx)
        counts = (fx[:n] - base) / trace.quantum[board] + shift[board]
        ax_zoom.step(ts, counts, where="post", color=colour, lw=1.0)
        ax_zoom.text(ts[-1], shift[board] + 0.35, f"{board} - {base:.4f} N", color=colour, ha="right", fontsize=8)
        lo, hi = min(lo, counts.min()), max(hi, counts.max())
    ax_zoom.set_yticks(np.arange(np.floor(lo) - 1, np.ceil(hi) + 2))
    ax_zoom.set_ylim(np.floor(lo) - 1, np.ceil(hi) + 1.5)
    ax_zoom.set_xlabel("simulated time [s]")
    ax_zoom.set_ylabel(f"Fx - median  [counts of {q * 1000:.4f} mN]")
    ax_zoom.set_title("Fx of both boards, zoomed: whole counts of gauge 0\n(ft_right drawn 4 counts lower)",
                      fontsize=10)

    n_samples = len(trace.boards["ft_left"].fx)
    for board, colour, side in (("ft_left", "C0", -0.15), ("ft_right", "C1", 0.15)):
        values = np.asarray(trace.boards[board].fx)
        offset = np.median(values)
        # nearest whole count: Fx also carries the other gauges' small cross terms (matrix row)
        levels, counts = np.unique(np.round((values - offset) / trace.quantum[board]), return_counts=True)
        ax_hist.bar(levels + side, counts, width=0.28, color=colour, label=f"{board} (median {offset:.4f} N)")
    ax_hist.set_xlabel(f"Fx - median  [quanta of 25/4096 N = {q * 1000:.4f} mN]")
    ax_hist.set_ylabel("samples")
    ax_hist.set_xticks(np.arange(np.min(ax_hist.get_xlim()) // 1, np.max(ax_hist.get_xlim()) // 1 + 1))
    ax_hist.set_title(f"Histogram of {n_samples} samples per board: discrete levels\n(nearest whole count; "
                      f"the boards' bars side by side)", fontsize=10)
    ax_hist.legend(fontsize=8)
    return save(fig, directory, f"{NAME}.png")


def run(out_dir: Path | str, *, rig_path=None, period_s: float | None = None) -> ExperimentResult:
    """Experiment 2, end to end: measure, check, draw ``out_dir/weight_quantisation.png``."""
    trace = asyncio.run(measure(rig_path=rig_path, period_s=period_s))
    checks, numbers = evaluate(trace)
    result = ExperimentResult(NAME, "Weight felt as friction (f = m g) and 25/4096 N quantisation of Fx",
                              checks=checks, numbers=numbers)
    result.figures.append(plot(trace, Path(out_dir)))
    return result
