"""--sim: the emulator child watched, and restarted when it dies.

The hand-sim child is the daemon's "hardware". When it exits while the daemon runs (kill -9,
a crash), ``SimWatch`` sees the exit at once (it awaits the process, it does not wait for
heartbeats to time out) and reports it to the control thread as a fault of the rig (every
axis stops, state ``fault``). Then it starts a new child on the same port and control
socket, with exponential backoff (``RESTART_DELAYS_S``) and a bounded number of tries in a
row, logging each. The new child's nodes boot: their boot-up heartbeats mark them for
reconfiguration, which ``reset`` does (node_recovery.py), so the rig comes back to ready
without restarting the daemon.

When every try failed, ``on_give_up`` is called: the daemon then exits non-zero and the
service manager (deploy/systemd/hand-daemon.service, Restart=on-failure) restarts it.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Callable

from handbus.daemon.sim_child import SimChild, describe_exit

log = logging.getLogger(__name__)

#: Waits before the 1st, 2nd, ... restart of a dead child (s); their count bounds the tries.
RESTART_DELAYS_S = (0.5, 1.0, 2.0, 4.0, 8.0)


class SimWatch:
    def __init__(self, child: SimChild, *, on_exit: Callable[[str], None], on_restarted: Callable[[int], None],
                 on_give_up: Callable[[str], None], delays_s: tuple[float, ...] = RESTART_DELAYS_S):
        self.child = child
        self.on_exit, self.on_restarted, self.on_give_up = on_exit, on_restarted, on_give_up
        self.delays_s = delays_s
        self.restarts = 0               # successful restarts so far
        self.restarting = False
        self.attempt = 0                # the try in progress (1-based) while restarting
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._watch(), name="hand-sim-watch")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None

    @property
    def status(self) -> str:
        if self.restarting:
            return f"the emulator is being restarted (try {self.attempt} of {len(self.delays_s)})"
        return "running" if self.child.alive else "not running"

    async def _watch(self) -> None:
        while True:
            code = await self.child.wait_exit()
            how = describe_exit(code)
            tail = self.child.stderr_tail()
            reason = f"the hand-sim emulator (pid {self.child.proc.pid}) exited ({how})"
            log.error("%s%s; restarting it", reason, f": {tail.splitlines()[-1]}" if tail else "")
            try:
                self.on_exit(reason)
            except Exception:
                log.exception("reporting the emulator's exit failed")
            if not await self._restart(reason):
                return

    async def _restart(self, reason: str) -> bool:
        self.restarting = True
        try:
            await self.child.stop()      # reap it and its pipes
            last = reason
            for self.attempt, delay in enumerate(self.delays_s, start=1):
                log.warning("hand-sim restart %d of %d in %.1f s", self.attempt, len(self.delays_s), delay)
                await asyncio.sleep(delay)
                try:
                    await self.child.start()
                except asyncio.CancelledError:
                    raise
                except Exception as exc:
                    last = str(exc)
                    log.error("hand-sim restart %d of %d failed: %s", self.attempt, len(self.delays_s), exc)
                    continue
                self.restarts += 1
                log.warning("hand-sim restarted (try %d, pid %d): send reset to bring the rig back to ready",
                            self.attempt, self.child.proc.pid)
                try:
                    self.on_restarted(self.attempt)
                except Exception:        # a bug there must not end the watch: the next exit would go unseen
                    log.exception("reporting the emulator's restart failed")
                return True
            log.critical("hand-sim could not be restarted in %d tries (last: %s): giving up",
                         len(self.delays_s), last)
            self.on_give_up(f"the emulator could not be restarted in {len(self.delays_s)} tries ({last})")
            return False
        finally:
            self.restarting = False
