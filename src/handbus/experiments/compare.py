"""`handctl compare`: every paper's grasp controller on the same seeded objects, one table.

None of the papers compared itself with the others; this does. Each contender
(grasp_contenders.py: eq12-pi, tactile, grasp-pid, flc) runs on every case of
``sample_cases(objects, seed)`` (grasp_scenario.py: mass, friction, table acceleration, a
force pulse or an added weight during the hold), each case on a fresh emulated reference
rig (rigs/reference.toml, lock-step: the numbers do not depend on the machine's load), with
the same timeline for all. The metrics, all measured on the emulator's world (ground truth
the controllers never see), are defined in grasp_scenario.py:

- drops: how many objects the fingers no longer carry at the end (back on the table, slid
  out, or still sliding);
- peak force over the minimum: the largest grasp force per finger after the table starts,
  over (m g + added weight) / (2 mu); and the holding force over it (the fifth paper:
  humans hold at 1.1-1.4 of the minimum);
- slip distance: how far the object slid down the fingertips (mm);
- reaction time: from the slip onset to the force increase (ms; negative: the force rose
  before the object slid).

Fair comparison: the same objects, seed and timeline for all, every contender with its own
paper's parameters and wiring (grasp_contenders.py): each closes the fingers as its
experiment does and starts from its own initial force (eq12-pi Fi = 1 N, tactile 0.3 N,
grasp-pid 4.5 N, flc 2 N from FLC1). Only eq12-pi is told anything about the object (its
mu, which eq. 12 needs); the others know only what their sensors say.

Writes ``compare.json`` (every case, every contender's metrics, a summary per contender)
and ``compare.png`` (compare_plot.py) to the output directory.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

from handbus.errors import HandbusError
from handbus.experiments import runner
from handbus.experiments.drop_reason import drop_reason, short
from handbus.experiments.grasp_contenders import CONTENDERS
from handbus.experiments.grasp_scenario import (AT_REST_M_S, FORCE_RISE_N, HOLD_WINDOW_S, SLIP_ONSET_MARGIN_M,
                                                    CaseTrace, Contender, GraspCase, Timeline, case_metrics,
                                                    run_case, sample_cases)

#: Most objects one run may ask for (each costs ~6 s of wall time per controller).
MAX_OBJECTS = 200
#: Tries per run. Lock-step makes the physics independent of the machine's load, but the
#: host's heartbeat supervision runs on wall-clock timers (0.5 s): on two shared, busy cores
#: a stalled emulator thread can trip it (2 of 32 runs at a load average of 15). A
#: controller's own failure repeats identically, so another try only rescues such stalls.
RUN_ATTEMPTS = 3
DEFAULT_OBJECTS = 8
DEFAULT_SEED = 1

METRIC_DEFINITIONS = {
    "drop_reason": "why a dropped object was dropped: lost contact, force limit, too little force or slip "
                   "(experiments/drop_reason.py)",
    "dropped": f"at the end the object stands on the table again, has left the pads, or still slides "
               f"(> {1e3 * AT_REST_M_S:g} mm/s) (world)",
    "min_force_N": "(m g + added weight) / (2 mu): the least grasp force per finger that holds it hanging",
    "peak_over_min": "largest grasp force per finger (mean of both pads' normal forces, world) from the table "
                     "start to the end, over min_force_N",
    "hold_over_min": f"mean grasp force over the last {HOLD_WINDOW_S:g} s over min_force_N (held objects; "
                     f"humans 1.1-1.4, fifth paper)",
    "slip_mm": "largest slip of the object down the fingertips from the table start (world; includes the "
               "pads' elastic shear)",
    "reaction_s": f"slip onset (slip {1e6 * SLIP_ONSET_MARGIN_M:g} um beyond the pads' elastic shear under the "
                  f"load) to the grasp force {FORCE_RISE_N:g} N above its level before the phase (table or "
                  f"disturbance) the onset fell in; negative: the force rose first",
    "beyond_ceiling": "min_force_N is above the most force per finger the controller can ask for (its law's cap "
                      "or its one set force: the controller's force_ceiling_N); such a drop is marked DROP>cap",
}


def resolve_contenders(names: str | Sequence[str] | None) -> list[Contender]:
    """The contenders named (comma-separated text or a list; None: all, in their order);
    ValueError naming the unknown ones and the known ones."""
    if names is None:
        return list(CONTENDERS.values())
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",")]
    if not names or any(not n for n in names):
        raise ValueError(f"--controllers: give comma-separated names without empty entries; "
                         f"known: {', '.join(CONTENDERS)}")
    unknown = [n for n in names if n not in CONTENDERS]
    if unknown:
        raise ValueError(f"--controllers: unknown controller(s) {', '.join(unknown)}; known: {', '.join(CONTENDERS)}")
    duplicated = sorted({n for n in names if list(names).count(n) > 1})
    if duplicated:
        raise ValueError(f"--controllers: {', '.join(duplicated)} named twice: name each once")
    return [CONTENDERS[n] for n in names]


def check_objects(count) -> int:
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_OBJECTS:
        raise ValueError(f"--objects must be a whole number from 1 to {MAX_OBJECTS}, got {count!r}")
    return count


# -- the run -------------------------------------------------------------------------------
@dataclass
class CompareOutcome:
    document: dict                      # what compare.json holds
    traces: dict[str, CaseTrace]        # the first case's trace per contender (for the figure)
    json_path: Path
    figure: Path | None
    wall_s: float
    simulated_s: float


def _median(values: list[float]) -> float | None:
    return round(statistics.median(values), 4) if values else None


def _range(values: list[float]) -> list[float] | None:
    return [round(min(values), 4), round(max(values), 4)] if values else None


def beyond_ceiling(contender: Contender, case: GraspCase) -> bool:
    """The object needs more force per finger than the contender can ask for (its
    force_ceiling_N): a drop then says nothing about what it senses."""
    return contender.force_ceiling_N is not None and case.min_force_N > contender.force_ceiling_N


def _count(names) -> dict[str, int]:
    counts: dict[str, int] = {}
    for name in names:
        counts[name or "?"] = counts.get(name or "?", 0) + 1
    return counts


def summarise(rows: list[dict]) -> dict:
    """One contender's rows (metrics or errors) -> its summary over the cases it finished."""
    done = [r for r in rows if r.get("error") is None]
    held = [r for r in done if not r["dropped"]]
    finite = lambda key, rs: [r[key] for r in rs if r.get(key) is not None]   # noqa: E731
    reactions = finite("reaction_s", done)
    return {
        "objects": len(rows),
        "finished": len(done),
        "errors": len(rows) - len(done),
        "drops": sum(r["dropped"] for r in done),
        "drops_beyond_ceiling": sum(r["dropped"] and bool(r.get("beyond_ceiling")) for r in done),
        "drop_reasons": _count(short(r.get("drop_reason")) for r in done if r["dropped"]),
        "peak_over_min_median": _median(finite("peak_over_min", done)),
        "peak_over_min_range": _range(finite("peak_over_min", done)),
        "hold_over_min_median": _median(finite("hold_over_min", held)),
        "hold_over_min_range": _range(finite("hold_over_min", held)),
        "held_in_human_band": sum(1.1 <= r["hold_over_min"] <= 1.4 for r in held),
        "slip_mm_median": _median(finite("slip_mm", done)),
        "slip_mm_range": _range(finite("slip_mm", done)),
        "reaction_ms_median": None if not reactions else round(1e3 * statistics.median(reactions), 2),
        "reaction_ms_range": None if not reactions else [round(1e3 * min(reactions), 2),
                                                         round(1e3 * max(reactions), 2)],
        "slipped": len(reactions),
    }


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


