"""scan, monitor and record through a running hand-daemon (the real one, --sim, as a process)
over a real Mosquitto: the same commands as --direct, answered by the daemon's info command,
its "bus" telemetry and its record_start/record_stop."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from handbus.recording import read_recording
from handbus.handctl.tools.daemon_client import DaemonClient, DaemonError, DaemonUnavailable
from tools_fixtures import REFERENCE_RIG, handctl, stop_process

if shutil.which("mosquitto") is None:
    if os.environ.get("HANDBUS_REQUIRE_MOSQUITTO"):   # set by scripts/test-all.sh (CI)
        raise RuntimeError("HANDBUS_REQUIRE_MOSQUITTO is set but mosquitto is not installed")
    pytest.skip("mosquitto is not installed", allow_module_level=True)

RIG_ID = "toolsrig"
BOOT_TIMEOUT_S = 120.0


def _free_tcp_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    root = tmp_path_factory.mktemp("daemon")
    # A state directory with no local operator credential: this Mosquitto is anonymous and
    # runs as its own user, and handctl rightly refuses to send a credential it found (one an
    # earlier test's embedded-broker daemon made) to a port another user holds.
    saved_state = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(root / "state")
    port = _free_tcp_port()
    conf = root / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
    broker = subprocess.Popen(["mosquitto", "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"mqtt://127.0.0.1:{port}"
    log = open(root / "daemon.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "handbus.daemon.main", "--rig", str(REFERENCE_RIG), "--sim",
                             "--mqtt", url, "--rig-id", RIG_ID, "--recordings-dir", str(root / "recordings")],
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while True:
            assert proc.poll() is None, (root / "daemon.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "hand-daemon did not come up: " + (root / "daemon.log").read_text()[-3000:]
            try:
                status = asyncio.run(_status(url))
            except (DaemonUnavailable, DaemonError):
                status = None
            if status and status.get("state") not in (None, "offline"):
                break
            time.sleep(0.5)
        yield url, root
    finally:
        stop_process(proc)
        log.close()
        stop_process(broker)
        if saved_state is None:
            os.environ.pop("XDG_STATE_HOME", None)
        else:
            os.environ["XDG_STATE_HOME"] = saved_state


async def _status(url: str) -> dict:
    async with DaemonClient(url, rig=RIG_ID, timeout_s=2.0) as client:
        return await client.status(timeout_s=1.0)


def test_scan_through_the_daemon_lists_its_nodes(daemon, tmp_path):
    url, _root = daemon
    res = handctl("scan", "--mqtt", url, "--rig-id", RIG_ID, "--json", lock_dir=tmp_path)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["source"] == "daemon" and doc["rig"] == RIG_ID
    nodes = {n["name"]: n for n in doc["nodes"]}
    assert sorted(nodes) == ["ft_left", "ft_right", "gripper", "table", "tactile_left", "tactile_right"]
    assert nodes["gripper"]["identity"]["product_code"] == 0x402
    assert nodes["ft_left"]["identity"]["serial"] == 10001
    assert all(n["nmt_state"] == "operational" for n in nodes.values())
    # the rig id found on the broker when not given: the one daemon there
    text = handctl("scan", "--mqtt", url, lock_dir=tmp_path)
    assert text.returncode == 0 and "through hand-daemon" in text.stdout and "tactile_right" in text.stdout


def test_monitor_through_the_daemon_shows_its_bus_telemetry(daemon, tmp_path):
    url, _root = daemon
    res = handctl("monitor", "--mqtt", url, "--rig-id", RIG_ID, "--rig", str(REFERENCE_RIG), "--for", "4",
                  "--json", lock_dir=tmp_path)
    assert res.returncode == 0, res.stderr
    samples = [json.loads(line) for line in res.stdout.splitlines() if line.strip()]
    assert len(samples) >= 2
    last = samples[-1]
    assert 0 < last["load"] < 1
    assert last["frames_per_s"].get("FT_SAMPLE_A ft_left", 0) > 0      # named from the rig file
    assert np.all(np.diff([s["seq"] for s in samples]) == 1)


def test_monitor_through_the_daemon_fills_the_id_and_last_columns(daemon, tmp_path):
    """They were always empty through a daemon (issue 13): the daemon now sends each
    message's last frame, and handctl decodes it as --direct does."""
    url, _root = daemon
    res = handctl("monitor", "--mqtt", url, "--rig-id", RIG_ID, "--rig", str(REFERENCE_RIG), "--for", "3",
                  lock_dir=tmp_path)
    assert res.returncode == 0, res.stderr
    block = res.stdout.strip().split("\n\n")[-1]
    rows = {line.split()[0] + " " + line.split()[1]: line for line in block.splitlines()[2:-1]}
    tpdo = rows.get("TPDO1 gripper")
    assert tpdo is not None, block
    assert "0x181" in tpdo and "=" in tpdo.split("0x181", 1)[1], tpdo       # id, then decoded fields
    ft = rows["FT_SAMPLE_A ft_left"]
    assert "0x103" in ft and "=" in ft, ft


def test_record_through_the_daemon(daemon, tmp_path):
    url, root = daemon
    # through a daemon, --out names a directory under the daemon's --recordings-dir
    res = handctl("record", "--mqtt", url, "--rig-id", RIG_ID, "--out", "rec", "--for", "3", lock_dir=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "recorded" in res.stdout and "DROPPED" not in res.stdout
    recording = read_recording(root / "recordings" / "rec")
    m = recording.manifest
    assert m["complete"] and m["dropped"] == 0
    frames = sum(1 for _ in recording.frames())
    assert frames == m["raw"]["frames"] == m["raw"]["pump_frames_in"] + m["raw"]["pump_frames_out"] > 0
    seq = np.asarray(recording.telemetry("ft_left").column("seq"))
    assert seq.size > 0 and np.all(np.diff(seq) == 1)
    # a second stop: the daemon says why not, handctl exits 1 with its message
    again = handctl("record", "--mqtt", url, "--rig-id", RIG_ID, "--stop", lock_dir=tmp_path)
    assert again.returncode == 1 and "not recording" in again.stderr


def test_no_daemon_for_the_rig_is_said_plainly(daemon, tmp_path):
    url, _root = daemon
    res = handctl("scan", "--mqtt", url, "--rig-id", "nobody-here", "--timeout", "1", lock_dir=tmp_path)
    assert res.returncode == 1
    assert "no answer from a hand-daemon for rig 'nobody-here'" in res.stderr
    dead = handctl("scan", "--mqtt", f"mqtt://127.0.0.1:{_free_tcp_port()}", lock_dir=tmp_path)
    assert dead.returncode == 1 and "cannot reach the MQTT broker" in dead.stderr
