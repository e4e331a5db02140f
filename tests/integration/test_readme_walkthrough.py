"""The README's daemon walk-through, run as a newcomer types it (issue 13, section 2).

The commands are read from the README's walk-through block itself, so the test and the
README cannot drift apart. Two departures, both forced by a shared machine: the daemon gets
`--broker-port` of a free port (not 1883), and the handctl commands reach it through
$HANDBUS_MQTT_URL (the daemon's own environment has none: with --broker-port it would be the
contradiction hand-daemon refuses). The interactive jog runs in its `--velocity/--for` form
(the line after it); the full F/T calibration's ~40 s are tests/tools/test_calibrate_ft_daemon.py's.

One daemon for the module (a whole daemon with its hand-sim child is the expensive part); the
tests run in file order on it: what a fresh daemon says first, then the sequence, then Ctrl-C.
"""

from __future__ import annotations

import os
import queue
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
BOOT_TIMEOUT_S = 120.0

pytestmark = pytest.mark.slow


def walkthrough_commands() -> list[str]:
    """The README's walk-through block (the one starting with hand-daemon --sim), comments
    and continuation comments stripped, one command per line."""
    blocks = re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S)
    block = next(b for b in blocks if b.lstrip().startswith("hand-daemon ") and "--sim" in b.split("\n")[0])
    commands = []
    for line in block.splitlines():
        command = line.split("#", 1)[0].strip()
        if command:
            commands.append(command)
    return commands


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _argv(command: str) -> list[str]:
    """hand-daemon / handctl as this checkout's modules (the console scripts may belong to
    another install)."""
    words = shlex.split(command)
    module = {"hand-daemon": "handbus.daemon.main", "handctl": "handbus.handctl.main"}[words[0]]
    return [sys.executable, "-m", module, *words[1:]]


class Daemon:
    def __init__(self, tmp: Path):
        self.port = _free_tcp_port()
        self.url = f"mqtt://127.0.0.1:{self.port}"
        self.lock_dir = tmp / "locks"
        env = {k: v for k, v in os.environ.items() if k != "HANDBUS_MQTT_URL"}
        env["HANDBUS_LOCK_DIR"] = str(self.lock_dir)
        env.pop("JOURNAL_STREAM", None)
        self.command = walkthrough_commands()[0]
        self.stderr_path = tmp / "hand-daemon.err"
        self._stderr = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(_argv(self.command) + ["--broker-port", str(self.port)], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=self._stderr, text=True, env=env)
        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def next_line(self, timeout_s: float) -> str | None:
        try:
            line = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"hand-daemon printed no line within {timeout_s:g} s; so far {self.lines}; "
                                 f"stderr:\n{self.stderr()}") from None
        if line is not None:
            self.lines.append(line)
        return line

    def stderr(self) -> str:
        self._stderr.flush()
        return self.stderr_path.read_text(errors="replace")[-3000:]

    def handctl(self, command: str, timeout: float = 180) -> subprocess.CompletedProcess:
        env = {**os.environ, "HANDBUS_MQTT_URL": self.url, "HANDBUS_LOCK_DIR": str(self.lock_dir)}
        return subprocess.run(_argv(command), cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env,
                              stdin=subprocess.DEVNULL)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._stderr.close()


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    d = Daemon(tmp_path_factory.mktemp("walkthrough"))
    try:
        yield d
    finally:
        d.stop()


def test_the_daemon_says_it_is_starting_then_ready_with_the_command_that_connects(daemon):
    starting = daemon.next_line(30)
    assert starting.startswith("hand-daemon: starting: rig 'reference'"), daemon.lines
    assert f"broker embedded on 127.0.0.1:{daemon.port}" in starting and "hand-sim" in starting
    ready = daemon.next_line(BOOT_TIMEOUT_S)
    assert ready.startswith("hand-daemon: ready: rig 'reference' as 'reference', 6 nodes up"), daemon.lines
    assert re.search(r"bus udp_multicast \S+ port \d+ \(hand-sim pid \d+\)", ready), ready
    assert re.search(rf"broker mqtt://(hand-daemon:\*\*\*@)?127\.0\.0\.1:{daemon.port}", ready), ready
    assert ready.endswith(f"connect: handctl daemon status --mqtt mqtt://127.0.0.1:{daemon.port}"), ready
    status = daemon.handctl(ready.rsplit("connect: ", 1)[1])       # the printed command works as typed
    assert status.returncode == 0 and "state: ready" in status.stdout, status.stderr


