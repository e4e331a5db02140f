"""Experiment 3: the first paper's table experiment at the minimum grasp force, and with margin.

The object (0.2 kg, mu 0.4) is held in cyclic synchronous torque with tau = 2 k2 F and the
table moves down 30 mm at the first paper's accelerations, 0.3 and 2.0 m/s^2 (through the
table driver's ``move_down``). The object's slip relative to the fingertips comes from the
world (ground truth no driver sees), marked at the start of the move.

Grasp forces, per finger:
- the minimum F_min = m g / (2 mu) (first paper, eq. 9): the drive takes torque in per-mille
  steps of its rated torque (0.02 N of grasp force each), so F_min itself is not a command;
  the step at or just below it is (0.995 F_min). Then 2 mu F <= m g: it must slip;
- 1.5 F_min: a margin; it must stay put: the fingertip pads' elastic shear (20 kN/m per pad:
  m g / 2 deflects each by 49 um) is all the object may move;
- the next step above F_min (1.003 F_min), to show how sharp the threshold is: the object
  leaves the table with the velocity it picked up while its weight moved onto the pads, and
  a 0.3 % margin brakes it only at 0.003 g, so it slips on but comes to rest, the further
  the faster the table went (the first paper: the needed force grows with the acceleration).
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
from handbus.rig_validation.session import emulated_rig

NAME = "slip_threshold"
ACCELERATIONS = (0.3, 2.0)          # m/s^2, first paper Figs. 4, 5, 8, 9
TABLE_DROP_M = 0.03
#: Recording after the table stopped, s.
AFTER_S = 0.5
#: Settling in CST before the table moves, s.
HOLD_S = 0.1
#: Slipped: more than this (m) relative to the fingertips, far beyond the pads' 49 um shear.
SLIP_MIN = 2e-3
#: Held: less than this (m), twice the pads' elastic shear under the weight.
HOLD_MAX = 1e-4
#: Come to rest: object speed at the end of the run below this (m/s).
REST_SPEED = 1e-3


@dataclass(frozen=True)
class ForceLevel:
    key: str
    label: str
    factor: float          # multiple of F_min asked for
    not_above: bool        # torque step at or below the request (else the nearest step)


LEVELS = (
    ForceLevel("minimum", "F_min (torque step at or below)", 1.0, True),
    ForceLevel("just_above", "F_min + one torque step", 1.0, False),
    ForceLevel("margin", "1.5 F_min", 1.5, False),
)


@dataclass
class SlipCase:
    level: ForceLevel
    acceleration: float
    grasp_force_n: float = math.nan
    min_force_n: float = math.nan
    t: list[float] = field(default_factory=list)
    slip_m: list[float] = field(default_factory=list)     # down positive, mean of both pads
    table_m: list[float] = field(default_factory=list)    # table driver position
    end_speed_m_s: float = math.nan

    @property
    def max_slip(self) -> float:
        return max(self.slip_m) if self.slip_m else math.nan


async def run_case(level: ForceLevel, acceleration: float, *, rig_path=None, period_s=None) -> SlipCase:
    case = SlipCase(level, acceleration)
    async with emulated_rig(rig_path, period_s=period_s) as session:
        rig, world = session.rig, session.world
        await session.prepare(gripper_mode=Mode.CYCLIC_SYNC_VELOCITY)
        case.min_force_n = world.min_grasp_force()
        request = level.factor * case.min_force_n
        # close at the force it will hold, so the switch to torque mode changes nothing
        await close_on_object(session, request)
        torque = await hold_with_torque(session, request, not_above=level.not_above)
        case.grasp_force_n = world.grasp_geometry().grasp_force_from_torque(torque)
        for _ in range(round(HOLD_S / session.period_s)):
            await rig.step()
        world.mark_slip_reference()
        t0 = session.time

        def cycle() -> None:
            slip = 0.5 * (world.object_slip("left")[1] + world.object_slip("right")[1])
            case.t.append(session.time - t0)
            case.slip_m.append(-float(slip))
            case.table_m.append(rig.table().position)

        cycle()
        move = asyncio.create_task(rig.table().move_down(acceleration, TABLE_DROP_M))
        while not move.done():
            await rig.step()
            cycle()
        await move
        for _ in range(round(AFTER_S / session.period_s)):
            await rig.step()
            cycle()
        case.end_speed_m_s = float(abs(world.object_velocity()[2]))  # the table stands still by now
    return case


async def measure(*, rig_path=None, period_s=None) -> list[SlipCase]:
    return [await run_case(level, a, rig_path=rig_path, period_s=period_s)
            for level in LEVELS for a in ACCELERATIONS]


def evaluate(cases: list[SlipCase]) -> tuple[list[Check], dict]:
    by = {(c.level.key, c.acceleration): c for c in cases}
    checks: list[Check] = []
    for a in ACCELERATIONS:
        low = by[("minimum", a)]
        checks.append(Check.above(
            f"F = {low.grasp_force_n / low.min_force_n:.3f} F_min, a = {a:g} m/s^2: slips",
            1000.0 * low.max_slip, 1000.0 * SLIP_MIN, "mm",
            why="2 mu F <= m g: friction cannot carry the weight"))
    for a in ACCELERATIONS:
        held = by[("margin", a)]
        checks.append(Check.at_most(
            f"F = {held.grasp_force_n / held.min_force_n:.3f} F_min, a = {a:g} m/s^2: stays put",
            1000.0 * held.max_slip, 1000.0 * HOLD_MAX, "mm",
            why="only the pads' elastic shear, 49 um at m g / 2 per pad"))
    slow, fast = by[("just_above", ACCELERATIONS[0])], by[("just_above", ACCELERATIONS[-1])]
    ratio = slow.grasp_force_n / slow.min_force_n
    checks.append(Check.above(
        f"F = {ratio:.3f} F_min: slip at {fast.acceleration:g} over slip at {slow.acceleration:g} m/s^2",
        fast.max_slip / slow.max_slip, 1.0, "x",
        why="first paper: the faster the table, the more force it takes"))
    for case in (slow, fast):
        checks.append(Check.at_most(
            f"F = {ratio:.3f} F_min, a = {case.acceleration:g} m/s^2: slip comes to rest (object speed at end)",
            1000.0 * case.end_speed_m_s, 1000.0 * REST_SPEED, "mm/s",
            why="2 mu F > m g: a margin of 0.3 % still brakes the slide"))
    numbers = {f"{c.level.key}@{c.acceleration:g}": {
        "grasp_force_N": c.grasp_force_n, "force_over_minimum": c.grasp_force_n / c.min_force_n,
        "max_slip_mm": 1000.0 * c.max_slip, "end_speed_mm_s": 1000.0 * c.end_speed_m_s,
        "table_travel_mm": 1000.0 * (c.table_m[0] - c.table_m[-1])} for c in cases}
    numbers["min_grasp_force_N"] = cases[0].min_force_n
    return checks, numbers


def plot(cases: list[SlipCase], directory: Path) -> Path:
    fig, axes = new_figure(1, len(ACCELERATIONS), size=(12.0, 5.5), sharey=True)
    colours = {"minimum": "C3", "just_above": "C1", "margin": "C2"}
    for ax, a in zip(np.atleast_1d(axes), ACCELERATIONS):
        table_ax = ax.twinx()
        for case in (c for c in cases if c.acceleration == a):
            ratio = case.grasp_force_n / case.min_force_n
            ax.plot(case.t, 1000.0 * np.maximum(np.asarray(case.slip_m), 1e-6), color=colours[case.level.key],
                    lw=1.5, label=f"{case.level.label}: F = {case.grasp_force_n:.3f} N ({ratio:.3f} F_min), "
                                  f"max {1000 * case.max_slip:.3g} mm")
        table = next(c for c in cases if c.acceleration == a)
        table_ax.plot(table.t, 1000.0 * (np.asarray(table.table_m) - table.table_m[0]), color="0.4", ls=":",
                      lw=1.2, label="table position (driver)")
        table_ax.set_ylabel("table [mm]")
        ax.axhline(1000 * SLIP_MIN, color="C3", ls="--", lw=0.8, label=f"slipped: > {1000 * SLIP_MIN:g} mm")
        ax.axhline(1000 * HOLD_MAX, color="C2", ls="--", lw=0.8, label=f"held: < {1000 * HOLD_MAX:g} mm")
        ax.set_yscale("log")
        ax.set_ylim(1e-3, 100)
        ax.set_xlabel("time from the start of the table move [s]")
        ax.set_title(f"table moved down {1000 * TABLE_DROP_M:g} mm at a = {a:g} m/s^2")
        lines, labels = ax.get_legend_handles_labels()
        extra = table_ax.get_legend_handles_labels()
        ax.legend(lines + extra[0], labels + extra[1], loc="lower right", fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("object slip down the fingertips [mm] (world, mean of both pads)")
    fig.suptitle(f"First paper's slip experiment through the drivers: F_min = m g / (2 mu) = "
                 f"{cases[0].min_force_n:.4f} N per finger, CST torque 2 k2 F")
    return save(fig, directory, f"{NAME}.png")


def run(out_dir: Path | str, *, rig_path=None, period_s: float | None = None) -> ExperimentResult:
    """Experiment 3, end to end: six cases, checks, ``out_dir/slip_threshold.png``."""
    cases = asyncio.run(measure(rig_path=rig_path, period_s=period_s))
    checks, numbers = evaluate(cases)
    result = ExperimentResult(NAME, "Slip at the minimum grasp force, none with margin (table at 0.3 and 2.0 m/s^2)",
                              checks=checks, numbers=numbers)
    result.notes.append(
        "F_min itself cannot be commanded: CST torque is per mille of the 8 mN*m rated torque, "
        "0.02 N of grasp force per step; the steps just below and just above it are run")
    result.figures.append(plot(cases, Path(out_dir)))
    return result
