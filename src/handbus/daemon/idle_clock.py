"""An idle rig's loop ticks slower: the daemon idles (issue 15).

A rig that is ``ready`` with every drive disabled, nothing recording and no request being
served cannot move and needs nothing at the control rate. Its loop then ticks every n-th
period of the same grid (``TimerFdTicker.set_stride``), so SYNC, the drives' TPDOs, the F/T
boards' SYNC samples and the RPDOs all run at the idle rate: about a third of the frames
the reference rig sends at 500 Hz, and a third of the wake-ups.

What stays exact:
- every telemetry stream's rate: the stride divides each stream's decimation, so a sample
  still comes every ``round(1 / (R T))`` periods (at the default rates, 10, 25, 50 and 500
  periods: a stride of 5, 100 Hz);
- rig time: a tick reports the periods it covered, and rig time counts periods;
- the stop: an e-stop is acted on at the control thread's wake-up, not at a tick
  (stop_signal.py), and the heartbeats (the host's, the nodes') have their own timers.

Anything else goes back to the full rate before it runs: ``arm``, a drive enabled, any
request (a tare's samples), a recording, a fault or an e-stop. The change takes effect at
the next tick, within one idle interval (10 ms at 100 Hz). ``--idle-rate 0`` keeps the full
rate always; lock-step and the spinning ticker never idle.
"""

from __future__ import annotations

import logging
from typing import Callable, Iterable

log = logging.getLogger(__name__)

#: The slowest an idle loop ticks (Hz) unless --idle-rate says otherwise: the fastest
#: default telemetry stream (daemon/telemetry.py DEFAULT_RATES), so it is never decimated.
DEFAULT_IDLE_RATE_HZ = 50.0


def idle_stride(period_s: float, idle_rate_hz: float, decimations: Iterable[int]) -> int:
    """The largest number of periods an idle tick may span: at most 1 / (idle rate x period),
    and a divisor of every telemetry stream's decimation (so their rates stay exact). 1 when
    idling is off (``idle_rate_hz`` 0) or nothing larger fits."""
    if idle_rate_hz <= 0:
        return 1
    most = max(1, int(1.0 / (idle_rate_hz * period_s) + 1e-9))
    everies = [int(n) for n in decimations]
    for stride in range(most, 1, -1):
        if all(every % stride == 0 for every in everies):
            return stride
    return 1


class IdleClock:
    """Sets the ticker's stride from ``update(idle)``: the idle stride, or 1."""

    def __init__(self, ticker, period_s: float, decimations: Callable[[], Iterable[int]],
                 idle_rate_hz: float = DEFAULT_IDLE_RATE_HZ):
        if idle_rate_hz < 0:
            raise ValueError(f"the idle rate must be >= 0 Hz (0: never idle), got {idle_rate_hz:g}")
        self._ticker, self._period_s, self._decimations = ticker, period_s, decimations
        self.idle_rate_hz = idle_rate_hz
        self.stride = 1
        self.enabled = idle_rate_hz > 0 and ticker.can_stride
        self._asked_idle = False

    @property
    def idle(self) -> bool:
        return self.stride > 1

    def update(self, idle: bool) -> None:
        """Called every supervisor turn (10 ms): the stride is worked out only when the
        answer to "idle?" changes."""
        if not self.enabled or idle == self._asked_idle:
            return
        self._asked_idle = idle
        stride = idle_stride(self._period_s, self.idle_rate_hz, self._decimations()) if idle else 1
        if stride != self.stride:
            log.debug("loop: every %d period(s) (%s)", stride, "idle" if stride > 1 else "full rate")
            self.stride = stride
            self._ticker.set_stride(stride)
