"""Faults recover (issue 12, item 7; issue 18, item 5), on the real hand-daemon --sim:

- the hand-sim child killed with -9 is seen at once (the daemon awaits the child's exit,
  it does not wait for heartbeats to time out), the rig faults naming it, the child is
  restarted with backoff (each try logged), and ``reset`` brings the rig back to ready, able
  to move, without restarting the daemon;
- when the child cannot be restarted (here: its rig file broken after start-up), every
  try is logged and the daemon exits non-zero, for the service manager to restart it;
- a rig file hand-sim rejects at start-up ends hand-daemon --sim at once with the child's
  exit status and message, not with "did not get ready within 60 s"."""

from __future__ import annotations

import asyncio
import re
import shutil
import signal
import os
import subprocess
import sys
from pathlib import Path

from daemon_fixtures import REFERENCE_RIG, Api, DaemonProcess, broker, status_of, wait_until  # noqa: F401

STOPPED = ("QUICK_STOP_ACTIVE", "SWITCH_ON_DISABLED")


def sim_pid(d: DaemonProcess) -> int:
    """The running hand-sim child's pid, from the daemon's log (its latest start)."""
    pids = re.findall(r"hand-sim pid (\d+) on udp_multicast", d.log_path.read_text(errors="replace"))
    assert pids, d.log()
    return int(pids[-1])


def copy_rig(tmp_path: Path) -> Path:
    """The reference rig in a directory of its own (with its calibration files), to edit."""
    shutil.copytree(REFERENCE_RIG.parent / "calibration", tmp_path / "calibration")
    rig = tmp_path / "reference.toml"
    shutil.copy(REFERENCE_RIG, rig)
    return rig


def break_model(rig: Path) -> None:
    text = rig.read_text()
    assert 'model = "reference_rig.xml"' in text
    rig.write_text(text.replace('model = "reference_rig.xml"', 'model = "no_such_model.xml"'))


async def test_a_killed_emulator_is_seen_restarted_and_reset_brings_the_rig_back(broker, tmp_path):
    d = DaemonProcess(broker, "rec1", tmp_path)
    try:
        d.wait_ready()
        async with Api(broker, "rec1") as api:
            await api.subscribe("telemetry/gripper")
            await api.subscribe("events/fault")
            await api.jog_gripper()
            first = sim_pid(d)
            os.kill(first, signal.SIGKILL)
            # Seen as the child's exit, not as a heartbeat timeout: the fault names hand-sim
            # and how it ended (the heartbeats of its nodes time out only 2 s later).
            fault = await api.wait_for(lambda: [e for e in api.messages.get("events/fault", [])
                                                if e.get("device") == "hand-sim"], what="the hand-sim fault event")
            assert "killed by SIGKILL" in fault[0]["reason"], fault
            status = await wait_until(lambda: (s := status_of(broker, "rec1")) and s["state"] == "fault" and s,
                                      "status fault", 20)
            assert "hand-sim" in status["reason"] and "killed by SIGKILL" in status["reason"], status
            # Restarted with backoff, each try logged.
            await wait_until(lambda: "hand-sim restarted (try 1" in d.log_path.read_text(errors="replace"),
                             "the emulator restarted", 60)
            log = d.log_path.read_text(errors="replace")
            assert "hand-sim restart 1 of 5 in 0.5 s" in log, d.log()
            assert sim_pid(d) != first
            # reset: the rebooted nodes are configured and started again; refused (and said
            # why) while their heartbeats are only coming back.
            for _ in range(100):
                reply = await api.request("reset")
                if reply["ok"]:
                    break
                assert reply["error"]["code"] == "device_fault", reply
                await asyncio.sleep(0.3)
            assert reply["ok"] and reply["result"]["state"] == "ready", reply
            # Then the gripper is usable again: the same steps as test_daemon_bus_events'
            # assert_reset_and_usable after its reset, spelled out here because this reset
            # retries while the rebooted nodes' heartbeats come back.
            info = await api.ok("info")
            assert all(node["fault"] is None for node in info["nodes"]), info["nodes"]
            assert (await api.ok("arm"))["state"] == "armed"
            await api.ok("enable", {"device": "gripper"})
            seen = len(api.telemetry("gripper"))
            start = api.telemetry("gripper")[-1]["position"]
            await api.ok("jog", {"axis": "gripper", "velocity": -20.0, "hold_s": 1.0})
            await api.wait_for(lambda: any((m["velocity"] or 0) < -10 or m["position"] < start - 1.0
                                           for m in api.telemetry("gripper")[seen:]),
                               timeout_s=40, what="moving again after the emulator's restart and reset")
            back = [e for e in api.messages["events/fault"] if "was restarted (try 1)" in e.get("reason", "")]
            assert back and back[0]["device"] == "hand-sim", api.messages["events/fault"]
            # And again: the watch goes on after a restart (a second kill is seen the same way).
            second = sim_pid(d)
            os.kill(second, signal.SIGKILL)
            await api.wait_for(lambda: len([e for e in api.messages["events/fault"] if e.get("device") == "hand-sim"
                                            and "killed by SIGKILL" in e["reason"]]) == 2,
                               what="the second exit seen")
            await wait_until(lambda: d.log_path.read_text(errors="replace").count("hand-sim restarted (try 1") == 2,
                             "the emulator restarted again", 60)
            for _ in range(100):
                reply = await api.request("reset")
                if reply["ok"]:
                    break
                await asyncio.sleep(0.3)
            assert reply["ok"] and reply["result"]["state"] == "ready", reply
        assert d.proc.poll() is None          # the same daemon all along
    finally:
        assert d.terminate() == 0, d.log()


def test_an_emulator_that_cannot_be_restarted_makes_the_daemon_exit_non_zero(broker, tmp_path):
    rig = copy_rig(tmp_path)
    d = DaemonProcess(broker, "rec2", tmp_path, "--rig", str(rig))
    try:
        d.wait_ready()
        break_model(rig)                      # every restart of hand-sim now fails
        os.kill(sim_pid(d), signal.SIGKILL)
        code = d.proc.wait(120)               # 5 tries, 15.5 s of backoff: a guard against a hang
        log = d.log_path.read_text(errors="replace")
        assert code == 1, d.log()
        for attempt in range(1, 6):
            assert f"hand-sim restart {attempt} of 5 failed" in log, log
        assert "no_such_model.xml" in log and "could not be restarted in 5 tries" in log, log
        assert "cannot recover" in log, log
    finally:
        d.terminate()


def test_a_rig_hand_sim_rejects_ends_the_daemon_at_once_with_the_childs_exit_and_message(tmp_path):
    rig = copy_rig(tmp_path)
    break_model(rig)
    out = subprocess.run([sys.executable, "-m", "handbus.daemon.main", "--rig", str(rig), "--sim",
                          "--mqtt", "mqtt://127.0.0.1:1", "--rig-id", "rec3"],
                         capture_output=True, text=True, timeout=55,   # a guard: the old code waited 60 s
                         env={**os.environ, "HANDBUS_LOCK_DIR": str(tmp_path / "locks")})
    assert out.returncode != 0, out
    assert "hand-sim exited during start-up (exit status 2)" in out.stderr, out.stderr
    assert "no_such_model.xml" in out.stderr and "not found" in out.stderr, out.stderr
    assert "did not get ready" not in out.stderr, out.stderr
