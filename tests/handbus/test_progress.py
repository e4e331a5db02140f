"""handbus.progress: a bar on a terminal, plain lines on a pipe or in a log (issue 18, item 2)."""

from __future__ import annotations

import io
import os
import subprocess
import sys

from handbus.progress import Progress, is_terminal


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_a_pipe_gets_a_line_per_phase_not_a_redraw_per_step():
    out, clock = io.StringIO(), Clock()
    bar = Progress("compare", total=100, unit="%", stream=out, clock=clock)
    assert not bar.interactive                      # a StringIO is not a terminal
    for phase in ("homing", "closing", "table down"):
        for k in range(500):                        # many updates within each phase
            clock.t += 0.001
            bar.set_fraction(min(1.0, clock.t / 10.0), phase)
        clock.t += 1.0                              # the next phase comes a second later
    bar.close()
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 4, lines                   # one per phase and the last line
    assert [line.split("  ")[0] for line in lines[:3]] == ["compare: homing", "compare: closing",
                                                            "compare: table down"]
    assert lines[-1].startswith("compare: table down") and "%" in lines[-1]


def test_a_long_phase_gets_a_line_every_interval():
    out, clock = io.StringIO(), Clock()
    bar = Progress("replay log.asc", total=1000, unit="frame", stream=out, clock=clock, interval_s=5.0)
    for _ in range(1000):
        clock.t += 0.02                             # 20 s in all, one phase
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert 4 <= len(lines) <= 6, lines              # t = 0, 5, 10, 15, 20 s and the end
    assert lines[-1].startswith("replay log.asc  1000/1000 frame (100%)")


def test_a_phase_text_that_changes_every_step_does_not_flood():
    out, clock = io.StringIO(), Clock()
    bar = Progress("force-step", total=100, stream=out, clock=clock, min_gap_s=1.0)
    for k in range(1000):                           # "t = 0.1 s", "t = 0.2 s", ... every 10 ms
        clock.t += 0.01
        bar.set_fraction(k / 1000, f"t = {k / 10:.1f} s")
    bar.close()
    assert len(out.getvalue().splitlines()) <= 12


def test_over_counts_items_and_disabled_writes_nothing():
    out = io.StringIO()
    assert list(Progress.over([1, 2, 3], "levels", stream=out)) == [1, 2, 3]
    assert out.getvalue().splitlines()[-1].startswith("levels  3/3 it (100%)")
    quiet = io.StringIO()
    assert list(Progress.over(iter("ab"), "levels", stream=quiet, enabled=False)) == ["a", "b"]
    assert quiet.getvalue() == ""


def test_write_is_a_line_of_its_own():
    out = io.StringIO()
    with Progress("hand-validate", total=2, stream=out) as bar:
        bar.write("plant_response: PASS")
    assert "plant_response: PASS\n" in out.getvalue()


def test_a_terminal_gets_the_bar():
    """On a real terminal (a pty) the tqdm bar redraws in place."""
    import fcntl
    import pty
    import select
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))     # a 100-column terminal
    try:
        with os.fdopen(follower, "w", closefd=False) as tty:
            assert is_terminal(tty)
            bar = Progress("compare", total=100, unit="%", stream=tty)
            assert bar.interactive
            bar.set_fraction(0.5, "closing")
            bar.close()
        chunks = []
        while select.select([leader], [], [], 0.5)[0]:
            chunks.append(os.read(leader, 65536))
        text = b"".join(chunks).decode(errors="replace")
    finally:
        os.close(leader)
        os.close(follower)
    assert "\r" in text and "compare: closing" in text


def test_a_child_whose_stderr_is_a_pipe_prints_lines():
    """As a tool run under `| tail` or a journal: the default stream (stderr) is a pipe."""
    code = ("from handbus.progress import Progress\n"
            "p = Progress('x', total=10)\n"
            "[p.update() for _ in range(10)]\n"
            "p.close()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr
    assert done.stderr.splitlines()[-1].startswith("x  10/10 it (100%)")
