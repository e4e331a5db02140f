"""handctl bench goals: every figure beside its goal with a verdict. The figures are never
asserted on (they are wall-clock); here the table's shape, the verdicts of given rows, the
part that runs in a second (the pump ratio) and the refusal of a bad experiment name."""

from __future__ import annotations

from handbus.handctl import main as handctl
from handbus.handctl.bench.goals import PARTS, Row, pump_rows, render, suite_rows


def test_the_table_shows_each_figure_its_goal_and_a_verdict():
    rows = [Row("daemon CPU", "4.0 / 5.0 % of a core", "<= 10 %", True), Row("late ticks", "3 in 10,000", "<= 1", False),
            Row("host test suite", "not run (--test-suite)", "<= 240 s", None)]
    lines = render(rows).splitlines()
    assert lines[0].split()[-1] == "verdict" and len(lines) == 4
    assert lines[1].endswith("met") and lines[2].endswith("NOT MET") and lines[3].endswith("-")
    assert len({line.index("<=") for line in lines[1:]}) == 1, "goals line up in one column"


def test_the_pump_part_measures_a_ratio_against_its_goal():
    (row,) = pump_rows(2_000)
    assert row.value.endswith(" x") and row.goal == ">= 5 x"
    assert row.met == (float(row.value.split()[0]) >= 5.0)


def test_the_test_suite_is_timed_only_when_asked():
    (row,) = suite_rows(False)
    assert row.met is None and "--test-suite" in row.value


def test_a_bad_experiment_name_is_refused_before_anything_runs(capsys):
    assert handctl.main(["bench", "goals", "--experiments", "no-such"]) == 2
    assert "unknown experiment 'no-such'" in capsys.readouterr().err
    assert set(PARTS) == {"daemon", "loop", "pdo", "in-process", "pump", "experiments"}
