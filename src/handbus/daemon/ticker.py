"""hand-daemon's tick: what wakes the control loop each period and what the controllers are
told a period was (lock-step: always one; free-running: the wall-clock slots that passed)."""

from __future__ import annotations

import logging

from handbus.controllers.runtime.timer_ticker import TimerFdTicker, make_free_running_ticker
from handbus.devices.network.errors import DeviceTimeout
from handbus.devices.rig import Rig

log = logging.getLogger(__name__)


class DaemonTicker:
    """The loop's tick: paced to wall time at the rig period; free-running sends SYNC at
    each deadline, lock-step steps the rig after it. Then telemetry samples (on_period)."""

    def __init__(self, rig: Rig, spin_s: float, before_sync=None, pacing: str = "timerfd",
                 inputs_wait_s: float | None = None):
        self.rig = rig
        self.period_s = rig.period_s
        #: Free-running: how long a tick waits for its SYNC's answers before the cycle reads
        #: its inputs (None: it reads the latest, the last SYNC's: one period of delay).
        self.inputs_wait_s = None if rig.lock_step else inputs_wait_s
        #: Called at each deadline before the SYNC goes out (the daemon's pending e-stop:
        #: its quick stop frames then precede the SYNC that applies the period's RPDOs).
        self.before_sync = before_sync
        on_deadline = None if rig.lock_step else self._sync
        # The kernel's periodic timer clocks the loop (timer_ticker.py): the control thread
        # sleeps in epoll between ticks instead of spinning (issue 15: CPU).
        self._paced = make_free_running_ticker(rig.period_s, pacing=pacing, spin_s=spin_s,
                                               on_deadline=on_deadline)
        self.stats = self._paced.stats
        #: How the loop is clocked in fact: "timerfd", or "spin" (asked for, or the fallback
        #: on a machine without timerfd).
        self.pacing = "timerfd" if isinstance(self._paced, TimerFdTicker) else "spin"
        self.on_period = None

    @property
    def can_stride(self) -> bool:
        """Whether the loop can tick every n-th period (idle_clock.py): free-running on the
        kernel's timer. Lock-step steps the rig one period per tick; the spin stays as is."""
        return not self.rig.lock_step and hasattr(self._paced, "set_stride")

    @property
    def stride(self) -> int:
        return getattr(self._paced, "stride", 1)

    def set_stride(self, stride: int) -> None:
        if self.can_stride:
            self._paced.set_stride(stride)

    def _sync(self) -> None:
        if self.before_sync is not None:
            self.before_sync()
        if self.inputs_wait_s is not None:
            self.rig.send_sync_collecting()
        else:
            self.rig.send_sync()

    async def tick(self) -> int:
        periods = await self._paced.tick()
        if self.inputs_wait_s is not None:
            await self.rig.collect_cycle(self.inputs_wait_s)
        if self.rig.lock_step:
            if self.before_sync is not None:
                self.before_sync()
            try:
                await self.rig.step()
            except DeviceTimeout as exc:
                log.warning("%s", exc)
            # The rig advanced one period, however many wall-clock slots this tick missed: the
            # controllers' dt is that period (a missed slot once gave the hand's observer
            # dt = 18 ms, g_dis dt = 2.52, and stopped it).
            periods = 1
        if self.on_period is not None:
            try:
                self.on_period(periods)
            except Exception:
                log.exception("telemetry sampling failed")
        return periods
