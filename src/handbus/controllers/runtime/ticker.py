"""What paces the control loop: one `await ticker.tick()` per period.

Lock-step: the host's SYNC step is the tick (`StepTicker(rig.step, rig.period_s)`): it
returns when the world has advanced one period and every input of that cycle is in, so wall
time does not matter.

Free-running: `PacedTicker` returns at absolute deadlines t0 + k*T on `time.perf_counter`.
`asyncio.sleep` alone cannot do this at 1 kHz: the selector rounds its timeout UP to whole
milliseconds (epoll takes ms), so each sleep wakes 0..1 ms late plus scheduling latency. So
the ticker sleeps only until `spin_s` before the deadline and then yield-spins
(`asyncio.sleep(0)`, which lets the frame pump and other tasks run) on the clock up to the
deadline. Deadlines are absolute, so errors do not accumulate; a tick called after its
deadline (the work overran) returns at once and the schedule skips the slots that passed
instead of bursting to catch up.

A pure spin costs a whole core at 1 kHz (the 1.2 ms window covers every period), and on a
shared machine that backfires: the scheduler preempts a process that never sleeps for whole
time slices (ms), and the spin takes the CPU the emulator needs. So while more than
`nap_s` + 150 us remain, each spin step first naps `nap_s` (100 us) in `time.sleep`, which
the kernel times in microseconds; the last ~250 us are pure yield-spin. The nap blocks the
event loop for at most ~150 us at a time (frames wait in the socket, none is lost).
``nap_s=0`` is the pure spin. Measured with `measure_pacing` (pacing.py): see its docstring.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from typing import Awaitable, Callable, Protocol, runtime_checkable

import numpy as np

from handbus.controllers.runtime import params

#: How long before a deadline the coarse sleep stops and the spin starts: the 1 ms
#: rounding of the selector plus ~0.2 ms of wake-up latency on a loaded machine.
DEFAULT_SPIN_S = 0.0012
#: Blocking nap per spin step while the deadline is far enough away, and the margin kept
#: for its overshoot (timer slack 50 us + wake-up latency).
DEFAULT_NAP_S = 100e-6
NAP_GUARD_S = 150e-6


@runtime_checkable
class Ticker(Protocol):
    """``tick()`` returns when the next period starts. It may return how many periods have
    passed since the last tick (a free-running ticker that skipped slots after an overrun
    returns 1 + skipped); None means one. The loop passes that many periods as `dt`."""

    period_s: float

    async def tick(self) -> int | None: ...


def percentiles_us(samples, *, prefix: str) -> dict[str, float]:
    if not len(samples):
        return {f"{prefix}_p50_us": math.nan, f"{prefix}_p99_us": math.nan, f"{prefix}_max_us": math.nan}
    a = np.asarray(samples, dtype=float) * 1e6
    return {f"{prefix}_p50_us": round(float(np.percentile(a, 50)), 1),
            f"{prefix}_p99_us": round(float(np.percentile(a, 99)), 1),
            f"{prefix}_max_us": round(float(a.max()), 1)}


class PacingStats:
    """What a paced ticker achieved. Lateness is how long after its deadline a tick
    returned (the last ``keep`` ticks are kept for the percentiles)."""

    def __init__(self, keep: int = 100_000):
        self.ticks = 0
        self.late_ticks = 0          # tick() called after its deadline: the work overran
        self.skipped_periods = 0     # whole periods that passed unticked
        self.lateness_s: deque[float] = deque(maxlen=keep)

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "late_ticks": self.late_ticks,
                "skipped_periods": self.skipped_periods,
                **percentiles_us(self.lateness_s, prefix="lateness")}


class PacedTicker:
    """Free-running ticker on absolute deadlines; see the module docstring.

    ``on_deadline`` (optional) is called at each deadline before tick() returns, e.g. the
    rig's ``send_sync``, so SYNC and the loop share one clock. ``clock``, ``sleep`` and
    ``nap`` are there for tests (a fake clock); leave them alone otherwise.
    """

    def __init__(self, period_s: float, *, spin_s: float = DEFAULT_SPIN_S, nap_s: float = DEFAULT_NAP_S,
                 on_deadline: Callable[[], object] | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                 nap: Callable[[float], None] = time.sleep):
        self.period_s = params.positive(period_s, "period_s", "s")
        self.spin_s = params.non_negative(spin_s, "spin_s", "s")
        self.nap_s = params.non_negative(nap_s, "nap_s", "s")
        self._on_deadline = on_deadline
        self._clock = clock
        self._sleep = sleep
        self._nap = nap
        self._deadline: float | None = None
        self.stats = PacingStats()

    def restart(self) -> None:
        """Forget the schedule: the next tick is one period after it is called."""
        self._deadline = None

    async def tick(self) -> int:
        clock, period = self._clock, self.period_s
        now = clock()
        if self._deadline is None:
            self._deadline = now + period
        deadline = self._deadline
        if now >= deadline:
            # Overran: this tick is late. Keep the phase, drop the slots already gone.
            self.stats.late_ticks += 1
            missed = math.floor((now - deadline) / period)
            self.stats.skipped_periods += missed
            self._deadline = deadline + (missed + 1) * period
            self._finish(now - deadline)
            # Still yield once: a loop that always overruns must not starve the frame pump.
            await self._sleep(0)
            return missed + 1
        coarse = deadline - now - self.spin_s
        if coarse > 0:
            await self._sleep(coarse)
        nap_s, nap_until = self.nap_s, self.nap_s + NAP_GUARD_S
        while (remaining := deadline - clock()) > 0:
            if nap_s and remaining > nap_until:
                self._nap(nap_s)
            await self._sleep(0)
        self._deadline = deadline + period
        self._finish(clock() - deadline)
        return 1

    def _finish(self, lateness: float) -> None:
        self.stats.ticks += 1
        self.stats.lateness_s.append(lateness)
        if self._on_deadline is not None:
            self._on_deadline()


class StepTicker:
    """Lock-step: each tick is one call of an async ``step`` (the rig's SYNC step)."""

    def __init__(self, step: Callable[[], Awaitable[object]], period_s: float):
        if not callable(step):
            raise ValueError(f"step must be an async callable (e.g. rig.step), got {step!r}")
        self.period_s = params.positive(period_s, "period_s", "s")
        self._step = step
        self.ticks = 0

    async def tick(self) -> None:
        await self._step()
        self.ticks += 1
