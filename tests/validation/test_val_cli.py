"""hand-validate: figures, validation.json, the check table and the exit status."""

from __future__ import annotations

import json

from handbus.rig_validation import cli


def test_only_one_experiment_writes_its_figure_and_report(tmp_path, capsys):
    status = cli.main(["--out", str(tmp_path), "--only", "plant_response"])
    out = capsys.readouterr().out
    assert status == 0
    report = json.loads((tmp_path / "validation.json").read_text())
    assert report["passed"] is True and [e["name"] for e in report["experiments"]] == ["plant_response"]
    checks = report["experiments"][0]["checks"]
    assert checks and all(c["passed"] for c in checks)
    assert (tmp_path / "plant_response.png").is_file()
    assert "ALL PASS" in out and out.count("PASS") >= len(checks)
    assert "max |velocity - eq. 7|" in out


def test_a_missing_rig_file_is_a_clear_error(tmp_path, capsys):
    status = cli.main(["--out", str(tmp_path), "--rig", str(tmp_path / "nope.toml")])
    err = capsys.readouterr().err
    assert status == 2
    assert "nope.toml" in err and "Traceback" not in err
