"""hand-daemon's tick (daemon/ticker.py): what the controllers are told a period was.
Lock-step, the rig stepped once whatever the wall clock missed; free-running, clocked by the
bus, the tick waits for its own SYNC's answers and counts the ones that came late."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

from handbus.daemon.ticker import DaemonTicker
from handbus.devices.rig import SyncStats


class _Paced:
    """A paced ticker whose slots were missed: every tick reports ``periods`` of them."""

    def __init__(self, periods: int, on_deadline=None):
        self.periods, self.on_deadline = periods, on_deadline
        self.stats = None

    async def tick(self) -> int:
        if self.on_deadline is not None:
            self.on_deadline()
        return self.periods


class _Rig:
    def __init__(self, lock_step: bool):
        self.lock_step, self.period_s = lock_step, 0.009
        self.steps = 0
        self.sync_stats = SyncStats()
        self.collected: list[float] = []

    async def step(self) -> None:
        self.steps += 1

    def send_sync(self) -> None:
        self.sync_stats.syncs += 1

    def send_sync_collecting(self) -> None:
        self.sync_stats.syncs += 1

    async def collect_cycle(self, timeout_s: float) -> bool:
        self.collected.append(timeout_s)
        return True


def _ticker(rig, periods: int, wait=None) -> DaemonTicker:
    ticker = DaemonTicker(rig, 0.0005, inputs_wait_s=wait)
    ticker._paced = _Paced(periods, None if rig.lock_step else ticker._sync)
    return ticker


def test_lock_step_always_tells_the_controllers_one_period():
    rig = _Rig(lock_step=True)
    ticker = _ticker(rig, periods=2)          # the wall clock missed a slot
    assert asyncio.run(ticker.tick()) == 1 and rig.steps == 1
    assert ticker.inputs_wait_s is None        # lock-step waits in the step itself


def test_free_running_waits_for_its_own_syncs_answers_and_keeps_the_wall_clocks_periods():
    rig = _Rig(lock_step=False)
    ticker = _ticker(rig, periods=2, wait=0.0054)
    assert asyncio.run(ticker.tick()) == 2      # two slots of wall time did pass
    assert rig.sync_stats.syncs == 1 and rig.collected == [0.0054]
    latest = _ticker(_Rig(lock_step=False), periods=1, wait=None)
    asyncio.run(latest.tick())
    assert latest.rig.collected == []           # --cycle-inputs latest: no wait
