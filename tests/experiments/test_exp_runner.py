"""handctl run: the listing, parameters and bad input (refused before anything moves), the check
table, metrics.json and the exit status; the emulated rig the runner opens."""

from __future__ import annotations

import json
import math

import pytest

from handbus.controllers.runtime import BusBudgetError
from handbus.handctl import main as handctl
from handbus.experiments import EXPERIMENTS, get_experiment
from handbus.experiments import _load as load_registry
from handbus.experiments import runner
from handbus.experiments.base import Check, Experiment, ExperimentError, ExperimentResult, Param
from handbus.rig_file import load_rig


# rig_never_opened: experiments/conftest.py


def _fake(checks_pass: tuple[bool, ...] = (True, True), *, fail_with: Exception | None = None) -> Experiment:
    """An experiment that moves nothing: reports progress, writes a figure, returns checks."""

    async def run(ctx, params):
        ctx.progress("phase one", 0.5)
        if fail_with is not None:
            raise fail_with
        figure = ctx.out_dir / "fake.png"
        figure.write_bytes(b"\x89PNG fake")
        checks = [Check(f"fake check {i}", ok, f"{params['gain'] * (i + 1):g} N", "> 0 N")
                  for i, ok in enumerate(checks_pass)]
        return ExperimentResult(metrics={"gain_seen": params["gain"], "optional": params["optional"],
                                         "undefined": math.nan},
                                checks=checks, figure=figure, simulated_s=1.5)

    return Experiment(name="fake", paper="no paper", summary="test double",
                      params=(Param("gain", 2.0, "N", "a gain", exclusive_minimum=0.0, maximum=10.0),
                              Param("optional", None, "s", "left to the experiment", minimum=0.0,
                                    default_label="its own choice")),
                      run=run)


def _run_cli(args, capsys):
    status = handctl.main(args)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


# -- the listing ------------------------------------------------------------------------------
def test_list_names_every_experiment_with_paper_summary_and_params(capsys):
    status, out, err = _run_cli(["run", "--list"], capsys)
    assert status == 0
    # Each experiment's block runs from its "NAME  (paper)" line to the next blank line.
    blocks = {block.splitlines()[0].split()[0]: block for block in out.split("\n\n") if block.strip()}
    for experiment in EXPERIMENTS.values():
        assert experiment.name in out and experiment.paper in out and experiment.summary in out
        block = blocks[experiment.name]
        for p in experiment.params:
            row = next(line for line in block.splitlines() if line.strip().startswith(f"--param {p.name} "))
            assert p.describe_default() in row and p.help in row
            if p.unit:
                assert p.unit in row
    grasp = next(line for line in out.splitlines() if "--param mass " in line)
    assert "0.2 kg" in grasp and "> 0" in grasp


def test_registry_skips_modules_not_written_yet_but_not_broken_ones(monkeypatch):
    import handbus.experiments as registry

    monkeypatch.setattr(registry, "_MODULES", ("grasp_under_slip", "no_such_experiment_module"))
    assert list(load_registry()) == ["grasp-under-slip"]

    real_import = registry.importlib.import_module

    def broken(name):
        if name.endswith("no_such_experiment_module"):
            raise ModuleNotFoundError("No module named 'scipyx'", name="scipyx")
        return real_import(name)

    monkeypatch.setattr(registry.importlib, "import_module", broken)
    with pytest.raises(ModuleNotFoundError, match="scipyx"):
        load_registry()


# -- bad input: one line, exit 2, nothing built -----------------------------------------------
@pytest.mark.parametrize("args, names", [
    (["run", "no-such-experiment"], ["unknown experiment 'no-such-experiment'", "grasp-under-slip"]),
    (["run"], ["name the experiment"]),
    (["run", "grasp-under-slip", "--param", "mass", "-0.1"], ["--param mass", "> 0 kg", "-0.1"]),
    (["run", "grasp-under-slip", "--param", "mu", "0"], ["--param mu", "> 0"]),
    (["run", "grasp-under-slip", "--param", "mu", "-0.4"], ["--param mu"]),
    (["run", "grasp-under-slip", "--param", "acceleration", "7"], ["--param acceleration", "<= 5 m/s^2"]),
    (["run", "grasp-under-slip", "--param", "mass", "heavy"], ["--param mass", "'heavy' is not a number"]),
    (["run", "grasp-under-slip", "--param", "mass", "nan"], ["--param mass", "finite"]),
    (["run", "grasp-under-slip", "--param", "weight", "1"], ["unknown parameter(s) weight", "mass (kg)"]),
    (["run", "grasp-under-slip", "--param", "mass", "0.1", "--param", "mass", "0.2"], ["--param mass given twice"]),
    (["run", "grasp-under-slip", "--param", "mass", "1.5"], ["mass 1.5 kg", "19.39 N per finger", "raise mu"]),
    (["run", "grasp-under-slip", "--param", "kp", "5"], ["kp/ki", "unstable", "Critically damped gains"]),
    (["run", "grasp-under-slip", "--clock", "free-running"], ["--clock", "lock-step"]),
    (["run", "--list", "grasp-under-slip"], ["--list takes no experiment name"]),
])
def test_bad_input_is_one_clear_line_and_exit_2_before_anything_moves(args, names, rig_never_opened,
                                                                      tmp_path, capsys):
    out_dir = tmp_path / "out"
    status, out, err = _run_cli(args + ["--out", str(out_dir)], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0]
    assert rig_never_opened == []
    assert not out_dir.exists()


