"""hand-daemon's MQTT link in a process of its own (daemon/link_process.py, link_child.py,
link_wire.py): the pipe's framing, info answered from the control thread's snapshot yet
never behind a command, and a link process that dies is started again while the rig stays
as it was."""

import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from daemon_fixtures import broker, cli_request, running_daemon  # noqa: E402,F401

from handbus.daemon.link_wire import MAX_FRAME, FrameReader, frame  # noqa: E402


def test_frames_come_out_whole_however_the_pipe_cuts_them():
    messages = [("request", "info", b"\x00{}" * n, "reply/x", b"c", False, False, {"requests": n})
                for n in range(40)] + [("estop", {}), ("telemetry", "gripper", {"t": 1.5, "v": [1, 2]})]
    data = b"".join(frame(m) for m in messages)
    for chunk in (1, 3, 7, 64, 1000, len(data)):
        reader = FrameReader()
        out = []
        for i in range(0, len(data), chunk):
            out += reader.feed(data[i:i + chunk])
        assert out == messages, chunk


def test_a_corrupt_length_is_refused_not_allocated():
    with pytest.raises(ValueError, match="corrupt"):
        FrameReader().feed((MAX_FRAME + 1).to_bytes(4, "big") + b"x")


def _link_children(pid: int) -> list[int]:
    """The daemon's link process(es): its children running handbus.daemon.link_child."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and "handbus.daemon.link_child" in cmdline:
            out.append(int(entry.name))
    return out


def test_info_follows_every_command_and_a_killed_link_process_comes_back(broker, tmp_path):  # noqa: F811
    with running_daemon(broker, "lp1", tmp_path) as d:
        children = _link_children(d.proc.pid)
        assert len(children) == 1, children
        # info is answered from a snapshot, but never behind a command that was answered
        for value in (0.7, 1.3, 0.9):
            reply = cli_request(broker, "operator", "lp1", "set_params", json.dumps({"kp": value}))
            assert reply and reply["ok"], reply
            info = cli_request(broker, "operator", "lp1", "info")
            assert info["result"]["params"]["kp"] == pytest.approx(value), info
        before = info["result"]["mqtt"]
        assert before["connects"] == 1

        os.kill(children[0], signal.SIGKILL)
        deadline = time.monotonic() + 30
        info = None
        while time.monotonic() < deadline:
            info = cli_request(broker, "operator", "lp1", "info", timeout_s=2)
            if info is not None:
                break
        assert info is not None and info["ok"], d.log()
        assert info["result"]["state"] == "ready"            # the rig never noticed
        assert info["result"]["params"]["kp"] == pytest.approx(0.9)
        assert info["result"]["mqtt"]["connects"] == 2       # counted across the two processes
        # carried over (what the dead process counted in its last 0.2 s may be lost)
        assert info["result"]["mqtt"]["requests"] >= before["requests"]
        new = _link_children(d.proc.pid)
        assert len(new) == 1 and new != children
        assert "the MQTT link process ended" in d.log()


def test_the_stop_pipe_calls_the_stop_on_the_control_thread_and_closes_with_the_child():
    import threading

    from handbus.daemon.control_thread import ControlThread
    from handbus.daemon.link_process import StopPipe

    control = ControlThread(switch_interval_s=None).start()
    try:
        stops: list[str] = []
        done = threading.Event()

        def on_stop():
            stops.append(threading.current_thread().name)
            done.set()

        pipe = StopPipe(control.call_soon, on_stop)
        write_fd = pipe.open()
        os.write(write_fd, b"!")
        assert done.wait(5.0)
        assert stops == ["control-loop"]          # acted on by the control thread itself
        assert len(pipe.watched) == 1
        os.close(write_fd)                        # the child gone: the read end is closed there
        deadline = time.monotonic() + 5.0
        while pipe.watched and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not pipe.watched and stops == ["control-loop"]
    finally:
        control.stop()

