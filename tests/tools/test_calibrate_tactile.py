"""`handctl calibrate tactile` on the emulated rig: dead, stuck and saturated taxels injected
into the emulated array (handbus.firmware_sim.tactile_array fault hooks) are found and named; a
healthy array passes."""

from __future__ import annotations

import json
from pathlib import Path

from handbus.handctl.main import main
from tools_fixtures import tactile_check_with_a_stuck_taxel

RIG = Path(__file__).resolve().parents[2] / "rigs" / "reference.toml"


def test_healthy_array_passes(capsys):
    assert main(["calibrate", "tactile", "tactile_right", "--sim", "--no-progress"]) == 0
    assert "all 86 taxels respond" in capsys.readouterr().out


def test_dead_and_saturated_taxels_are_named(tmp_path, capsys):
    out = tmp_path / "tactile.json"
    rc = main(["calibrate", "tactile", "tactile_left", "--sim", "--no-progress", "--sim-dead-taxels", "3,17",
               "--sim-stuck-taxels", "40", "--out", str(out)])
    stdout = capsys.readouterr().out
    assert rc == 1, stdout
    assert "dead (no response to a load, read 0): taxel(s) 3, 17" in stdout
    assert "saturated (at code 255 even unloaded): taxel(s) 40" in stdout
    report = json.loads(out.read_text())
    assert report["dead"] == [3, 17] and report["saturated"] == [40] and report["stuck"] == []
    assert len(report["baseline_pa"]) == 86 and report["pressure_lsb_pa"] == 500.0


def test_a_taxel_stuck_at_a_mid_code_is_found_through_the_library():
    report = tactile_check_with_a_stuck_taxel("tactile_left")
    assert report.stuck == [(50, 40)] and report.dead == [] and report.saturated == []


def test_refusals(capsys):
    assert main(["calibrate", "tactile", "tactile_left", "--images", "0"]) == 2
    assert "1..200" in capsys.readouterr().err
    assert main(["calibrate", "tactile", "tactile_left", "--direct", "--rig", str(RIG),
                 "--sim-dead-taxels", "1"]) == 2
    assert "only with --sim" in capsys.readouterr().err
    assert main(["calibrate", "tactile", "tactile_left", "--sim", "--sim-dead-taxels", "99"]) == 2
    assert "0..85" in capsys.readouterr().err


def test_baseline_only_finds_a_saturated_taxel_without_pressing(capsys):
    # (the same --baseline-only through a daemon: tests/daemon/test_daemon_tactile_capture.py)
    rc = main(["calibrate", "tactile", "tactile_left", "--sim", "--no-progress", "--baseline-only",
               "--sim-stuck-taxels", "40", "--sim-dead-taxels", "3"])
    stdout = capsys.readouterr().out
    assert rc == 1, stdout
    assert "saturated (at code 255 even unloaded): taxel(s) 40" in stdout
    assert "dead and stuck taxels not checked" in stdout          # a dead taxel cannot show unloaded