async def run_compare(cases: Sequence[GraspCase], contenders: Sequence[Contender], out_dir: Path | str, *,
                      seed: int | None = None, timeline: Timeline = Timeline(), open_rig=None,
                      progress: Callable[[str, float], None] = lambda phase, fraction: None,
                      figure: bool = True, attempts: int = RUN_ATTEMPTS) -> CompareOutcome:
    """Every contender on every case; writes compare.json (and compare.png). ``open_rig``:
    runner.open_rig (looked up at the call) unless given. A run that cannot finish (the rig
    failed: a fault, a lost heartbeat) is tried again up to ``attempts`` times in all; in
    lock-step a retry gives the same numbers, and the row records how many it took."""
    open_rig = open_rig if open_rig is not None else runner.open_rig
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict]] = {c.name: [] for c in contenders}
    traces: dict[str, CaseTrace] = {}
    runs = len(cases) * len(contenders)
    started = time.perf_counter()
    simulated = 0.0
    for i, case in enumerate(cases):
        for j, contender in enumerate(contenders):
            k = i * len(contenders) + j

            def report(phase: str, fraction: float, k=k, case=case, contender=contender) -> None:
                progress(f"object {case.index + 1}/{len(cases)} {contender.name}: {phase}", (k + fraction) / runs)

            run_started = time.perf_counter()
            row: dict = {"case": case.index}
            for attempt in range(1, attempts + 1):
                try:
                    trace = await run_case(open_rig, contender, case, timeline, progress=report)
                except HandbusError as exc:       # this run could not finish: say why, carry on
                    row.update(error=str(exc), attempts=attempt)
                else:
                    metrics = case_metrics(trace, timeline)
                    row.update(metrics, drop_reason=drop_reason(trace, metrics), error=None,
                               simulated_s=round(trace.simulated_s, 3), attempts=attempt,
                               beyond_ceiling=beyond_ceiling(contender, case))
                    simulated += trace.simulated_s
                    if i == 0:
                        traces[contender.name] = trace
                    break
            row["wall_s"] = round(time.perf_counter() - run_started, 2)
            results[contender.name].append(row)
    progress("drawing the figure", 1.0)
    wall = time.perf_counter() - started
    document = {
        "command": "compare",
        "seed": seed,
        "objects": len(cases),
        "clock": "lock-step",
        "rig": str(runner.REFERENCE_RIG.name),
        "timeline": asdict(timeline),
        "controllers": [{"name": c.name, "paper": c.paper, "summary": c.summary, "parameters": c.parameters,
                         "force_ceiling_N": c.force_ceiling_N} for c in contenders],
        "metric_definitions": METRIC_DEFINITIONS,
        "cases": [c.as_dict() for c in cases],
        "results": results,
        "summary": {name: summarise(rows) for name, rows in results.items()},
        "wall_s": round(wall, 1),
        "simulated_s": round(simulated, 2),
        "figure": None,
    }
    figure_path = None
    if figure:
        from handbus.experiments.compare_plot import plot
        figure_path = plot(document, traces, timeline, out_dir / "compare.png")
        document["figure"] = figure_path.name
    json_path = out_dir / "compare.json"
    json_path.write_text(json.dumps(_jsonable(document), indent=1) + "\n")
    return CompareOutcome(document, traces, json_path, figure_path, wall, simulated)


