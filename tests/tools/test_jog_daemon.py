"""`handctl jog` and `handctl calibrate ft` through a running hand-daemon (--sim, its embedded
broker): the tools' default mode. The jog goes out as `jog` commands with hold_s renewed
while the key is held; a tare is all a daemon offers the F/T calibration.

The daemon's emulated rig is free-running on a shared machine, so its physics may run
slower than its clock: distances are checked for direction and standstill, not V*T.
Marked slow: a whole daemon with its hand-sim child; on a starved machine the daemon's own
heartbeat monitoring can fault the rig (then `arm` is refused and this test fails with the
daemon's reason, not the tool's)."""

from __future__ import annotations

import asyncio
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handbus.handctl.main import main
from handbus.handctl.tools.daemon_client import DaemonClient, DaemonUnavailable

from test_jog_interactive import PtyJog

REPO = Path(__file__).resolve().parents[2]
RIG = REPO / "rigs" / "reference.toml"
RIG_ID = "jogtools"


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _request(url: str, command: str, params: dict | None = None) -> dict:
    async with DaemonClient(url, rig=RIG_ID, timeout_s=10) as daemon:
        return await daemon.request(command, params)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("daemon")
    port = _free_tcp_port()
    url = f"mqtt://127.0.0.1:{port}"
    log = open(tmp / "hand-daemon.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "handbus.daemon.main", "--rig", str(RIG), "--sim",
                             "--broker-port", str(port), "--rig-id", RIG_ID],
                            stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "HANDBUS_LOCK_DIR": str(tmp / "locks")})
    try:
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"hand-daemon did not come up:\n{(tmp / 'hand-daemon.log').read_text()[-3000:]}")
            try:
                status = asyncio.run(_status(url))
                if status.get("state") == "ready":
                    break
            except (DaemonUnavailable, OSError):
                pass
            time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


async def _status(url: str) -> dict:
    async with DaemonClient(url, rig=RIG_ID, timeout_s=2) as daemon:
        return await daemon.status(timeout_s=2)


async def _arm_and_enable(url: str, device: str) -> None:
    """arm + enable, as an operator would; a rig the starved daemon faulted is reset first
    (the fault is the daemon's heartbeat monitoring, not the tool under test)."""
    from handbus.handctl.tools.daemon_client import DaemonError

    last = None
    for _ in range(3):
        try:
            if (await _status(url)).get("state") in ("fault", "estop"):
                await _request(url, "reset")
            if (await _status(url)).get("state") == "ready":
                await _request(url, "arm")
            await _request(url, "enable", {"device": device})
            return
        except DaemonError as exc:
            last = exc
            await asyncio.sleep(1.0)
    raise AssertionError(f"the daemon would not arm and enable {device}: {last}")


def _args(url: str) -> list[str]:
    return ["--mqtt", url, "--rig-id", RIG_ID, "--timeout", "10"]


@pytest.mark.slow
def test_through_the_daemon(daemon, capsys):
    url = daemon
    # the F/T tare through a daemon (the full calibration through one: test_calibrate_ft_daemon)
    assert main(["calibrate", "ft", "ft_left", "--tare-only", *_args(url)]) == 0
    out = capsys.readouterr().out
    assert "tared through the daemon" in out and "(N, N*m)" in out
    # motion refused until armed: the daemon's reason is shown, exit 1
    assert main(["jog", "servo", "gripper", *_args(url), "--velocity", "5", "--for", "0.5"]) == 1
    assert "not_armed" in capsys.readouterr().err
    asyncio.run(_arm_and_enable(url, "gripper"))
    # timed jog: moves + (the distance is the daemon's rig's business: its physics may lag its clock)
    assert main(["jog", "servo", "gripper", *_args(url), "--velocity", "8", "--for", "1"]) == 0
    first = capsys.readouterr().out
    assert float(re.search(r"moved ([+-][\d.]+) rad", first).group(1)) > 0.5, first
    # interactive, on a pty: the hold key moves the axis, releasing it stops it
    jog = PtyJog("--speed", "5", "--hold-s", "0.3", mode=tuple(_args(url)))
    try:
        jog.wait_for(lambda j: j.readouts, 60, "the first readout line")
        start = jog.latest()
        end = time.monotonic() + 60
        while time.monotonic() < end:
            jog.hold(b"l", 0.3)
            if jog.latest()[1] > 4.5:
                break
        else:
            raise AssertionError(f"velocity never followed the held key: {jog.readouts[-5:]}")
        still = jog.wait_standstill(lines=6)
        assert still[0] > start[0] + 0.2
    finally:
        assert jog.close() == 0, jog.text[-2000:]
