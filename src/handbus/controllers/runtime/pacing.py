"""Benchmark of the free-running pacing: how close to its period does a loop tick?

    python -m handbus.controllers.runtime.pacing                 # 250, 500, 1000 Hz, 3 s each
    python -m handbus.controllers.runtime.pacing --rates 1000 --seconds 10 --spin-s 0

``--pacing timerfd`` (the default) is the kernel's periodic timer (timer_ticker.py);
``--pacing spin`` the sleep-then-yield-spin PacedTicker, where ``--spin-s 0`` is pacing by
`asyncio.sleep` alone (absolute deadlines, no spin) and ``--nap-s 0`` the pure yield-spin. Figures are wall-clock and depend on
the machine's load.
"""

from __future__ import annotations

import argparse
import asyncio
import time

import numpy as np

from handbus.controllers.runtime import params
from handbus.controllers.runtime.ticker import DEFAULT_NAP_S, DEFAULT_SPIN_S, PacedTicker, percentiles_us
from handbus.controllers.runtime.timer_ticker import PACING_MODES, TimerFdTicker


async def pace_benchmark(rate_hz: float, seconds: float, *, spin_s: float = DEFAULT_SPIN_S,
                         nap_s: float = DEFAULT_NAP_S, work_s: float = 0.0, pacing: str = "spin") -> dict:
    """Tick a ticker (``pacing``: "spin" PacedTicker, "timerfd" TimerFdTicker) at ``rate_hz``
    for ``seconds``; ``work_s`` of busy work per period stands in for read-update-write.
    Period error = |interval between tick returns - T|."""
    rate_hz = params.positive(rate_hz, "rate_hz", "Hz")
    seconds = params.positive(seconds, "seconds", "s")
    work_s = params.non_negative(work_s, "work_s", "s")
    period = 1.0 / rate_hz
    if pacing not in PACING_MODES:
        raise ValueError(f"pacing must be one of {', '.join(PACING_MODES)}, not {pacing!r}")
    ticker = TimerFdTicker(period) if pacing == "timerfd" else PacedTicker(period, spin_s=spin_s, nap_s=nap_s)
    n = max(2, round(seconds * rate_hz))
    stamps = np.empty(n)
    clock = time.perf_counter
    cpu0, wall0 = time.process_time(), clock()
    for i in range(n):
        await ticker.tick()
        stamps[i] = clock()
        if work_s:
            end = stamps[i] + work_s
            while clock() < end:
                pass
    wall, cpu = clock() - wall0, time.process_time() - cpu0
    if isinstance(ticker, TimerFdTicker):
        ticker.close()
    intervals = np.diff(stamps)
    return {"rate_hz": rate_hz, "pacing": pacing, "seconds": round(wall, 3), "spin_s": spin_s, "nap_s": nap_s,
            "achieved_hz": round((n - 1) / (stamps[-1] - stamps[0]), 2),
            **percentiles_us(np.abs(intervals - period), prefix="period_error"),
            **percentiles_us(ticker.stats.lateness_s, prefix="lateness"),
            "late_ticks": ticker.stats.late_ticks, "skipped_periods": ticker.stats.skipped_periods,
            "cpu_fraction": round(cpu / wall, 2)}


def measure_pacing(rate_hz: float, seconds: float, *, spin_s: float = DEFAULT_SPIN_S,
                   nap_s: float = DEFAULT_NAP_S, work_s: float = 0.0, pacing: str = "spin") -> dict:
    """Run `pace_benchmark` in a fresh event loop (from synchronous code)."""
    return asyncio.run(pace_benchmark(rate_hz, seconds, spin_s=spin_s, nap_s=nap_s, work_s=work_s, pacing=pacing))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m handbus.controllers.runtime.pacing", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0, 1000.0], metavar="HZ")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--pacing", choices=PACING_MODES, nargs="+", default=list(PACING_MODES),
                    help="which tickers to measure (default: both, one after the other)")
    ap.add_argument("--spin-s", type=float, default=DEFAULT_SPIN_S)
    ap.add_argument("--nap-s", type=float, default=DEFAULT_NAP_S)
    ap.add_argument("--work-s", type=float, default=0.0)
    args = ap.parse_args(argv)
    cols = ("pacing", "rate_hz", "achieved_hz", "period_error_p50_us", "period_error_p99_us",
            "period_error_max_us", "lateness_p99_us", "late_ticks", "cpu_fraction")
    print("  ".join(f"{c.removesuffix('_us'):>17}" for c in cols) + "   (errors in us)")
    for pacing in args.pacing:
        for rate in args.rates:
            try:
                result = measure_pacing(rate, args.seconds, spin_s=args.spin_s, nap_s=args.nap_s,
                                        work_s=args.work_s, pacing=pacing)
            except ValueError as exc:
                ap.error(str(exc))
            print("  ".join(f"{result[c]:>17}" for c in cols))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
