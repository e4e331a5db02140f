"""hand-bench prints a table (figure, value, unit, goal) like handctl bench, JSON only with
--json (issue 13: it printed only JSON). The figures themselves are never asserted on: the
results here are a fixed example of hand-bench's result shape."""

from __future__ import annotations

from handbus.devices.bench import figures, render_table

RESULTS = {
    "pump_throughput": {"dispatch_frames_per_s": 326792, "notifier_cantools_virtual_frames_per_s": 21046,
                        "virtual_speedup": 1.4},
    "sdo_round_trip": {"p50_us": 383.2, "p99_us": 1793.9},
    "pdo_cycle_latency": {"p50_us": 179.5, "p99_us": 403.1},
    "lock_step_real_time_factor": 1.9, "lock_step_cycles_per_s": 950.3, "control_period_s": 0.002,
}


def test_every_row_has_a_figure_a_value_a_unit_and_a_goal():
    rows = figures(RESULTS)
    assert all(len(r) == 4 and all(r) for r in rows)
    by_name = {r[0].strip(): r for r in rows}
    assert by_name["frames decoded + dispatched per core (pump)"][1:] == (
        "326,792", "frames/s", ">= 7,407 (a full 1 Mbit/s bus)")
    assert by_name["PDO cycle SYNC -> every TPDO2 p50 / p99"][3] == "p99 < 2000 (one control period)"
    assert by_name["lock-step real-time factor"][2:] == ("sim s / wall s", ">= 1")


def test_the_table_lines_up():
    lines = render_table(figures(RESULTS)).splitlines()
    assert lines[0].split() == ["figure", "value", "unit", "goal"]
    assert len(lines) == len(figures(RESULTS)) + 1
    value_ends = {line.index(value) + len(value) for line, value in zip(lines[1:], [r[1] for r in figures(RESULTS)])}
    assert len(value_ends) == 1, "values are right-aligned in one column"
