"""handctl compare: every paper's grasp controller on the same seeded objects on the emulated rig.

One small seeded run (2 objects x all controllers, through handctl) is checked for its JSON,
for metrics that agree with the physics and with each paper's law, and is reproduced by a
second run with the same seed; the metric definitions on a hand-made trace; bad input refused
before any rig is built."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handbus.handctl import main as handctl
from handbus.experiments import compare
from handbus.experiments.grasp_contenders import CONTENDERS, PID_DESIRED_N, flc1_touch_force
from handbus.experiments.grasp_scenario import (FRICTION_RANGE, GRAVITY, MASS_RANGE_KG, CaseTrace, GraspCase,
                                                    Timeline, case_metrics, sample_cases)

#: Two objects of this seed: an easy one with an added weight (0.30 kg, mu 0.75, F_min 2.5 N),
#: and a heavy slippery one (0.36 kg, mu 0.33, F_min 5.4 N, then a force pulse of 0.86 m g)
#: beyond what the controllers that hold 4-4.5 N whatever happens can carry.
SEED = 7
OBJECTS = 2
METRICS = ("dropped", "min_force_N", "peak_force_N", "peak_over_min", "hold_force_N", "hold_over_min", "slip_mm",
           "end_slip_mm", "disturbance_slip_mm", "end_speed_mm_s", "slip_onset_s", "force_rise_s", "reaction_s",
           "onset_phase")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    import contextlib
    import io
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = handctl.main(["compare", "--objects", str(OBJECTS), "--seed", str(SEED), "--out", str(out)])
    return status, stdout.getvalue(), json.loads((out / "compare.json").read_text()), out


# -- the run ---------------------------------------------------------------------------------
@pytest.mark.timeout(900)
def test_the_json_holds_every_case_and_every_controller(small_run):
    status, stdout, doc, out = small_run
    assert status == 0, stdout
    assert doc["seed"] == SEED and doc["objects"] == OBJECTS and doc["clock"] == "lock-step"
    assert [c["name"] for c in doc["controllers"]] == list(CONTENDERS)
    assert doc["cases"] == [c.as_dict() for c in sample_cases(OBJECTS, SEED)]
    assert set(doc["metric_definitions"]) >= {"dropped", "peak_over_min", "slip_mm", "reaction_s"}
    for name in CONTENDERS:
        rows = doc["results"][name]
        assert [r["case"] for r in rows] == list(range(OBJECTS))
        for row in rows:
            assert row["error"] is None
            assert set(METRICS) <= set(row)
        summary = doc["summary"][name]
        assert summary["objects"] == summary["finished"] == OBJECTS and summary["errors"] == 0
        assert summary["drops"] == sum(r["dropped"] for r in rows)
        assert summary["slipped"] == sum(r["reaction_s"] is not None for r in rows)
    png = out / doc["figure"]
    assert png.name == "compare.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    for name in CONTENDERS:        # both tables name every controller
        assert stdout.count(name) >= 2
    assert "wall time" in stdout and str(out / "compare.json") in stdout


@pytest.mark.timeout(900)
def test_the_metrics_agree_with_the_physics(small_run):
    _, _, doc, _ = small_run
    timeline = Timeline(**doc["timeline"])
    for name in CONTENDERS:
        for row, case in zip(doc["results"][name], doc["cases"]):
            where = f"{name} on object {case['index']}: {row}"
            load = case["mass_kg"] * GRAVITY + (case["disturbance_N"] if case["disturbance"] == "added_weight" else 0)
            assert row["min_force_N"] == pytest.approx(load / (2 * case["friction"]), abs=1e-4)
            assert row["peak_over_min"] == pytest.approx(row["peak_force_N"] / row["min_force_N"], rel=1e-3)
            assert row["peak_force_N"] >= row["hold_force_N"] - 1e-9, where
            assert row["slip_mm"] >= row["end_slip_mm"] - 1e-9, where
            if row["peak_force_N"] < 0.99 * row["min_force_N"]:
                assert row["dropped"], where          # 2 mu F never reached the load
            if row["dropped"]:
                # it fell: toward the table (its whole travel), or still sliding at the end
                assert row["slip_mm"] > 5.0 or row["end_speed_mm_s"] > 1.0, where
                assert row["hold_over_min"] is None
            else:
                # at rest in the fingers: friction 2 mu F carries the whole load
                assert row["end_speed_mm_s"] < 1.0 and row["slip_mm"] < 1e3 * timeline.table_distance_m - 1, where
                assert row["hold_over_min"] >= 0.99 and row["peak_over_min"] >= 1.0, where
            if row["reaction_s"] is not None:
                assert row["reaction_s"] == pytest.approx(row["force_rise_s"] - row["slip_onset_s"], abs=2e-4)
                assert row["onset_phase"] in ("table", "disturbance")
            else:
                assert row["slip_onset_s"] is None or row["force_rise_s"] is None


@pytest.mark.timeout(900)
def test_each_controller_holds_the_force_its_paper_says(small_run):
    _, _, doc, _ = small_run
    rows = doc["results"]
    for row, case in zip(rows["eq12-pi"], doc["cases"]):
        if not row["dropped"]:         # eq. 12 at rest: F = f/mu + Fi, f = load / 2
            assert row["hold_force_N"] == pytest.approx(row["min_force_N"] + 1.0, rel=0.05)
    for row in rows["grasp-pid"]:      # force control, no slip sense: its desired force
        if not row["dropped"]:
            assert row["hold_force_N"] == pytest.approx(PID_DESIRED_N, abs=0.1)
    for row in rows["flc"]:            # FLC2 at rest: 0 V at its 'pos' set, 4 N
        if not row["dropped"]:
            assert row["hold_force_N"] == pytest.approx(4.0, abs=0.15)
    assert flc1_touch_force() == pytest.approx(2.0)
    # the heavy slippery object (F_min 5.4 N) is beyond the fixed forces and the 4 N cap of the
    # third paper's law: friction cannot carry it, they drop it; eq. 12 (told mu) squeezes
    # past its minimum plus Fi (whether it then survives the pulse is the table's business)
    heavy = 1
    assert doc["cases"][heavy]["min_force_N"] > 5.0
    # (the tactile law's ramp is tracked with its feedforward: the force runs ~0.2 N past the
    # cap where the ramp stops at it)
    for name, ceiling, over in (("grasp-pid", PID_DESIRED_N, 0.15), ("flc", 4.0, 0.15), ("tactile", 4.0, 0.25)):
        assert rows[name][heavy]["dropped"] and rows[name][heavy]["peak_force_N"] <= ceiling + over, name
    assert rows["eq12-pi"][heavy]["peak_force_N"] > rows["eq12-pi"][heavy]["min_force_N"] + 1.0
    # the drops the caps explain are marked as such (flc's 4 N is where it rests, not a cap)
    assert [rows[name][heavy]["beyond_ceiling"] for name in ("grasp-pid", "tactile", "flc", "eq12-pi")] == \
        [True, True, False, False]
    assert not any(rows[name][0]["beyond_ceiling"] for name in rows)


@pytest.mark.timeout(900)
def test_the_tactile_contender_holds_what_its_cap_allows(small_run):
    # the easy object (F_min 2.5 N, under Table I's 4 N): the slip its pads' images show
    # raises the force in time (it dropped 3 of 3 when the rigid pad's image did not move)
    _, stdout, doc, _ = small_run
    easy = doc["results"]["tactile"][0]
    timeline = Timeline(**doc["timeline"])
    # caught within the first half of the table's travel (measured: 10.3 mm of 30 at 1.5 m/s^2)
    assert not easy["dropped"] and easy["slip_mm"] < 0.5e3 * timeline.table_distance_m, easy
    assert easy["reaction_s"] is not None and easy["reaction_s"] < 0.05, easy
    assert doc["summary"]["tactile"]["drops_beyond_ceiling"] == 1
    assert "DROP>cap" in stdout and "tactile 4 N" in stdout


@pytest.mark.timeout(900)
def test_the_same_seed_gives_the_same_numbers(small_run, tmp_path, capsys):
    _, _, doc, _ = small_run
    # the first object is the same in any run of this seed: rerun it for two controllers
    status = handctl.main(["compare", "--objects", "1", "--seed", str(SEED), "--controllers", "flc,eq12-pi",
                           "--out", str(tmp_path)])
    capsys.readouterr()
    assert status == 0
    again = json.loads((tmp_path / "compare.json").read_text())
    assert again["cases"] == doc["cases"][:1]
    for name in ("flc", "eq12-pi"):
        first, second = dict(doc["results"][name][0]), dict(again["results"][name][0])
        for row in (first, second):
            row.pop("wall_s"), row.pop("attempts")
        assert first == second


# -- the parts, without a rig ------------------------------------------------------------------
def test_the_objects_come_from_the_seed_and_stay_in_their_ranges():
    cases = sample_cases(20, 3)
    assert sample_cases(20, 3) == cases and sample_cases(5, 3) == cases[:5]
    assert sample_cases(5, 4) != cases[:5]
    for c in cases:
        assert MASS_RANGE_KG[0] <= c.mass_kg <= MASS_RANGE_KG[1]
        assert FRICTION_RANGE[0] <= c.friction <= FRICTION_RANGE[1]
        assert c.disturbance in ("pulse", "added_weight") and c.disturbance_N > 0
    assert {c.disturbance for c in cases} == {"pulse", "added_weight"}
    with pytest.raises(ValueError, match="whole number >= 1"):
        sample_cases(0, 1)


def test_the_disturbance_follows_the_timeline():
    timeline = Timeline()
    pulse = GraspCase(0, 0.2, 0.5, 1.0, "pulse", 1.5)
    weight = GraspCase(1, 0.2, 0.5, 1.0, "added_weight", 0.8)
    at, width = timeline.disturbance_at_s, timeline.pulse_s
    assert [timeline.disturbance_force(pulse, t) for t in (at - 0.01, at, at + width - 0.01, at + width)] == \
        [0.0, 1.5, 1.5, 0.0]
    assert [timeline.disturbance_force(weight, t) for t in (at - 0.01, at, timeline.end_s)] == [0.0, 0.8, 0.8]
    assert weight.min_force_N == pytest.approx((0.2 * GRAVITY + 0.8) / 1.0)
    assert pulse.min_force_N == pytest.approx(0.2 * GRAVITY / 1.0)
    with pytest.raises(ValueError, match="slowest table move"):
        Timeline(disturbance_at_s=0.3)


def _trace(slip_from: float, rise_at: float, *, fall: bool = False) -> CaseTrace:
    case = GraspCase(0, 0.2, 0.4, 1.0, "pulse", 1.0)
    trace = CaseTrace("hand-made", case, pad_shear_stiffness=2e4)
    t = np.round(np.arange(-0.4, 2.0, 0.002), 6)
    trace.t = list(t)
    trace.force = list(np.where(t < rise_at, 2.0, 3.0))
    slip = np.clip(t - slip_from, 0.0, None) * (0.05 if fall else 0.002)      # m
    trace.slip = list(np.minimum(slip, 0.03) if fall else np.minimum(slip, 2e-4))
    trace.speed = [0.0] * len(t)         # at rest at the end either way (on the table or held)
    trace.end_on_table = fall
    return trace


def test_reaction_time_is_slip_onset_to_force_rise():
    # slips at 2 mm/s from 0.1 s: the elastic shear (0.049 mm) + 0.05 mm is passed at ~0.149 s
    m = case_metrics(_trace(0.1, 0.2))
    assert m["slip_onset_s"] == pytest.approx(0.1 + (0.2 * GRAVITY / 2 / 2e4 + 5e-5) / 0.002, abs=0.003)
    assert m["force_rise_s"] == pytest.approx(0.2, abs=0.003)
    assert m["reaction_s"] == pytest.approx(m["force_rise_s"] - m["slip_onset_s"], abs=1e-6)
    assert m["onset_phase"] == "table" and not m["dropped"]
    assert m["peak_over_min"] == pytest.approx(3.0 / (0.2 * GRAVITY / 0.8), rel=1e-3)
    early = case_metrics(_trace(0.1, 0.05))             # squeezed before it slid: negative
    assert early["reaction_s"] < 0
    fell = case_metrics(_trace(0.0, 5.0, fall=True))    # never squeezed harder, fell on the table
    assert fell["dropped"] and fell["hold_over_min"] is None and fell["reaction_s"] is None
    assert fell["slip_mm"] == pytest.approx(30.0)


# -- bad input ---------------------------------------------------------------------------------
# rig_never_opened: experiments/conftest.py


@pytest.mark.parametrize("argv, message", [
    (["--objects", "0"], "--objects must be a whole number from 1 to 200, got 0"),
    (["--objects", "-3"], "--objects must be a whole number from 1 to 200"),
    (["--objects", "201"], "--objects must be a whole number from 1 to 200"),
    (["--objects", "two"], "invalid int value"),
    (["--seed", "-1"], "--seed must be a whole number >= 0"),
    (["--controllers", "eq12-pi,hand-of-god"], "unknown controller(s) hand-of-god; known: eq12-pi, tactile, "
                                              "grasp-pid, flc"),
    (["--controllers", "flc,,eq12-pi"], "without empty entries"),
    (["--controllers", "flc,flc"], "flc named twice"),
    (["--list", "--controllers", "flc"], "--list takes no --controllers"),
])
def test_bad_input_is_refused_before_anything_moves(argv, message, tmp_path, capsys, rig_never_opened):
    out = tmp_path / "never"
    status = handctl.main(["compare", *argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert message in err
    assert not out.exists() and rig_never_opened == []


def test_list_names_every_controller_and_its_paper(capsys, rig_never_opened):
    assert handctl.main(["compare", "--list"]) == 0
    listing = capsys.readouterr().out
    for c in CONTENDERS.values():
        assert c.name in listing and c.paper in listing
    assert compare.resolve_contenders(None) == list(CONTENDERS.values())
    assert [c.name for c in compare.resolve_contenders("flc, tactile")] == ["flc", "tactile"]
