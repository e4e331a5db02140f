"""`handctl jog` --direct refuses what the rig file rules out with exit 2 before any bus is
opened, and a node of the other kind is named with the command that moves it (issue 13: the
same refusals through the daemon are in tests/integration/test_readme_walkthrough.py)."""

from __future__ import annotations

import pytest

from handbus.handctl.main import main

from tools_fixtures import REFERENCE_RIG


@pytest.mark.parametrize("argv, said", [
    (["jog", "servo", "thumb"], "no servo named 'thumb' (servos: gripper)"),
    (["jog", "servo", "table"], "'table' is a ball_screw_table, not a servo; move it with: handctl jog table table"),
    (["jog", "table", "gripper", "--to", "0.01"], "'gripper' is a servo_amp, not a table; jog it with: handctl jog servo gripper"),
    (["jog", "servo", "gripper", "--velocity", "1000"], "exceeds gripper's max_velocity 300 rad/s"),
])
def test_refused_with_exit_2_and_what_to_type(argv, said, capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path))
    extra = ["--for", "1"] if argv[1] == "servo" else []
    assert main([*argv, "--direct", "--rig", str(REFERENCE_RIG), *extra]) == 2
    assert said in capsys.readouterr().err
