"""hand-sim's control socket (handbus/firmware_sim/control_socket.py), on a real MuJoCo world of the
reference rig and a real Unix socket: a test load reaches the sensor before the reply, and
every malformed request is answered with what to fix (the socket keeps serving)."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from handbus.rig_file import load_rig
from handbus.firmware_sim.assembly import build_world
from handbus.firmware_sim.control_socket import SETTLE_S, ControlSocket

REFERENCE_RIG = Path(__file__).resolve().parents[2] / "rigs" / "reference.toml"


@pytest.fixture
def served(tmp_path):
    spec = load_rig(REFERENCE_RIG)
    world = build_world(spec)
    stop = threading.Event()

    def stepping():                      # the emulator's physics thread, as fast as it goes
        while not stop.is_set():
            world.step(4)

    thread = threading.Thread(target=stepping, daemon=True)
    thread.start()
    control = ControlSocket(tmp_path / "control.sock", spec, world).start()
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    conn.settimeout(20)
    conn.connect(str(control.path))
    lines = conn.makefile("rwb")

    def ask(request) -> dict:
        lines.write((request if isinstance(request, bytes) else json.dumps(request).encode()) + b"\n")
        lines.flush()
        return json.loads(lines.readline())

    try:
        yield ask, world
    finally:
        conn.close()
        control.close()
        stop.set()
        thread.join(5)
    assert not control.path.exists()


def test_a_load_is_on_the_sensor_when_the_reply_comes(served):
    ask, world = served
    wrench = [2.0, -1.0, 15.0, 0.02, -0.03, 0.01]
    before = world.time
    reply = ask({"op": "ft_load", "node": "ft_left", "wrench": wrench})
    assert reply["ok"] and reply["node"] == "ft_left" and reply["wrench"] == wrench, reply
    assert reply["sim_time"] >= before + SETTLE_S
    with world.lock:
        felt = world.ft_wrench("ft_left")
    assert np.allclose(felt, wrench, atol=0.05 * max(abs(v) for v in wrench)), felt
    cleared = ask({"op": "ft_unload", "node": "ft_left"})
    assert cleared["ok"] and cleared["wrench"] == [0.0] * 6
    # Taking a 15 N load frame off lets the free (unpowered) finger ring for a moment (seen
    # once in CI: 0.65 N left at the reply): the reading must come back to zero within 0.5 s
    # of simulated time, not necessarily by the reply.
    released, hang_guard = cleared["sim_time"], time.monotonic() + 30.0
    while True:
        with world.lock:
            felt, now = world.ft_wrench("ft_left"), world.time
        if np.all(np.abs(felt) < 0.5) or now > released + 0.5 or time.monotonic() > hang_guard:
            break
    assert np.all(np.abs(felt) < 0.5), (felt, now - released)


@pytest.mark.parametrize("request_, says", [
    ({"op": "ft_load", "node": "ft_middle", "wrench": [0] * 6}, "ft_left, ft_right"),
    ({"op": "ft_load", "node": "gripper", "wrench": [0] * 6}, "no F/T node 'gripper'"),
    ({"op": "ft_load", "node": "ft_left", "wrench": [0] * 5}, "6 finite numbers"),
    ({"op": "ft_load", "node": "ft_left", "wrench": [0, 0, True, 0, 0, 0]}, "6 finite numbers"),
    ({"op": "ft_load", "node": "ft_left"}, "6 finite numbers"),
    ({"op": "push"}, "ops are ping, ft_load, ft_unload"),
    ([1, 2], "JSON object"),
    (b"{not json", "not JSON"),
])
def test_malformed_requests_are_answered_with_what_to_fix(served, request_, says):
    ask, _ = served
    reply = ask(request_)
    assert reply["ok"] is False and says in reply["error"], reply
    assert ask({"op": "ping"})["ok"]                    # still serving on the same connection
