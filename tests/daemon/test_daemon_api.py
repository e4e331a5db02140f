"""hand-daemon as a process on the emulated rig, behind a real Mosquitto with the shipped
ACL: the API from outside (mosquitto_pub/mosquitto_sub) and from aiomqtt."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys

import pytest

from daemon_fixtures import broker, daemon  # noqa: F401 (fixtures)
from daemon_fixtures import Api, DaemonProcess, cli_request, status_of

STANDSTILL_RAD_S = 10.0 * 2 * 3.141592653589793 / 60.0 + 0.01   # the emulated amp's window, 10 rpm
JOG = {"axis": "gripper", "velocity": 20.0, "hold_s": 0.6}


def test_status_retained_and_info_from_the_command_line_tools(broker, daemon):
    status = status_of(broker, "t1")
    assert status["api"] == 1 and status["rig"] == "t1" and status["state"] == "ready"
    assert status["pid"] == daemon.proc.pid and status["recording"] is False
    reply = cli_request(broker, "operator", "t1", "info")
    assert reply["ok"], reply
    nodes = {n["name"]: n for n in reply["result"]["nodes"]}
    assert set(nodes) == {"gripper", "table", "ft_left", "ft_right", "tactile_left", "tactile_right"}
    assert nodes["gripper"]["nmt_state"] == "OPERATIONAL" and nodes["gripper"]["identity"]["serial"] > 0
    assert {c["name"] for c in reply["result"]["controllers"]} == {
        "force_servo", "slip_grasp", "handover_giver", "pid_grasp", "fuzzy_slip", "tactile_slip"}


def test_bad_input_gets_an_error_reply_nothing_moves_and_the_daemon_keeps_running(broker, daemon):
    cases = [
        ("jog", '{"axis": "gripper", "velocity": ', "bad_json"),
        ("jog", "[1, 2]", "bad_json"),           # not an object (docs/mqtt_api.md)
        ("wiggle", "{}", "unknown_command"),
        ("jog", '{"axis": "gripper", "velocity": 5.0}', "not_armed"),
    ]
    for command, payload, code in cases:
        reply = cli_request(broker, "operator", "t1", command, payload)
        assert reply is not None and reply["ok"] is False, (command, payload, reply)
        assert reply["error"]["code"] == code, reply
        assert len(reply["error"]["message"]) > 20
    armed = cli_request(broker, "operator", "t1", "arm")
    assert armed["ok"], armed
    armed_cases = [
        ('{"axis": "gripper", "velocity": 301}', "bad_params", "300"),       # rig file limit
        ('{"axis": "gripper", "velocity": 5, "hold_s": 5}', "bad_params", "hold_s"),
        ('{"axis": "thumb", "velocity": 5}', "unknown_device", "gripper"),
        ('{"axis": "table", "to": 0.5}', "wrong_state", "enable"),
        ('{"axis": "gripper", "velocity": "fast"}', "bad_params", "velocity"),
    ]
    for payload, code, hint in armed_cases:
        reply = cli_request(broker, "operator", "t1", "jog", payload)
        assert reply["ok"] is False and reply["error"]["code"] == code, (payload, reply)
        assert hint in reply["error"]["message"], reply
    reply = cli_request(broker, "operator", "t1", "set_params", '{"force": 99}')
    assert reply["error"]["code"] == "bad_params" and "10" in reply["error"]["message"]
    info = cli_request(broker, "operator", "t1", "info")["result"]
    assert info["active"] == [] and info["state"] == "armed"      # nothing ever started
    assert cli_request(broker, "operator", "t1", "disarm")["ok"]
    assert daemon.proc.poll() is None


async def test_motion_needs_arm_then_jog_moves_and_the_dead_man_stops_it(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.subscribe("telemetry/gripper")
        refused = await api.request("jog", JOG)
        assert refused["error"]["code"] == "not_armed"
        assert (await api.request("enable", {"device": "gripper"}))["error"]["code"] == "not_armed"
        await api.ok("arm")
        await api.ok("enable", {"device": "gripper"})
        start = await api.wait_for(lambda: api.telemetry("gripper") and api.telemetry("gripper")[-1]["state"]
                                   == "OPERATION_ENABLED" and api.telemetry("gripper")[-1], what="enabled in telemetry")
        result = await api.ok("jog", JOG)
        assert result["renewed"] is False
        moving = await api.wait_for(lambda: any(m["velocity"] and m["velocity"] > 10.0
                                                for m in api.telemetry("gripper")[-5:]), what="gripper at speed")
        assert moving
        assert status_of(broker, "t1")["state"] == "running"
        # No renewal: the dead-man brings the axis back to rest by itself.
        await api.wait_for(lambda: abs(api.telemetry("gripper")[-1]["velocity"]) < 0.5
                           and status_of(broker, "t1")["state"] == "armed", what="dead-man stop")
        end = api.telemetry("gripper")[-1]
        # 20 rad/s for 0.6 s of loop time; the emulator may lag wall time on a loaded machine
        assert end["position"] - start["position"] > 0.5
        seqs = [m["seq"] for m in api.telemetry("gripper")]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        await api.ok("disarm")


def test_a_viewer_publishing_a_command_gets_nothing_executed(broker, daemon):
    before = cli_request(broker, "operator", "t1", "info")["result"]["mqtt"]["requests"]
    assert cli_request(broker, "viewer", "t1", "arm", timeout_s=3) is None
    assert cli_request(broker, "viewer", "t1", "info", timeout_s=3) is None
    info = cli_request(broker, "operator", "t1", "info")["result"]
    assert info["state"] == "ready"                         # the viewer's arm never arrived
    assert info["mqtt"]["requests"] == before + 1           # only the operator's info request
    log = broker.log.read_text(errors="replace")
    assert "Denied PUBLISH from" in log and "viewer" in log


async def test_estop_is_accepted_in_every_state_and_needs_a_reset(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.subscribe("telemetry/gripper")
        await api.subscribe("events/state")
        assert (await api.ok("estop"))["state"] == "estop"          # from ready
        assert (await api.request("arm"))["error"]["code"] == "wrong_state"
        await api.ok("reset")
        await api.ok("arm")
        assert (await api.ok("estop"))["state"] == "estop"          # from armed
        await api.ok("reset")
        await api.ok("arm")
        await api.ok("enable", {"device": "gripper"})
        await api.ok("jog", {**JOG, "hold_s": 2.0})
        await api.wait_for(lambda: api.telemetry("gripper") and (api.telemetry("gripper")[-1]["velocity"] or 0) > 10,
                           what="moving")
        assert (await api.ok("estop", {"reason": "test"}))["state"] == "estop"   # from running
        # The quick stop ramps down to the drive's standstill window (10 rpm, 1.05 rad/s) and
        # then switches the power stage off.
        await api.wait_for(lambda: abs(api.telemetry("gripper")[-1]["velocity"]) < STANDSTILL_RAD_S
                           and api.telemetry("gripper")[-1]["state"] == "SWITCH_ON_DISABLED", what="quick stop")
        assert (await api.request("jog", JOG))["error"]["code"] == "not_armed"
        await api.ok("reset")
        def states():
            return [(m["old"], m["new"]) for m in api.messages.get("events/state", [])]
        await api.wait_for(lambda: states() and states()[-1] == ("estop", "ready"), what="state events")
        history = states()
        assert ("armed", "running") in history and ("running", "estop") in history, str(history)


async def test_grasp_holds_the_force_and_release_opens(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.subscribe("telemetry/ft_left")
        await api.ok("arm")
        await api.ok("enable", {"device": "gripper"})
        await api.ok("select_controller", {"name": "force_servo"})
        # Generous for a loaded machine, where the emulator runs slower than real time.
        await api.ok("set_params", {"close_timeout": 60.0})
        result = await api.ok("grasp", {"force": 2.0}, timeout_s=120)
        assert result["controller"] == "force_servo" and result["force_target"] == 2.0
        await api.wait_for(lambda: len(api.telemetry("ft_left")) > 10 and all(
            abs(m["fz"] - 2.0) < 0.3 for m in api.telemetry("ft_left")[-10:]), timeout_s=60, what="Fz held at 2 N")
        assert status_of(broker, "t1")["controller"] == "force_servo"
        assert (await api.request("tare", {"device": "ft_left"}))["error"]["code"] == "busy"
        await api.ok("release")
        await api.wait_for(lambda: api.telemetry("ft_left")[-1]["fz"] < 0.2, timeout_s=60, what="fingers open")
        await api.ok("disarm")


def _handctl_daemon(broker, *words: str) -> subprocess.CompletedProcess:
    """`handctl daemon WORDS` as the README runs it: default --timeout."""
    return subprocess.run([sys.executable, "-m", "handbus.handctl.main", "daemon", *words,
                           "--mqtt", broker.url("operator"), "--rig-id", "t1"],
                          capture_output=True, text=True, timeout=300)


def test_the_readme_grasp_from_the_shell_waits_for_the_long_command(broker, daemon):
    """`handctl daemon grasp force=2.0` answers when the grasp has settled (seconds, more than
    the 5 s that tell whether a daemon is there): with the default --timeout it must wait."""
    for words in (["set_params", "close_timeout=60"], ["arm"]):
        done = _handctl_daemon(broker, *words)
        assert done.returncode == 0, done.stderr
    try:
        done = _handctl_daemon(broker, "grasp", "force=2.0")
        assert done.returncode == 0, done.stderr
        assert "force_target: 2.0" in done.stdout, done.stdout
    finally:
        assert _handctl_daemon(broker, "release").returncode == 0
        assert _handctl_daemon(broker, "disarm").returncode == 0


def test_two_daemons_on_one_broker_never_see_each_others_commands(broker, daemon, tmp_path):
    other = DaemonProcess(broker, "t2", tmp_path)
    try:
        other.wait_ready()
        before = cli_request(broker, "operator", "t1", "info")["result"]["mqtt"]["requests"]
        assert cli_request(broker, "operator", "t2", "arm")["ok"]
        assert status_of(broker, "t2")["state"] == "armed"
        assert status_of(broker, "t1")["state"] == "ready"
        after = cli_request(broker, "operator", "t1", "info")["result"]["mqtt"]["requests"]
        assert after == before + 1                          # only its own info request
        assert cli_request(broker, "operator", "t2", "disarm")["ok"]
    finally:
        assert other.terminate() == 0, other.log()
    assert status_of(broker, "t2")["state"] == "offline"


def test_telemetry_streams_carry_seq_and_rig_time(broker, daemon):
    out = subprocess.run(["mosquitto_sub", *broker.auth("viewer"), "-t", "handbus/v1/t1/telemetry/+", "-v",
                          "-W", "4"], capture_output=True, text=True)
    by_device: dict[str, list[dict]] = {}
    for line in out.stdout.splitlines():
        topic, _, body = line.partition(" ")
        by_device.setdefault(topic.rsplit("/", 1)[1], []).append(json.loads(body))
    assert set(by_device) >= {"gripper", "table", "ft_left", "ft_right", "tactile_left", "tactile_right", "bus", "loop"}
    for device, messages in by_device.items():
        seqs = [m["seq"] for m in messages]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), device
        times = [m["t"] for m in messages]
        assert times == sorted(times), device
    ft = by_device["ft_left"][-1]
    assert set(ft) >= {"fx", "fy", "fz", "mx", "my", "mz", "saturated"}
    bus = by_device["bus"][-1]
    assert 0 < bus["load"] < 1 and bus["frames_per_s"]["TPDO1 node 1"] > 0 and "tx_dropped" in bus["errors"]
    loop = by_device["loop"][-1]
    assert loop["rate_hz"] > 0 and "overruns" in loop and "period_error_p99_s" in loop


async def test_a_stalled_daemon_reports_overruns_as_an_event(broker, daemon):
    """Short freezes of the daemon (SIGSTOP/SIGCONT, 15 ms each, far below any heartbeat or
    watchdog timeout): a freeze that lands while a period is doing its work makes that work
    take longer than the 2 ms period, an overrun. The daemon must publish it on events/overrun
    (count since the last report, running total, the period) and count it in the loop stream.
    Where a freeze lands is chance: an idle loop works well under 1 % of each period (about
    one freeze in 300 landed mid-work in six runs here), so the test freezes until the event
    arrives, up to 4000 times (about 90 s; at 1 in 300 the chance of no hit is 2e-6). The rig is
    armed for it, so its loop works every period (a ready rig idles: every fifth period,
    daemon/idle_clock.py), and must stay armed all along, then ready once disarmed."""
    async with Api(broker, "t1") as api:
        await api.ok("arm")
        await api.subscribe("events/overrun")
        await api.subscribe("telemetry/loop")
        await api.wait_for(lambda: api.telemetry("loop"), what="loop telemetry")
        before = api.telemetry("loop")[-1]["overruns"]
        for _ in range(4000):
            os.kill(daemon.proc.pid, signal.SIGSTOP)
            await asyncio.sleep(0.015)
            os.kill(daemon.proc.pid, signal.SIGCONT)
            await asyncio.sleep(0.005)
            if api.messages.get("events/overrun"):
                break
        event = (await api.wait_for(lambda: api.messages.get("events/overrun"), timeout_s=20,
                                    what="an overrun event"))[-1]
        assert event["kind"] == "overrun" and event["count"] >= 1 and event["total"] > before
        assert event["period_s"] == pytest.approx(0.002)
        await api.wait_for(lambda: api.telemetry("loop")[-1]["overruns"] >= event["total"], timeout_s=20,
                           what="the loop stream counting the overruns")
        assert status_of(broker, "t1")["state"] == "armed"
        await api.ok("disarm")
        assert status_of(broker, "t1")["state"] == "ready"


async def test_a_device_fault_takes_the_rig_to_fault_until_an_explicit_reset(broker, daemon):
    """The emulator frozen (SIGSTOP) for longer than the heartbeat timeout: every node's
    heartbeat is lost, a real device fault; motion is refused until reset, and reset is
    refused while the cause lasts."""
    sim_pid = int(re.search(r"hand-sim pid (\d+)", daemon.log()).group(1))
    async with Api(broker, "t1") as api:
        await api.subscribe("events/fault")
        # The daemon is shared by this module's tests: on a loaded machine an earlier one may
        # have left it in fault (an RPDO watchdog EMCY); start this one from ready.
        for _ in range(60):
            if status_of(broker, "t1")["state"] in ("ready", "armed"):
                break
            await api.request("reset")
            await asyncio.sleep(0.5)
        await api.request("disarm")
        await api.ok("arm")
        os.kill(sim_pid, signal.SIGSTOP)
        try:
            await api.wait_for(lambda: status_of(broker, "t1")["state"] == "fault", timeout_s=30, what="fault state")
            refused = await api.request("jog", JOG)
            assert refused["error"]["code"] == "not_armed" and "fault" in refused["error"]["message"]
            assert (await api.request("arm"))["error"]["code"] == "wrong_state"
            still = await api.request("reset")
            assert still["error"]["code"] == "device_fault" and "heartbeat" in still["error"]["message"]
        finally:
            os.kill(sim_pid, signal.SIGCONT)
        faults = await api.wait_for(lambda: api.messages.get("events/fault"), what="fault event")
        assert any("heartbeat" in f["reason"] for f in faults)

        async def reset_once_heartbeats_are_back():
            reply = await api.request("reset")
            return reply["ok"] and reply["result"]["state"] == "ready"
        for _ in range(60):
            if await reset_once_heartbeats_are_back():
                break
            await asyncio.sleep(0.5)
        assert status_of(broker, "t1")["state"] == "ready"
        await api.ok("arm")                                  # usable again
        await api.ok("disarm")
