"""Ending one of the daemon's child processes (the embedded broker, the hand-sim emulator):
SIGTERM, the child's own clean exit given ``timeout_s``, then SIGKILL, logged. The same for a
``subprocess.Popen`` child (``terminate_popen``: the benches' hand-sim, the tests')."""

from __future__ import annotations

import asyncio
import logging
import signal
import subprocess

log = logging.getLogger(__name__)


async def terminate_child(proc: asyncio.subprocess.Process, what: str, timeout_s: float) -> int | None:
    """Stop ``proc`` (``what`` names it in the log) unless it has exited; its return code."""
    if proc.returncode is None:
        proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(proc.wait(), timeout_s)
        except asyncio.TimeoutError:
            log.warning("%s pid %d ignored SIGTERM for %g s: killing it", what, proc.pid, timeout_s)
            proc.kill()
            await proc.wait()
    return proc.returncode


def terminate_popen(proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
    """``terminate_child`` for a ``subprocess.Popen`` (blocking; nothing logged)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode
