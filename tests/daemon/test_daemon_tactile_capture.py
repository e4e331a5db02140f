"""The daemon's tactile_capture command (docs/mqtt_api.md) and `handctl calibrate tactile`
through it, against hand-daemon as a process on the emulated rig behind a real Mosquitto.

One daemon for the module (daemon_fixtures.daemon): each boot costs ~20 s. The handctl
tests live here rather than in tests/tools for the same reason: they reuse this daemon.

The emulated rig behind a daemon runs in a hand-sim child process, out of reach of the
tool, so nobody can press its pad: the full check through the daemon is shown to take its
captures and then refuse to judge an unpressed pad; with --sim (tests/tools) the tool
presses it and finds bad taxels.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys

from daemon_fixtures import broker, daemon  # noqa: F401 (fixtures)
from daemon_fixtures import Api, cli_request, status_of

from handbus.daemon.api import schema

TAXELS = 86


def test_tactile_capture_answers_86_means_to_the_command_line_tools(broker, daemon):
    reply = cli_request(broker, "operator", "t1", "tactile_capture", '{"device": "tactile_left", "images": 5}',
                        timeout_s=30)
    assert reply is not None, daemon.log()
    schema.validate(reply, schema.REPLY)
    assert reply["ok"], reply
    result = reply["result"]
    assert result["device"] == "tactile_left" and result["images"] == 5
    assert len(result["mean"]) == TAXELS and len(result["std"]) == TAXELS
    # Raw pressure of the unloaded emulated pad: codes 0..255 at 500 Pa (the reference rig's
    # arrays, asked with READ_SCALE at bring-up), a healthy array.
    assert result["pressure_lsb_pa"] == 500.0
    assert all(0.0 <= v <= 255 * 500.0 for v in result["mean"])
    assert all(v >= 0.0 for v in result["std"])
    assert result["saturated"] == []
    assert result["timestamp"] > 1.6e9


async def test_tactile_capture_refuses_bad_params_unknown_devices_and_wrong_states(broker, daemon):
    async with Api(broker, "t1") as api:
        for _ in range(60):                      # a module-mate may have left the rig in fault
            if status_of(broker, "t1")["state"] in ("ready", "armed"):
                break
            await api.request("reset")
            await asyncio.sleep(0.5)
        cases = [
            ({"device": "tactile_left", "images": 0}, "bad_params", "minimum"),
            ({"device": "tactile_left", "images": 201}, "bad_params", "maximum"),
            ({"device": "tactile_left", "images": "many"}, "bad_params", "images"),
            ({"device": "tactile_left", "samples": 5}, "bad_params", "samples"),
            ({"images": 5}, "bad_params", "device"),
            ({"device": "thumb_pad"}, "unknown_device", "tactile_right"),
            ({"device": "ft_left"}, "unknown_device", "tactile_left"),   # an F/T board is no tactile array
        ]
        for params, code, hint in cases:
            reply = await api.request("tactile_capture", params)
            schema.validate(reply, schema.REPLY)
            assert reply["ok"] is False and reply["error"]["code"] == code, (params, reply)
            assert hint in reply["error"]["message"], (params, reply)
        default = await api.ok("tactile_capture", {"device": "tactile_right"}, timeout_s=40)
        assert default["images"] == 20 and len(default["mean"]) == TAXELS
        await api.ok("arm")                                      # moves nothing: fine while armed
        armed = await api.ok("tactile_capture", {"device": "tactile_left", "images": 3}, timeout_s=30)
        assert len(armed["mean"]) == TAXELS
        await api.ok("estop", {"reason": "tactile_capture test"})
        refused = await api.request("tactile_capture", {"device": "tactile_left", "images": 3})
        assert refused["error"]["code"] == "wrong_state" and "reset" in refused["error"]["message"], refused
        await api.ok("reset")
        assert status_of(broker, "t1")["state"] == "ready"


async def test_tactile_capture_of_an_array_whose_heartbeat_is_lost_is_a_device_fault(broker, daemon):
    """The emulator frozen (SIGSTOP) past the heartbeat timeout, as in test_daemon_api."""
    sim_pid = int(re.search(r"hand-sim pid (\d+)", daemon.log()).group(1))
    async with Api(broker, "t1") as api:
        os.kill(sim_pid, signal.SIGSTOP)
        try:
            await api.wait_for(lambda: status_of(broker, "t1")["state"] == "fault", timeout_s=30, what="fault state")
            # Every node's heartbeat goes; the first one noticed faults the rig (wrong_state
            # meanwhile), and once the array's own is noticed the refusal names it.
            for _ in range(60):
                refused = await api.request("tactile_capture", {"device": "tactile_left", "images": 3})
                assert refused["ok"] is False and refused["error"]["code"] in ("wrong_state", "device_fault"), refused
                if refused["error"]["code"] == "device_fault":
                    break
                await asyncio.sleep(0.5)
            assert refused["error"]["code"] == "device_fault", refused
            assert "tactile_left" in refused["error"]["message"] and "heartbeat" in refused["error"]["message"]
        finally:
            os.kill(sim_pid, signal.SIGCONT)
        for _ in range(60):
            reply = await api.request("reset")
            if reply["ok"]:
                break
            await asyncio.sleep(0.5)
        assert status_of(broker, "t1")["state"] == "ready"
        again = await api.ok("tactile_capture", {"device": "tactile_left", "images": 3}, timeout_s=30)
        assert len(again["mean"]) == TAXELS


def _handctl(broker, *args: str, stdin: str = "") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handbus.handctl.main", "calibrate", "tactile", *args,
                           "--mqtt", broker.url("operator"), "--rig-id", "t1", "--timeout", "10", "--no-progress"],
                          input=stdin, capture_output=True, text=True, timeout=180)


def test_handctl_calibrate_tactile_baseline_through_the_daemon(broker, daemon, tmp_path):
    out = tmp_path / "tactile.json"
    done = _handctl(broker, "tactile_left", "--baseline-only", "--out", str(out), stdin="\n")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "tactile_left (through the daemon of rig 't1'):" in done.stdout
    assert "baseline: mean" in done.stdout and "none saturated unloaded" in done.stdout
    assert "take everything off the pad" in done.stderr                       # the operator was asked
    report = json.loads(out.read_text())
    assert len(report["baseline_pa"]) == TAXELS and report["saturated"] == [] and report["checked"] == "baseline"


def test_handctl_calibrate_tactile_full_check_through_the_daemon_prompts_and_judges(broker, daemon):
    # Enter at every prompt, but nobody presses the emulated pad (it is in the daemon's
    # hand-sim child): the three captures come back and the check refuses to judge.
    done = _handctl(broker, "tactile_left", "--images", "3", stdin="\n" * 4)
    assert done.returncode == 1, done.stdout + done.stderr
    assert done.stderr.count("press the whole pad evenly") == 2, done.stderr
    assert "the loads did not reach the pad" in done.stderr, done.stderr


def test_handctl_calibrate_tactile_through_the_daemon_refuses_an_unknown_array(broker, daemon):
    done = _handctl(broker, "ft_left", "--baseline-only", stdin="\n")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "unknown_device" in done.stderr and "tactile_left" in done.stderr
