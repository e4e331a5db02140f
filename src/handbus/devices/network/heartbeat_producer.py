"""The host's own heartbeat (CiA 301 7.2.8.3.2.1): the NMT master is a node too.

Every drive watches it (its consumer heartbeat 0x1016, written at bring-up by
Cia402Drive.configure) and stops by itself (0x6007, default quick stop) when the heartbeat
is late by the drive's consumer time: so a host that dies, is killed or loses the bus
leaves no axis running.

The producer is a task on the rig's event loop, the loop that sends SYNC and the RPDOs:
a host whose loop is alive beats, one that is gone (process killed, machine down) does
not. A loop that is alive but wedged in a controller is the RPDO/SYNC watchdog's business
(0x2000, on by default in the rig file). Deadlines are absolute (``next += period``) so a
late beat does not shift the ones after it; after a stall of more than a period the
schedule restarts from now rather than sending the missed beats back to back.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import can

from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.nmt import NmtState, encode_heartbeat

log = logging.getLogger(__name__)


class HeartbeatProducer:
    """Sends ``0x700 + node_id`` with ``state`` every ``period_s`` through ``pump``."""

    def __init__(self, pump, node_id: int, period_s: float, *, state: NmtState = NmtState.OPERATIONAL):
        if not 1 <= node_id <= 127:
            raise ValueError(f"heartbeat producer node id must be 1..127, got {node_id}")
        if period_s <= 0:
            raise ValueError(f"heartbeat period must be > 0 s, got {period_s}")
        self._pump = pump
        self.node_id = node_id
        self.period_s = float(period_s)
        self.state = state
        self._id = cob_id(Function.HEARTBEAT, node_id)
        self._task: asyncio.Task | None = None
        self.sent = 0
        self.late = 0            # beats sent more than one period late (a stalled loop)

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def start(self) -> None:
        """Start beating (at once, then every period). Call in the loop's thread."""
        if not self.running:
            self._task = asyncio.get_running_loop().create_task(self._run(), name=f"heartbeat-{self.node_id}")

    def beat(self) -> bool:
        self.sent += 1
        return self._pump.send(can.Message(arbitration_id=self._id, data=encode_heartbeat(self.state),
                                           is_extended_id=False))

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.period_s
        next_t = loop.time()
        while True:
            now = loop.time()
            if now - next_t > period:
                self.late += 1
                log.debug("host heartbeat %.0f ms late (loop stalled)", (now - next_t) * 1000.0)
                next_t = now
            self.beat()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
