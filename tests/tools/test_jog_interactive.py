"""The interactive `handctl jog servo` through a real pty against --sim (a whole handctl
process with the pty's slave as its terminal): keys in, readout lines out.

What is checked is the rig's motion as the readout reports it (position, velocity in rig
time), never the wall clock: hold the key -> the servo's velocity follows the jog speed;
stop sending the key -> it stops (position stops changing) and travels no more than the
repeat timeout allows; space stops at once; the speed is clamped at the rig file's limit.
"""

from __future__ import annotations

import os
import pty
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
READOUT = re.compile(r"gripper \| pos ([+-]\d+\.\d+) rad \| vel ([+-]\d+\.\d+) rad/s \| cur ([+-]\d+\.\d+) A"
                     r" \| t (\d+\.\d+) s \| speed ([\d.]+) rad/s \[(.)\]")


class PtyJog:
    """handctl jog servo gripper --sim ... (or ``mode``) on a pty; collects every readout line."""

    def __init__(self, *extra: str, mode: tuple[str, ...] = ("--sim",)):
        master, slave = pty.openpty()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handbus.handctl.main", "jog", "servo", "gripper", *mode, *extra],
            stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True, start_new_session=True)
        os.close(slave)
        self.master = master
        self.text = ""
        self.readouts: list[tuple[float, float, float, float, float, str]] = []  # pos, vel, cur, t, speed, held
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        pending = ""
        while True:
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            if not data:
                return
            chunk = data.decode(errors="replace")
            with self._lock:
                self.text += chunk
                pending += chunk
                *lines, pending = re.split(r"[\r\n]", pending)
                for line in lines:
                    m = READOUT.search(line)
                    if m:
                        p, v, c, t, s, held = m.groups()
                        self.readouts.append((float(p), float(v), float(c), float(t), float(s), held))

    def send(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def hold(self, key: bytes, seconds: float, every: float = 0.03) -> None:
        """Send ``key`` as a terminal's autorepeat does, for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.send(key)
            time.sleep(every)

    def wait_for(self, predicate, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                value = predicate(self)
            if value:
                return value
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}; output so far:\n{self.text[-3000:]}")

    def latest(self):
        with self._lock:
            return self.readouts[-1] if self.readouts else None

    def wait_standstill(self, timeout: float = 60.0, lines: int = 6):
        """Until ``lines`` consecutive readouts show the same position and ~0 velocity."""
        def still(j):
            r = j.readouts[-lines:]
            return (len(r) == lines and max(x[0] for x in r) - min(x[0] for x in r) < 1e-3
                    and all(abs(x[1]) < 0.05 for x in r)) and r[-1]
        return self.wait_for(still, timeout, "the axis to stand still")

    def close(self) -> int:
        if self.proc.poll() is None:
            self.send(b"q")
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:
            os.close(self.master)
        except OSError:
            pass
        return self.proc.returncode


@pytest.fixture
def slow_rig(tmp_path) -> Path:
    """The reference rig with the gripper's max_velocity lowered to 8 rad/s."""
    rigs = tmp_path / "rigs"
    shutil.copytree(REPO / "rigs", rigs)
    text = (rigs / "reference.toml").read_text()
    assert "max_velocity = 300.0" in text
    (rigs / "reference.toml").write_text(text.replace("max_velocity = 300.0", "max_velocity = 8.0"))
    return rigs / "reference.toml"


def test_hold_key_moves_and_release_stops_within_the_repeat_timeout():
    speed, repeat_timeout = 5.0, 0.15
    jog = PtyJog("--speed", str(speed), "--repeat-timeout", str(repeat_timeout))
    try:
        jog.wait_for(lambda j: j.readouts, 120, "the first readout line")
        start = jog.latest()
        assert start[5] == " " and abs(start[1]) < 0.05          # nothing held, nothing moving
        # hold "l" (autorepeat every 30 ms) until the servo runs at the jog speed
        end = time.monotonic() + 60
        while time.monotonic() < end:
            jog.hold(b"l", 0.3)
            r = jog.latest()
            if r[5] == "+" and abs(r[1] - speed) < 0.05 * speed:
                break
        else:
            raise AssertionError(f"velocity never followed the held key: {jog.readouts[-5:]}")
        jog.hold(b"l", 0.5)
        moving = sorted(r[1] for r in jog.readouts if r[5] == "+")[-5:]
        # it follows the jog speed and never exceeds it (a starved test process may leave a
        # gap in the "autorepeat", which the dead-man rightly takes as a release)
        assert moving[-1] <= 1.05 * speed and abs(moving[len(moving) // 2] - speed) < 0.05 * speed, moving
        at_release = jog.latest()          # the last readout before the key stops coming
        # ... no more keys: the dead-man must stop the axis
        still = jog.wait_standstill()
        assert still[5] == " "
        travelled = still[0] - at_release[0]
        # rig time never runs ahead of wall time (paced), so after the last key the axis
        # can move at most for the repeat timeout plus a readout interval and the loop's period
        assert 0 <= travelled <= speed * (repeat_timeout + 0.1 + 0.1 + 0.1), (at_release, still)
        assert still[0] > start[0] + 0.5                       # it did move, in + direction
        # and it stays stopped
        time.sleep(0.5)
        assert abs(jog.latest()[0] - still[0]) < 1e-3
    finally:
        rc = jog.close()
    assert rc == 0, jog.text[-2000:]
    assert "stopped" in jog.text


def test_space_stops_at_once_and_speed_is_clamped_at_the_rig_limit(slow_rig):
    # a long dead-man: only the space can stop the axis quickly
    jog = PtyJog("--rig", str(slow_rig), "--speed", "5", "--repeat-timeout", "3", "--initial-timeout", "3")
    try:
        jog.wait_for(lambda j: j.readouts, 120, "the first readout line")
        jog.send(b"+")                                         # 5 -> 10 rad/s wanted, limit 8
        jog.wait_for(lambda j: "clamped to max_velocity 8" in j.text, 30, "the clamp message")
        jog.wait_for(lambda j: j.readouts[-1][4] == 8.0, 30, "the jog speed 8 in the readout")
        jog.send(b"+")                                         # already at the limit: says so again
        end = time.monotonic() + 60
        while time.monotonic() < end:
            jog.hold(b"l", 0.3)
            r = jog.latest()
            if abs(r[1] - 8.0) < 0.4:
                break
        else:
            raise AssertionError(f"velocity never reached the clamped 8 rad/s: {jog.readouts[-5:]}")
        assert max(r[1] for r in jog.readouts) <= 8.0 * 1.05   # never beyond the rig file's limit
        at_space = jog.latest()
        jog.send(b" ")
        still = jog.wait_standstill()
        # without the space the axis would run 3 s more (24 rad): it stopped well before
        assert still[0] - at_space[0] < 8.0 * 0.5, (at_space, still)
        assert jog.text.count("clamped to max_velocity 8") >= 2
    finally:
        rc = jog.close()
    assert rc == 0, jog.text[-2000:]


def test_minus_key_moves_the_other_way():
    jog = PtyJog("--speed", "2")
    try:
        jog.wait_for(lambda j: j.readouts, 120, "the first readout line")
        start = jog.latest()
        end = time.monotonic() + 60
        while time.monotonic() < end:
            jog.hold(b"h", 0.3)
            if jog.latest()[1] < -1.8:
                break
        else:
            raise AssertionError(f"no motion in - direction: {jog.readouts[-5:]}")
        still = jog.wait_standstill()
        assert still[0] < start[0] - 0.1
    finally:
        assert jog.close() == 0
