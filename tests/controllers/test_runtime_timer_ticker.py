"""TimerFdTicker against the real kernel timer: what it counts, never how fast it is.

Every assertion holds on any machine load: the kernel never fires a timerfd early, so
after a blocking sleep of k.5 periods at least k expirations are due (a lower bound, not a
timing check), and the counts (ticks, late ticks, skipped periods, on_deadline calls) must
add up whatever the wake-up latency was."""

from __future__ import annotations

import asyncio
import os
import time

import pytest

from handbus.controllers.runtime import PacedTicker
from handbus.controllers.runtime.timer_ticker import (TimerFdTicker, make_free_running_ticker, monotonic,
                                                       timerfd_available)

pytestmark = pytest.mark.skipif(not timerfd_available(), reason="timerfd is Linux only")

T = 0.002


def run(coro):
    return asyncio.run(coro)


def test_ticks_report_every_period_that_passed_and_on_deadline_runs_once_per_tick():
    calls = []

    async def body():
        ticker = TimerFdTicker(T, on_deadline=lambda: calls.append(monotonic()))
        t0 = monotonic()
        periods = [await ticker.tick() for _ in range(50)]
        elapsed = monotonic() - t0
        ticker.close()
        return ticker, periods, elapsed

    ticker, periods, elapsed = run(body())
    assert all(p >= 1 for p in periods)
    assert ticker.stats.ticks == 50 == len(calls)
    assert ticker.stats.skipped_periods == sum(periods) - 50
    # The schedule is absolute: the periods reported are the periods that passed (the first
    # expiry is one period after the first call, and the last tick returned after its expiry).
    assert sum(periods) * T <= elapsed + 1e-6
    assert all(lateness >= 0 for lateness in ticker.stats.lateness_s)


def test_an_overrun_is_a_late_tick_that_returns_the_slots_that_passed_without_a_burst():
    async def body():
        ticker = TimerFdTicker(T)
        await ticker.tick()
        time.sleep(3.5 * T)                 # the work overran three and a half periods
        overrun = await ticker.tick()
        late_after_overrun = ticker.stats.late_ticks
        following = await ticker.tick()     # next slot: waits for it, no catch-up burst
        ticker.close()
        return ticker, overrun, late_after_overrun, following

    ticker, overrun, late_after_overrun, following = run(body())
    assert overrun >= 3, overrun
    assert late_after_overrun == 1
    assert following >= 1
    assert ticker.stats.skipped_periods >= 2


def test_restart_forgets_the_schedule():
    async def body():
        ticker = TimerFdTicker(T)
        await ticker.tick()
        time.sleep(5.5 * T)
        ticker.restart()                    # e.g. after a pause: no late tick for the gap
        after = await ticker.tick()
        ticker.close()
        return ticker, after

    ticker, after = run(body())
    assert ticker.stats.late_ticks == 0
    assert after >= 1


def test_the_loop_sleeps_between_ticks_instead_of_spinning():
    """The point of the timer: between ticks the event loop waits in its selector for the
    timerfd, it does not poll. Counted as selector calls per tick (a spin makes hundreds per
    period), not timed."""
    async def body():
        loop = asyncio.get_running_loop()
        selector = loop._selector                     # the loop's own epoll selector
        calls = 0
        real_select = selector.select

        def counting_select(timeout=None):
            nonlocal calls
            calls += 1
            return real_select(timeout)

        selector.select = counting_select
        ticker = TimerFdTicker(T)
        await ticker.tick()
        calls = 0
        ticks = 25
        for _ in range(ticks):
            await ticker.tick()
        ticker.close()
        return calls, ticks

    calls, ticks = run(body())
    assert calls <= 3 * ticks, (calls, ticks)


def test_a_closed_ticker_releases_its_descriptor():
    ticker = TimerFdTicker(T)
    fd = ticker._fd
    os.fstat(fd)
    ticker.close()
    with pytest.raises(OSError):
        os.fstat(fd)
    ticker.close()                          # twice is harmless


def test_the_factory_picks_the_pacing_and_refuses_an_unknown_one():
    timer = make_free_running_ticker(T)
    assert isinstance(timer, TimerFdTicker)
    timer.close()
    assert isinstance(make_free_running_ticker(T, pacing="spin", spin_s=0.0003), PacedTicker)
    with pytest.raises(ValueError, match="timerfd, spin"):
        make_free_running_ticker(T, pacing="busy")
    with pytest.raises(ValueError):
        TimerFdTicker(0.0)


def test_a_stride_ticks_every_nth_period_of_the_same_grid_and_reports_the_periods_it_covered():
    """An idle daemon's loop (daemon/idle_clock.py): stride 5 from the next tick on, then back
    to 1. Each tick reports the periods since the last tick's deadline, so their sum is the
    periods of the grid that passed, and each deadline stays on the grid t0 + k*T."""
    deadlines = []

    async def body():
        ticker = TimerFdTicker(T)
        periods = [await ticker.tick()]
        ticker.set_stride(5)
        periods += [await ticker.tick() for _ in range(6)]
        deadlines.append(ticker._deadline)
        ticker.set_stride(1)
        periods += [await ticker.tick() for _ in range(4)]
        deadlines.append(ticker._deadline)
        ticker.close()
        return ticker, periods

    ticker, periods = run(body())
    assert ticker.stride == 1
    # the tick after set_stride(5) is the one already armed (one period); after it, each tick
    # spans at least five (more only when a tick came a whole interval late)
    assert periods[0] >= 1 and periods[1] >= 1
    assert all(p >= 5 and p % 5 == 0 for p in periods[2:7]), periods
    # back to 1: the first tick after it still spans the stride armed (5 or more), then one
    assert periods[7] >= 5 and all(p >= 1 for p in periods[8:])
    assert ticker.stats.skipped_periods == sum(p - s for p, s in zip(periods, [1, 1] + [5] * 6 + [1] * 3)), periods
    # on one grid: the deadlines differ by whole periods
    steps = (deadlines[1] - deadlines[0]) / T
    assert abs(steps - round(steps)) < 1e-6


def test_a_stride_must_be_a_whole_number_of_periods():
    ticker = TimerFdTicker(T)
    try:
        for bad in (0, -1, 2.5, True):
            with pytest.raises(ValueError, match="stride"):
                ticker.set_stride(bad)
    finally:
        ticker.close()