def test_the_gains_the_stability_check_accepts_pass_validation():
    grasp = get_experiment("grasp-under-slip")
    values = grasp.resolve({"kp": "0.2", "ki": "1.0"})
    assert (values["kp"], values["ki"]) == (0.2, 1.0)
    assert grasp.resolve({})["acceleration"] is None          # both of the paper's, by default


# -- a run: table, files, exit status -----------------------------------------------------------
def test_a_run_prints_the_table_writes_metrics_and_exits_0_when_all_pass(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(EXPERIMENTS, "fake", _fake())
    status, out, err = _run_cli(["run", "fake", "--param", "gain", "3", "--out", str(tmp_path)], capsys)
    assert status == 0
    table = [line for line in out.splitlines() if line.startswith("fake check ")]
    assert len(table) == 2 and all(line.rstrip().endswith("PASS") for line in table)
    assert "3 N" in table[0] and "6 N" in table[1]
    assert "1.50 s simulated" in out and "wall time" in out
    assert "fake" in err and "%" in err                       # the progress bar, on stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["experiment"] == "fake" and metrics["passed"] is True
    assert metrics["params"] == {"gain": 3.0, "optional": None}
    assert metrics["metrics"] == {"gain_seen": 3.0, "optional": None, "undefined": None}   # NaN -> null
    assert [c["passed"] for c in metrics["checks"]] == [True, True]
    assert metrics["simulated_s"] == 1.5 and metrics["wall_s"] >= 0 and metrics["figure"] == "fake.png"


def test_one_failed_check_makes_the_exit_status_1(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(EXPERIMENTS, "fake", _fake((True, False)))
    status, out, _ = _run_cli(["run", "fake", "--out", str(tmp_path)], capsys)
    assert status == 1
    assert [line.rstrip()[-4:] for line in out.splitlines() if line.startswith("fake check ")] == ["PASS", "FAIL"]
    assert json.loads((tmp_path / "metrics.json").read_text())["passed"] is False


def test_a_run_that_cannot_finish_says_why_in_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(EXPERIMENTS, "fake", _fake(fail_with=ExperimentError("the fingers did not touch")))
    status, out, err = _run_cli(["run", "fake", "--out", str(tmp_path)], capsys)
    assert status == 1
    assert "handctl: fake: the fingers did not touch" in err and "Traceback" not in err
    assert not (tmp_path / "metrics.json").exists()


def test_out_defaults_to_out_slash_name(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(EXPERIMENTS, "fake", _fake())
    monkeypatch.chdir(tmp_path)
    status, _, _ = _run_cli(["run", "fake"], capsys)
    assert status == 0
    assert (tmp_path / "out" / "fake" / "metrics.json").is_file()


# -- the rig ------------------------------------------------------------------------------------
def test_the_reference_rig_budget_fits_2_ms_and_refuses_1_ms():
    budget = runner.rig_bus_budget(load_rig(runner.REFERENCE_RIG))
    assert budget.check(runner.RIG_PERIOD_S).fits
    with pytest.raises(BusBudgetError, match="does not fit the bus"):
        budget.check(0.001)


async def test_open_rig_brings_up_the_emulated_rig_with_the_world_overrides():
    emu = await runner.open_rig(object_mass=0.3, object_friction=0.5)
    try:
        assert (emu.world.object_mass, emu.world.object_friction) == (0.3, 0.5)
        assert emu.spec.bus["interface"] == "virtual" and emu.spec.clock.mode == "lock-step"
        assert emu.period_s == runner.RIG_PERIOD_S                     # falls through to the Rig
        assert emu.missing_nodes() == []
        before = emu.time
        await emu.step()                                                # one SYNC = one period
        assert emu.time == pytest.approx(before + runner.RIG_PERIOD_S)
        assert emu.servo() is emu.rig.servo()
    finally:
        await emu.close()
    await emu.close()                                                   # idempotent
