"""Ending one of the daemon's child processes (the embedded broker, the hand-sim emulator):
SIGTERM, the child's own clean exit given ``timeout_s``, then SIGKILL, logged."""

from __future__ import annotations

import asyncio
import logging
import signal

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
