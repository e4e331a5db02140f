"""hand-daemon when things go wrong: the broker dies mid-jog, SIGTERM mid-motion, and the
embedded broker when no --mqtt is given. Each test boots its own daemon on the emulated rig."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import uuid

import pytest

from daemon_fixtures import REFERENCE_RIG, Api, DaemonProcess, cli_request, status_of
from mosquitto import Mosquitto, free_tcp_port


def _drain(sock: socket.socket, into: list[str]) -> list[str]:
    """Append every datagram waiting on the (non-blocking) notify socket to ``into``."""
    with contextlib.suppress(BlockingIOError):
        while True:
            into.append(sock.recv(4096).decode())
    return into


@pytest.fixture
def own_broker(tmp_path):
    m = Mosquitto(tmp_path / "mosquitto").start()
    yield m
    m.stop()


async def test_broker_going_away_keeps_the_loop_and_the_dead_man_stops_the_jog(own_broker, tmp_path):
    broker = own_broker
    daemon = DaemonProcess(broker, "f1", tmp_path)
    try:
        daemon.wait_ready()
        async with Api(broker, "f1") as api:
            await api.subscribe("telemetry/loop")
            await api.ok("arm")
            await api.ok("enable", {"device": "gripper"})
            await api.wait_for(lambda: api.telemetry("loop"), what="loop telemetry")
            before = api.telemetry("loop")[-1]
            await api.ok("jog", {"axis": "gripper", "velocity": 20.0, "hold_s": 1.0})
            broker.stop()                     # kill -9 the broker while the gripper moves
        await asyncio.sleep(4.0)              # the jog's hold runs out while nobody can renew it
        assert daemon.proc.poll() is None
        broker.start()                        # same port, empty: nothing retained
        status = await asyncio.get_running_loop().run_in_executor(None, daemon.wait_armed_status)
        assert status["state"] == "armed" and status["active"] == []   # the jog stopped itself
        async with Api(broker, "f1") as api:
            await api.subscribe("telemetry/gripper")
            await api.subscribe("telemetry/loop")
            # Telemetry resumes with the seq numbers counted on through the outage (a 1 Hz stream).
            await api.wait_for(lambda: api.telemetry("gripper") and api.telemetry("loop")
                               and api.telemetry("loop")[-1]["seq"] >= before["seq"] + 4, what="telemetry resumed")
            after = api.telemetry("loop")[-1]
            gripper = api.telemetry("gripper")[-1]
            assert abs(gripper["velocity"]) < 0.5 and gripper["state"] == "OPERATION_ENABLED"
            # The loop ran all along: it counted hundreds of periods while the broker was away.
            assert after["iterations"] > before["iterations"] + 200
            info = await api.ok("info")
            assert info["mqtt"]["connects"] >= 2 and info["mqtt"]["disconnects"] >= 1
    finally:
        assert daemon.terminate() == 0, daemon.log()


async def test_sigterm_mid_motion_stops_the_axes_and_exits_0(own_broker, tmp_path):
    broker = own_broker
    # systemd's side of sd_notify: an abstract-namespace datagram socket.
    notify_name = f"hand-daemon-test-{uuid.uuid4().hex}"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind("\0" + notify_name)
    notify.settimeout(0)
    daemon = DaemonProcess(broker, "f2", tmp_path, env={"NOTIFY_SOCKET": "@" + notify_name, "WATCHDOG_USEC": "1000000"})
    notes_so_far: list[str] = []
    try:
        daemon.wait_ready()
        async with Api(broker, "f2") as api:
            await api.subscribe("telemetry/gripper")
            await api.subscribe("status")
            await api.jog_gripper()
            await api.wait_for(lambda: api.telemetry("gripper") and (api.telemetry("gripper")[-1]["velocity"] or 0) > 10,
                               what="moving")
            notes = await api.wait_for(lambda: _drain(notify, notes_so_far).count("WATCHDOG=1") >= 2 and notes_so_far,
                                       what="two watchdog pings")
            assert (await api.ok("jog", {"axis": "gripper", "velocity": 20.0, "hold_s": 2.0}))["renewed"]
            daemon.proc.terminate()           # SIGTERM while the gripper runs at 20 rad/s
            await api.wait_for(lambda: any(m["state"] == "offline" for m in api.messages.get("status", [])),
                               timeout_s=30, what="offline status")
            code = await asyncio.get_running_loop().run_in_executor(None, daemon.proc.wait, 30)
        assert code == 0, daemon.log()
        last = api.telemetry("gripper")[-1]
        # Quick stop, then disable: the drive's power stage is off before the daemon let go.
        assert last["state"] in ("SWITCH_ON_DISABLED", "QUICK_STOP_ACTIVE"), last
        assert status_of(broker, "f2")["state"] == "offline"
        _drain(notify, notes)
        assert notes[0] == "READY=1" and notes[-1] == "STOPPING=1", notes
        assert set(notes[1:-1]) == {"WATCHDOG=1"}, notes     # pinged every 0.5 s while it ran
    finally:
        daemon.terminate()
        notify.close()


def test_recording_survives_sigterm_complete_and_readable(own_broker, tmp_path):
    pytest.importorskip("handbus.recording", reason="the Recorder (handbus.recording) is not in this tree yet")
    import can
    broker = own_broker
    record_dir = tmp_path / "rec"
    daemon = DaemonProcess(broker, "f3", tmp_path, "--record", str(record_dir))
    try:
        daemon.wait_ready()
        assert cli_request(broker, "operator", "f3", "arm")["ok"]
        assert cli_request(broker, "operator", "f3", "enable", '{"device": "gripper"}')["ok"]
        assert cli_request(broker, "operator", "f3", "jog", '{"axis": "gripper", "velocity": 20, "hold_s": 2}')["ok"]
        time.sleep(1.0)                        # mid-motion (the hold is 2 s of loop time)
    finally:
        assert daemon.terminate() == 0, daemon.log()
    from handbus.recording import read_recording
    recording = read_recording(record_dir)
    assert recording.manifest["complete"] is True, recording.manifest
    frames = list(can.LogReader(str(recording.raw_path)))     # standard python-can tooling
    assert len(frames) > 1000
    assert {"gripper", "ft_left", "tactile_left"} <= set(recording.devices)
    for device in recording.devices:
        seqs = recording.telemetry(device).column("seq").to_pylist()
        assert seqs and seqs == list(range(seqs[0], seqs[0] + len(seqs))), device
    velocity = recording.telemetry("gripper").column("velocity").to_pylist()
    assert max(v for v in velocity if v == v) > 5.0          # it was recorded moving (NaN: no reading)


def test_embedded_broker_when_no_mqtt_url(tmp_path):
    pytest.importorskip("handbus.mqtt_broker")
    port = free_tcp_port()
    log = open(tmp_path / "daemon.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "handbus.daemon.main", "--rig", str(REFERENCE_RIG), "--sim",
                             "--rig-id", "e1", "--broker-port", str(port), "-v"], stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "HANDBUS_LOCK_DIR": str(tmp_path / "locks"),
                                 "XDG_STATE_HOME": str(tmp_path / "state")})
    try:
        status = None
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            time.sleep(0.3)
            out = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-V", "mqttv5", "-t",
                                  "handbus/v1/e1/status", "-C", "1", "-W", "1"], capture_output=True, text=True)
            if out.stdout.strip():
                status = json.loads(out.stdout)
                if status["state"] == "ready":
                    break
            assert proc.poll() is None, (tmp_path / "daemon.log").read_text()[-3000:]
        assert status and status["state"] == "ready", (tmp_path / "daemon.log").read_text()[-3000:]
        # Commands need the local operator credential the daemon made (docs/security.md).
        credential = json.loads((tmp_path / "state" / "handbus" / "operator.json").read_text())
        login = ["-u", credential["username"], "-P", credential["password"]]
        reply_topic = f"handbus/v1/e1/reply/{credential['username']}/cli"
        sub = subprocess.Popen(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-V", "mqttv5", *login, "-i", "cli",
                                "-t", reply_topic, "-C", "1", "-W", "10"], stdout=subprocess.PIPE, text=True)
        time.sleep(0.4)
        subprocess.run(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(port), "-V", "mqttv5", *login,
                        "-t", "handbus/v1/e1/cmd/arm",
                        "-m", "{}", "-D", "publish", "response-topic", reply_topic], check=True)
        out, _ = sub.communicate(timeout=20)
        assert json.loads(out)["result"]["state"] == "armed"
    finally:
        proc.terminate()
        assert proc.wait(30) == 0, (tmp_path / "daemon.log").read_text()[-3000:]
        log.close()
