"""Shared by the recording / scan / monitor / replay / plot tests: the emulated rig in this
process (stepping in the background), hand-sim as a process on a private udp_multicast port,
and handctl as a process."""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
from pathlib import Path

import can
from handbus.bus.config import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_RIG = ROOT / "rigs" / "reference.toml"



def start_hand_sim(rig_path: Path, port: int, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", "--rig", str(rig_path),
                             "--interface", "udp_multicast", "--port", str(port), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    proc.wait(10)
    raise RuntimeError(f"hand-sim exited with {proc.returncode}: {proc.stderr.read()[-3000:]}")


def stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def handctl(*argv: str, lock_dir: Path, timeout: float = 120, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "HANDBUS_LOCK_DIR": str(lock_dir)}
    return subprocess.run([sys.executable, "-m", "hand_daemon.cli.handctl", *argv], capture_output=True,
                          text=True, timeout=timeout, env=env, **kwargs)


def with_extra_node(tmp_path: Path, text: str = "") -> Path:
    """The reference rig file plus one F/T board (node 7) that no emulator runs."""
    rig = tmp_path / "rig_with_spare.toml"
    rig.write_text(REFERENCE_RIG.read_text() + text + (
        '\n[[nodes]]\nname = "ft_spare"\nkind = "ft_board"\nnode_id = 7\nserial = 10003\n'))
    return rig


class Stepper:
    """Steps an emulated rig (lock-step SYNCs) in a background task until stopped."""

    def __init__(self, rig):
        self.rig = rig
        self.steps = 0
        self._stop = False
        self._task = None

    async def __aenter__(self) -> "Stepper":
        self._task = asyncio.create_task(self._run())
        return self

    async def _run(self) -> None:
        while not self._stop:
            await self.rig.step(timeout_s=5.0)
            self.steps += 1

    async def until(self, steps: int, timeout_s: float = 120) -> None:
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while self.steps < steps:
            if self._task.done():
                self._task.result()
            assert loop.time() < end, f"only {self.steps} of {steps} steps in {timeout_s} s"
            await asyncio.sleep(0.01)

    async def __aexit__(self, *exc) -> None:
        self._stop = True
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


def listener_bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel)
