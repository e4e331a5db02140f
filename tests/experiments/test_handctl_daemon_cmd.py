"""handctl daemon: parameters parsed as NAME=VALUE, bad input refused before any network;
what an unanswered request says (a real embedded broker, no daemon behind it)."""

import asyncio

import pytest

from handbus.mqtt_broker import EmbeddedBroker
from handbus.handctl.tools.daemon_client import DaemonClient, DaemonUnavailable

from handbus.handctl import main as handctl
from handbus.handctl.commands.daemon import parse_params
from handbus.cli_common import BadInput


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


def test_an_unanswered_long_command_says_it_may_still_be_working():
    async def scenario():
        async with EmbeddedBroker(port=0) as broker:
            url = f"mqtt://127.0.0.1:{broker.port}"
            async with DaemonClient(url, rig="nobody", timeout_s=0.3) as daemon:
                with pytest.raises(DaemonUnavailable, match="is it running with that rig id"):
                    await daemon.request("info")
                with pytest.raises(DaemonUnavailable, match="a long command: it may still be working"):
                    await daemon.request("grasp", {"force": 1.0}, timeout_s=0.3)
    asyncio.run(scenario())

