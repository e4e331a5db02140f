"""Non-interactive `handctl jog` on the emulated rig and against hand-sim with --direct, the
refusals, and --direct refused while another process holds the bus lock. Plus the jog's
pure parts: the key decoder, the dead-man and the speed clamp (clock injected)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handbus.bus.bus_lock import bus_key
from handbus.handctl.main import main
from handbus.handctl.jog.jog_session import DeadMan, JogSession
from handbus.handctl.jog.keys import decode
from handbus.bus.config import free_udp_port

REPO = Path(__file__).resolve().parents[2]
RIG = REPO / "rigs" / "reference.toml"


def _moved(stdout: str) -> float:
    return float(re.search(r"moved ([+-][\d.]+) rad", stdout).group(1))


# -- pure parts ---------------------------------------------------------------------------------
def test_decode_keys_and_split_escape_sequences():
    assert decode(b"l\x1b[C\x1b[D \x03q") == (["l", "right", "left", "space", "ctrl-c", "q"], b"")
    keys, rest = decode(b"h\x1b[")
    assert keys == ["h"] and rest == b"\x1b["
    assert decode(rest + b"A") == (["up"], b"")


def test_dead_man_follows_the_autorepeat():
    d = DeadMan(initial_timeout_s=0.7, repeat_timeout_s=0.15)
    d.press(+1, 0.0)
    assert d.active_direction(0.6) == 1           # before the terminal's repeat delay
    d.press(+1, 0.6)                              # the first repeat
    d.press(+1, 0.63)
    assert d.active_direction(0.75) == 1
    assert d.active_direction(0.79) == 0          # 0.16 s without a repeat: released
    d.press(-1, 1.0)
    assert d.active_direction(1.5) == -1 and d.active_direction(1.71) == 0
    d.press(+1, 2.0)
    d.release()                                   # space
    assert d.active_direction(2.01) == 0


def test_speed_steps_are_clamped_at_max_velocity():
    s = JogSession("gripper", 8.0, speed=5.0)
    assert not s.clamped
    assert "clamped to max_velocity 8" in s.on_key("up", 0).message and s.speed == 8.0
    assert "clamped" in s.on_key("+", 0).message and s.speed == 8.0
    s.on_key("down", 0)
    assert s.speed == 5.0
    s.on_key("l", 1.0)
    assert s.setpoint(1.1) == 5.0
    assert s.on_key("q", 1.2).quit and s.setpoint(1.2) == 0.0
    assert JogSession("g", 3.0, speed=10.0).speed == 3.0
    unlimited = JogSession("g", float("inf"), speed=10.0)    # through a daemon, no --rig: it limits
    unlimited.on_key("up", 0)
    assert unlimited.speed == 20.0 and not unlimited.clamped


# -- the command on --sim -------------------------------------------------------------------------
def test_timed_jog_moves_about_v_times_t(capsys):
    assert main(["jog", "servo", "gripper", "--sim", "--velocity", "5", "--for", "1"]) == 0
    assert _moved(capsys.readouterr().out) == pytest.approx(5.0, rel=0.05)
    assert main(["jog", "servo", "gripper", "--sim", "--velocity", "-3", "--for", "0.5"]) == 0
    assert _moved(capsys.readouterr().out) == pytest.approx(-1.5, rel=0.05)


def test_timed_jog_refusals(capsys):
    assert main(["jog", "servo", "gripper", "--sim", "--velocity", "400", "--for", "1"]) == 2
    assert "exceeds gripper's max_velocity 300 rad/s" in capsys.readouterr().err
    assert main(["jog", "servo", "gripper", "--sim", "--velocity", "4"]) == 2
    assert "go together" in capsys.readouterr().err
    assert main(["jog", "servo", "table", "--sim", "--velocity", "4", "--for", "1"]) == 2
    assert "'table' is a ball_screw_table, not a servo" in capsys.readouterr().err


def test_interactive_jog_needs_a_terminal(capsys, monkeypatch):
    r, w = os.pipe()
    monkeypatch.setattr(sys, "stdin", os.fdopen(r))
    try:
        assert main(["jog", "servo", "gripper", "--sim"]) == 2
    finally:
        os.close(w)
    assert "--velocity V --for T" in capsys.readouterr().err


def test_table_moves_to_and_by_and_refuses_out_of_range(capsys):
    assert main(["jog", "table", "table", "--sim", "--to", "-0.03"]) == 0
    final = float(re.search(r"to ([+-][\d.]+) m \(target", capsys.readouterr().out).group(1))
    assert final == pytest.approx(-0.03, abs=2e-5)
    assert main(["jog", "table", "table", "--sim", "--to", "0.05"]) == 2
    assert "outside the rig file's software limits [-0.1500, +0.0100] m" in capsys.readouterr().err
    assert main(["jog", "table", "table", "--sim", "--by", "-0.2"]) == 2      # checked after bring-up
    assert "nothing moved" in capsys.readouterr().err
    assert main(["jog", "table", "table", "--sim", "--to", "-0.01", "--velocity", "3"]) == 2
    assert "max_velocity" in capsys.readouterr().err


def test_daemon_mode_without_a_broker_says_what_to_check(capsys):
    rc = main(["jog", "servo", "gripper", "--velocity", "1", "--for", "0.1", "--mqtt", "mqtt://127.0.0.1:9",
               "--rig-id", "reference", "--timeout", "2"])
    assert rc == 1
    assert "cannot reach the MQTT broker" in capsys.readouterr().err


# -- --direct -------------------------------------------------------------------------------------


@pytest.fixture
def lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path / "locks"))
    return tmp_path / "locks"


def test_direct_is_refused_while_another_process_holds_the_bus_lock(lock_dir, capsys):
    port = free_udp_port()
    key = bus_key("udp_multicast", "239.74.163.2", {"port": port})
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from handbus.bus.bus_lock import BusLock; "
         f"BusLock({key!r}, 'hand-daemon --rig reference').acquire(); print('locked', flush=True); "
         "sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        assert holder.stdout.readline().strip() == "locked"
        for argv in (["jog", "servo", "gripper", "--velocity", "1", "--for", "0.1"],
                     ["jog", "table", "table", "--to", "-0.01"],
                     ["calibrate", "ft", "ft_left", "--fit"],
                     ["calibrate", "tactile", "tactile_left"]):
            rc = main([*argv, "--direct", "--rig", str(RIG), "--port", str(port)])
            err = capsys.readouterr().err
            assert rc == 1, (argv, err)
            assert "is owned by hand-daemon --rig reference" in err, err
    finally:
        holder.stdin.close()
        holder.wait(10)


def test_direct_jog_against_hand_sim(lock_dir, capsys):
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(RIG), "--port", str(port),
                            "--duration", "120"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and sim.stdout.readline().strip() != "ready":
            pass
        assert main(["jog", "servo", "gripper", "--direct", "--rig", str(RIG), "--port", str(port),
                     "--velocity", "4", "--for", "0.5"]) == 0
        assert _moved(capsys.readouterr().out) == pytest.approx(2.0, rel=0.05)
        # the tool released the lock: a second run takes it again
        assert main(["jog", "table", "table", "--direct", "--rig", str(RIG), "--port", str(port),
                     "--to", "-0.01"]) == 0
    finally:
        sim.terminate()
        sim.wait(20)