def prepare_request(objects, seed, controllers) -> tuple[list[GraspCase], list[Contender]]:
    """The cases and contenders of a request, or ValueError saying what to fix (before anything moves)."""
    count = check_objects(objects)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be a whole number >= 0, got {seed!r}")
    contenders = resolve_contenders(controllers)
    return sample_cases(count, seed), contenders


# -- the table -----------------------------------------------------------------------------
def _fmt(value, spec: str = ".2f", scale: float = 1.0) -> str:
    return "-" if value is None else format(value * scale, spec)


def _fmt_range(median, rng, spec: str = ".2f") -> str:
    if median is None:
        return "-"
    return f"{format(median, spec)} ({format(rng[0], spec)}..{format(rng[1], spec)})"


def objects_table(document: dict) -> str:
    """One line per object: the case, then per contender held/DROP and peak F / F_min."""
    names = [c["name"] for c in document["controllers"]]
    head = ["#", "mass kg", "mu", "a m/s^2", "disturbance", "F_min N"] + names
    rows = [head]
    for case in document["cases"]:
        cells = [str(case["index"] + 1), f"{case['mass_kg']:.3f}", f"{case['friction']:.2f}",
                 f"{case['table_acceleration_m_s2']:.2f}",
                 f"{'pulse' if case['disturbance'] == 'pulse' else '+weight'} {case['disturbance_N']:.2f} N",
                 f"{case['min_force_N']:.2f}"]
        for name in names:
            r = document["results"][name][case["index"]]
            if r.get("error") is not None:
                cells.append("error")
            else:
                if r["dropped"]:
                    what = ("DROP>cap" if r.get("beyond_ceiling") else "DROP") + f" ({short(r.get('drop_reason'))})"
                else:
                    what = "held"
                cells.append(f"{what} {r['peak_over_min']:.2f}x {r['slip_mm']:.1f}mm")
        rows.append(cells)
    return _grid(rows)


def summary_table(document: dict) -> str:
    head = ["controller", "paper", "drops", "peak F/F_min", "hold F/F_min (held)", "in 1.1-1.4",
            "slip mm", "reaction ms"]
    rows = [head]
    for c in document["controllers"]:
        s = document["summary"][c["name"]]
        held = s["finished"] - s["drops"]
        drops = f"{s['drops']}/{s['finished']}" + (f" ({s['errors']} err)" if s["errors"] else "")
        if s.get("drop_reasons"):
            drops += " (" + ", ".join(f"{why} {n}" for why, n in s["drop_reasons"].items()) + ")"
        if s.get("drops_beyond_ceiling"):
            drops += f" ({s['drops_beyond_ceiling']} >cap)"
        rows.append([c["name"], c["paper"], drops,
                     _fmt_range(s["peak_over_min_median"], s["peak_over_min_range"]),
                     _fmt_range(s["hold_over_min_median"], s["hold_over_min_range"]),
                     f"{s['held_in_human_band']}/{held}",
                     _fmt_range(s["slip_mm_median"], s["slip_mm_range"], ".1f"),
                     _fmt_range(s["reaction_ms_median"], s["reaction_ms_range"], ".0f")
                     + (f" [{s['slipped']} slipped]" if s["slipped"] else "")])
    return _grid(rows)


def _grid(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    out = []
    for i, row in enumerate(rows):
        out.append("  ".join(f"{cell:<{w}}" for cell, w in zip(row, widths)).rstrip())
        if i == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out)
