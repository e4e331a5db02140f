"""fuzzy-slip (fifth paper, Fig. 4): FLC2 closing the grasp on the emulated rig as the table
drops, through handctl; the F/T slip rate, the controller and the bad input on their own."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from handbus.controllers.laws.fuzzy import FLC2
from handbus.handctl import main as handctl
from handbus.experiments import fuzzy_slip as fz
from handbus.experiments.base import ExperimentContext, ExperimentError

PAPER = fz.EXPERIMENT.resolve({})


def _run(tmp_path, capsys, *params: str):
    args = ["run", "fuzzy-slip", "--param", "hold_s", "0.3", *params, "--out", str(tmp_path)]
    status = handctl.main(args)
    out = capsys.readouterr().out
    return status, out, json.loads((tmp_path / "metrics.json").read_text())


# -- the experiment, end to end -----------------------------------------------------------
@pytest.mark.timeout(120)
def test_flc2_closes_the_grasp_on_the_slipping_object_and_holds_it(tmp_path, capsys):
    status, out, metrics = _run(tmp_path, capsys)
    failed = [c for c in metrics["checks"] if not c["passed"]]
    assert status == 0, f"failed checks: {failed}\n{out}"
    assert len(metrics["checks"]) == 9
    png = tmp_path / "fuzzy-slip.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000

    m = metrics["metrics"]
    f_min = PAPER["object_mass"] * fz.GRAVITY / (2 * PAPER["object_friction"])
    assert m["min_grasp_force_N"] == pytest.approx(f_min, rel=1e-3)
    # it held at FLC2's no-slip force, the 'pos' set, whatever the slip did on the way
    assert m["final_grasp_force_N"] == pytest.approx(PAPER["force_range"] / 2, abs=0.05)
    assert m["force_over_minimum"] == pytest.approx(m["final_grasp_force_N"] / f_min, rel=1e-3)
    # the object did start to slip (the F/T saw it), and stopped within a fraction of a mm
    assert 0.01 < m["max_slip_mm"] < 2.0 and m["peak_slip_rate_estimate_mm_s"] > 1.0
    assert m["weight_carried_N"] == pytest.approx(PAPER["object_mass"] * fz.GRAVITY, rel=0.01)
    assert abs(m["final_effort_V"]) < 0.05


@pytest.mark.timeout(120)
def test_a_slippery_free_object_is_held_far_above_its_minimum_and_the_check_says_so(tmp_path, capsys):
    # mu 0.6 needs only 1.64 N: FLC2 still holds at its fixed 4 N, 2.45 times the minimum
    status, out, metrics = _run(tmp_path, capsys, "--param", "object_friction", "0.6")
    by_name = {c["name"]: c for c in metrics["checks"]}
    assert status == 1
    assert not by_name["final grasp force close to the minimum m g / (2 mu)"]["passed"]
    assert metrics["metrics"]["force_over_minimum"] == pytest.approx(4.0 / (0.2 * fz.GRAVITY / 1.2), rel=0.02)
    assert all(c["passed"] for n, c in by_name.items() if n.startswith("grasp holds"))


# -- the slip rate from the F/T -------------------------------------------------------------
def test_the_slip_rate_is_the_friction_force_rate_over_the_pad_shear_stiffness():
    period, stiffness = 0.002, 4.0e4
    slip = fz.FrictionSlipRate(stiffness, period)
    slip.reset(1.0)
    assert [slip.update(1.0) for _ in range(10)] == [0.0] * 10                 # steady load: no slip
    rate = 40.0                                                                 # N/s
    values = [slip.update(1.0 + rate * period * (k + 1)) for k in range(fz.SLIP_WINDOW + 3)]
    assert values[-1] == pytest.approx(rate / stiffness)                        # 1 mm/s
    assert all(v >= 0 for v in values)
    falling = [slip.update(2.0 - 0.5 * k) for k in range(fz.SLIP_WINDOW + 2)]
    assert falling[-1] == 0.0                                                   # load leaving: not slip
    with pytest.raises(ValueError, match="shear_stiffness"):
        fz.FrictionSlipRate(0.0, period)


# -- the controller, without a bus ----------------------------------------------------------
def _inputs(fz_n: float, friction_n: float) -> dict:
    def wrench(fx):
        return np.array([fx, 0.0, fz_n, 0.0, 0.0, 0.0])
    return {"ft_left": {"wrench": wrench(friction_n / 2)}, "ft_right": {"wrench": wrench(friction_n / 2)}}


def _controller() -> fz.FuzzySlipGrasp:
    flc = FLC2(force_range=PAPER["force_range"], slip_rate_range=PAPER["slip_rate_range"])
    return fz.FuzzySlipGrasp(flc, fz.FrictionSlipRate(2 * fz.PAD_SHEAR_STIFFNESS, 0.002), PAPER["speed_per_volt"])


def test_no_effort_at_the_hold_force_without_slip_and_more_the_faster_it_slips():
    hold = PAPER["force_range"] / 2
    commands = []
    for rate in (0.0, 20.0, 80.0, 160.0):          # N/s of friction: 0, 0.5, 2, 4 mm/s
        ctl = _controller()
        ctl.on_activate(_inputs(hold, 1.0), {})
        for k in range(fz.SLIP_WINDOW + 1):
            command = ctl.update(_inputs(hold, 1.0 + rate * 0.002 * (k + 1)), 0.002)["gripper"]
        assert command == pytest.approx(PAPER["speed_per_volt"] * ctl.voltage)
        commands.append(command)
    assert commands[0] == pytest.approx(0.0, abs=1e-12)
    assert all(b > a for a, b in zip(commands, commands[1:]))


def test_the_static_sweep_is_zero_at_zero_slip_and_never_falls_at_the_hold_force():
    flc = FLC2(force_range=8.0, slip_rate_range=0.01)
    sweep = fz.static_sweep(flc, {"pos": flc.hold_force}, 0.0125)
    rates, volts = sweep["pos"]
    assert rates[0] == 0.0 and abs(volts[0]) < 1e-9
    assert np.all(np.diff(volts) >= -1e-9) and volts[-1] == pytest.approx(8.0, abs=0.05)   # L at pos: 4 d


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("given, words", [
    ({"object_mass": "0.9", "object_friction": "0.2"}, ["22.07 N per finger", "rated 20 N"]),
    ({"touch_force": "4"}, ["touch_force 4 N", "hold force"]),
    ({"object_friction": "0"}, ["object_friction", "> 0"]),
    ({"table_acceleration": "-0.3"}, ["table_acceleration", "> 0"]),
])
def test_bad_parameters_are_refused_with_the_reason(given, words):
    with pytest.raises(ValueError) as exc:
        fz.EXPERIMENT.resolve(given)
    for word in words:
        assert word in str(exc.value)


def test_a_rig_without_the_emulators_world_is_refused_before_anything_moves(tmp_path):
    moved = []

    class RealRig:                    # a rig on real hardware: no ground truth to check against
        def servo(self):
            moved.append("servo")

        async def close(self):
            pass

    async def open_rig(**overrides):
        return RealRig()

    ctx = ExperimentContext(out_dir=Path(tmp_path), open_rig=open_rig)
    with pytest.raises(ExperimentError, match="ground truth"):
        asyncio.run(fz.EXPERIMENT.run(ctx, PAPER))
    assert moved == []