@pytest.mark.parametrize("command, exit_code, said, not_said", [
    # an unknown device is bad input (2), not "not armed" (the rig is not armed here)
    ("handctl jog servo thumb --velocity 5 --for 1", 2, "no device named 'thumb'; servos: gripper", "arm"),
    ("handctl daemon enable device=thumb", 2, "no drive named 'thumb'", "not_armed"),
    # a table is not offered as a servo, and what to type instead is said
    ("handctl jog servo table --velocity 5 --for 1", 2, "handctl jog table table --to POS", "not_armed"),
    # out of range: 2, as with --direct
    ("handctl daemon grasp force=99", 2, "above the maximum 10", "not_armed"),
    # motion before arm: the hint is the command to type, not the API's JSON
    ("handctl daemon grasp force=2.0", 1, "first: handctl daemon arm", "{"),
])
def test_bad_input_through_the_daemon_is_exit_2_and_hints_are_commands(daemon, command, exit_code, said, not_said):
    out = daemon.handctl(command)
    assert out.returncode == exit_code, (out.returncode, out.stdout, out.stderr)
    assert said in out.stderr and not_said not in out.stderr, out.stderr


def test_grasp_on_a_fresh_armed_daemon_closes_and_holds(daemon):
    """Nothing enabled the gripper before (no jog): arm, then grasp as documented."""
    assert daemon.handctl("handctl daemon arm").returncode == 0
    # From fully open the fingers need ~6 s at approach_speed; on this shared machine the
    # free-running emulator runs at ~2/3 of the clock, past the default 8 s close_timeout
    # (rig time): room for that, nothing else changed
    assert daemon.handctl("handctl daemon set_params close_timeout=30").returncode == 0
    try:
        grasp = daemon.handctl("handctl daemon grasp force=2.0")
        assert grasp.returncode == 0, grasp.stderr
        assert "force_target: 2.0" in grasp.stdout and "touched_at_position" in grasp.stdout
        released = daemon.handctl("handctl daemon release")
        assert released.returncode == 0, released.stderr
    finally:                      # the walk-through after this starts from a ready daemon, as the README's
        daemon.handctl("handctl daemon disarm")


SKIPPED = ("handctl jog servo gripper", "handctl calibrate ft ft_left --fit")   # interactive; the 40 s calibration


def test_the_readme_walkthrough_runs_as_written(daemon):
    commands = walkthrough_commands()[1:]
    assert "handctl jog servo gripper --velocity 5 --for 1" in commands
    ran = []
    for command in commands:
        if command in SKIPPED:
            continue
        out = daemon.handctl(command)
        assert out.returncode == 0, f"{command!r} exited {out.returncode}:\n{out.stdout}\n{out.stderr}"
        ran.append(command)
        if command == "handctl daemon status":
            assert "state: ready" in out.stdout
        if command == "handctl scan":
            assert len(re.findall(r"operational", out.stdout)) == 6, out.stdout
    # the estop line says "then `handctl daemon reset`": that works too
    assert "handctl daemon estop" in ran
    reset = daemon.handctl("handctl daemon reset")
    assert reset.returncode == 0, reset.stderr


def test_ctrl_c_stops_it_with_a_line_that_says_why(daemon):
    daemon.proc.send_signal(signal.SIGINT)
    line = daemon.next_line(60)
    assert line == "hand-daemon: stopped (SIGINT): axes stopped, drives disabled, offline published; exit 0", \
        daemon.lines
    assert daemon.proc.wait(30) == 0
