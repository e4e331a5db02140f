"""Packaged rigs: found by name from anywhere, copied out as a starting point, relative paths
resolved against the file (packaged or copied)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from handbus.errors import ConfigError
from handbus.handctl.main import main as handctl
from handbus.rig_catalog import copy_rig, packaged_rig, packaged_rigs, resolve_rig
from handbus.rig_file import load_rig

SRC = Path(__file__).resolve().parents[2] / "src"


def test_the_three_rigs_are_package_data():
    rigs = packaged_rigs()
    assert set(rigs) >= {"reference", "three_finger", "handover"}
    for path in rigs.values():
        assert SRC / "handbus" / "rigs" in path.parents


def test_a_name_loads_the_packaged_rig_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                 # no rigs/ here
    spec = load_rig("reference")
    assert spec.name == "reference"
    assert spec.source == packaged_rig("reference")
    assert load_rig(None).name == "reference"  # the default rig


def test_a_path_is_a_file_and_an_existing_file_wins_over_a_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reference").write_text("not a rig")
    assert resolve_rig("reference") == Path("reference")
    with pytest.raises(ConfigError, match="rig file not found.*packaged rigs by name"):
        load_rig(tmp_path / "missing.toml")


def test_an_unknown_name_lists_the_packaged_rigs():
    with pytest.raises(ConfigError, match="no packaged rig 'referense'.*reference"):
        load_rig("referense")


def test_a_copied_rig_loads_where_it_lands_with_its_calibration(tmp_path):
    target = copy_rig("reference", tmp_path / "lab")
    assert target == tmp_path / "lab" / "reference.toml"
    spec = load_rig(target)
    # the calibration directory resolves next to the copy, and holds the same files
    assert spec.calibration_dir == (tmp_path / "lab" / "calibration").resolve()
    assert sorted(p.name for p in (tmp_path / "lab" / "calibration").glob("*.toml")) == \
        sorted(p.name for p in (packaged_rig("reference").parent / "calibration").glob("*.toml"))
    # the model is still found (packaged, by name)
    from handbus.firmware_sim.assembly import MODELS_DIR
    assert spec.model_path(MODELS_DIR).is_file()
    with pytest.raises(ConfigError, match="exists: not overwritten"):
        copy_rig("reference", target)


def test_handctl_rigs_lists_and_copies(tmp_path, capsys):
    assert handctl(["rigs", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} >= {"reference", "three_finger", "handover"}
    assert [r["name"] for r in rows if r["default"]] == ["reference"]
    assert handctl(["rigs", "copy", "three_finger", str(tmp_path / "hand.toml")]) == 0
    assert "copied rig 'three_finger'" in capsys.readouterr().out
    assert tomllib.loads((tmp_path / "hand.toml").read_text())["rig"]["name"] == "three_finger"
    assert handctl(["rigs", "copy", "nope", str(tmp_path)]) == 2
    assert "no packaged rig 'nope'" in capsys.readouterr().err
    assert handctl(["rigs", "copy"]) == 2


def test_only_handbus_is_a_top_level_package():
    """The distribution installs one import name (no `devices`, `controllers`, ... to collide
    with other distributions); the wheel stage of scripts/test-all.sh checks the built wheel."""
    tops = sorted(p.name for p in SRC.iterdir() if (p / "__init__.py").exists())
    assert tops == ["handbus"]
