"""PacedTicker logic on a fake clock (absolute deadlines, the spin, overruns) and
StepTicker; measure_pacing is only smoke-tested (its figures are wall-clock)."""

from __future__ import annotations

import math

import pytest

from handbus.controllers.runtime import PacedTicker, StepTicker, measure_pacing
from runtime_fakes import FakeClock

T = 0.001


class EpollLikeSleep:
    """asyncio.sleep as the selector makes it: a positive timeout is rounded UP to whole
    milliseconds and wakes 80 us late on top; sleep(0) costs 2 us (one loop pass)."""

    def __init__(self, clock: FakeClock):
        self.clock = clock
        self.calls: list[float] = []

    async def __call__(self, delay: float) -> None:
        self.calls.append(delay)
        if delay > 0:
            self.clock.advance(math.ceil(delay * 1e3 - 1e-9) * 1e-3 + 80e-6)
        else:
            self.clock.advance(2e-6)


class OvershootingNap:
    """time.sleep as the kernel makes it: ~50 us of timer slack on top of the request."""

    def __init__(self, clock: FakeClock):
        self.clock = clock
        self.remaining_at_call: list[float] = []

    def __call__(self, seconds: float) -> None:
        self.remaining_at_call.append(seconds)
        self.clock.advance(seconds + 50e-6)


def make_ticker(spin_s: float = 0.0012, start: float = 100.0, **kwargs):
    clock = FakeClock(start)
    sleep = EpollLikeSleep(clock)
    nap = OvershootingNap(clock)
    ticker = PacedTicker(T, spin_s=spin_s, clock=clock, sleep=sleep, nap=nap, **kwargs)
    ticker.fake_nap = nap
    return clock, sleep, ticker


async def test_spin_meets_each_deadline_where_rounded_sleep_alone_is_late():
    clock, _, ticker = make_ticker()
    returns = []
    for k in range(200):
        clock.advance(0.3e-3 if k % 2 else 0.05e-3)       # uneven work per period
        if k == 0:
            anchor = clock()                              # the schedule starts at the first tick
        await ticker.tick()
        returns.append(clock())
    # absolute deadlines t0 + k*T: no drift, each within one spin step
    errors = [t - (anchor + (k + 1) * T) for k, t in enumerate(returns)]
    assert 0 <= min(errors) and max(errors) <= 2e-6 + 1e-12
    assert ticker.stats.ticks == 200 and ticker.stats.late_ticks == 0

    clock, _, sleep_only = make_ticker(spin_s=0.0)
    for k in range(200):
        clock.advance(0.3e-3 if k % 2 else 0.05e-3)
        await sleep_only.tick()
    lateness = sorted(sleep_only.stats.lateness_s)
    assert lateness[len(lateness) // 2] > 50e-6     # the rounding shows through


async def test_naps_only_while_the_deadline_is_far_and_still_meets_it():
    for nap_s in (100e-6, 0.0):
        clock, _, ticker = make_ticker(nap_s=nap_s)
        naps_before_deadline = []
        for _ in range(50):
            clock.advance(0.1e-3)
            deadline = clock() + T if ticker.stats.ticks == 0 else deadline + T
            n = len(ticker.fake_nap.remaining_at_call)
            await ticker.tick()
            assert 0 <= clock() - deadline <= 2e-6 + 1e-12
            naps_before_deadline.append(len(ticker.fake_nap.remaining_at_call) - n)
        if nap_s:
            # 0.9 ms to wait per period: the coarse asyncio sleep is skipped (< spin_s), so
            # the naps cover it but stop 150 us + one nap before the deadline
            assert min(naps_before_deadline) >= 4 and max(naps_before_deadline) <= 7
        else:
            assert naps_before_deadline == [0] * 50       # pure yield-spin


async def test_an_overrun_tick_returns_at_once_and_skips_the_passed_slots():
    clock, sleep, ticker = make_ticker()
    await ticker.tick()                         # deadline 1T
    assert clock() == pytest.approx(100.0 + T, abs=3e-6)
    clock.advance(2.5 * T)                      # work: 2.5 periods -> deadline 2T missed, 3T too
    sleep.calls.clear()
    before = clock()
    assert await ticker.tick() == 2             # periods since the last tick: its own + 3T
    assert clock() - before <= 2e-6 and sleep.calls == [0]   # returned at once (one yield)
    assert ticker.stats.late_ticks == 1 and ticker.stats.skipped_periods == 1
    assert await ticker.tick() == 1             # back on the old phase: 4T, not 3.5T + T
    assert clock() == pytest.approx(100.0 + 4 * T, abs=3e-6)
    assert ticker.stats.as_dict()["lateness_max_us"] == pytest.approx(1.5 * T * 1e6, abs=3)


async def test_on_deadline_runs_once_per_tick():
    calls = []
    clock, _, ticker = make_ticker(on_deadline=lambda: calls.append(round(clock(), 6)))
    for _ in range(3):
        await ticker.tick()
    assert len(calls) == 3 and calls == sorted(set(calls))


async def test_step_ticker_calls_the_step_once_per_tick():
    steps = []

    async def step():
        steps.append(len(steps))

    ticker = StepTicker(step, 0.002)
    for _ in range(4):
        await ticker.tick()
    assert steps == [0, 1, 2, 3] and ticker.ticks == 4 and ticker.period_s == 0.002


@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, "1 ms"])
def test_bad_ticker_parameters(bad):
    with pytest.raises(ValueError, match="period_s"):
        PacedTicker(bad)
    with pytest.raises(ValueError, match="period_s"):
        StepTicker(lambda: None, bad)
    with pytest.raises(ValueError, match="rate_hz"):
        measure_pacing(bad, 1.0)
    with pytest.raises(ValueError, match="seconds"):
        measure_pacing(100.0, bad)


def test_measure_pacing_reports_its_figures():
    result = measure_pacing(200.0, 0.05)
    for key in ("achieved_hz", "period_error_p50_us", "period_error_p99_us", "period_error_max_us",
                "late_ticks", "cpu_fraction"):
        assert key in result
    assert result["rate_hz"] == 200.0 and result["achieved_hz"] > 0
