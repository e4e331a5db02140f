"""handctl daemon: parameters parsed as NAME=VALUE, bad input refused before any network."""

import pytest

from hand_daemon.cli import handctl
from hand_daemon.cli.commands.daemon import parse_params
from hand_daemon.cli.common import BadInput


def test_values_are_typed():
    assert parse_params(["force=2.0", "samples=50", "on=true", "name=slip_grasp"]) == {
        "force": 2.0, "samples": 50, "on": True, "name": "slip_grasp"}


@pytest.mark.parametrize("pairs", [["force"], ["=2"], ["force=1", "force=2"]])
def test_malformed_parameters_are_refused(pairs):
    with pytest.raises(BadInput):
        parse_params(pairs)


def test_unknown_command_is_refused_with_the_known_ones(capsys):
    assert handctl.main(["daemon", "frobnicate"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'frobnicate'" in err and "estop" in err


def test_no_daemon_answering_says_what_to_check(capsys):
    # nothing listens on this port: the client must fail with a message, not hang or trace
    assert handctl.main(["daemon", "status", "--mqtt", "mqtt://127.0.0.1:9", "--timeout", "1"]) == 1
    assert capsys.readouterr().err.strip()
