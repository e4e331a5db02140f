"""A free-running ticker the kernel clocks: a periodic timerfd in the event loop's selector.

`PacedTicker` (ticker.py) meets 1 kHz deadlines by yield-spinning the last part of each
period, because the selector rounds its timeout up to whole milliseconds. That costs CPU
in proportion to the spin window (issue 15: the daemon burnt ~half a core at 500 Hz, most
of it spinning). A timerfd armed periodically on CLOCK_MONOTONIC (absolute start, interval
= the period) is an hrtimer: the kernel makes the descriptor readable at t0 + k*T with
microsecond precision, epoll wakes the loop at once, and nothing runs between ticks. The
read returns how many expirations happened since the last one, which is exactly the
"periods passed" a tick reports after an overrun (late ticks and skipped slots are counted
as PacedTicker counts them; the schedule keeps its phase and never bursts to catch up).

A stride (``set_stride``) makes it tick every n-th period of the same schedule: an idle
daemon's loop wakes 100 times a second instead of 500 (issue 15), and a tick reports the
periods that passed, so whoever counts rig time in periods keeps counting right.

Linux only (timerfd_create is a Linux system call; Python gets os.timerfd_* only in 3.13,
so this calls libc through ctypes). `make_free_running_ticker` falls back to PacedTicker
where the timerfd cannot be had, and says so in the log.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import errno
import logging
import os
import struct
import time
from typing import Callable

from handbus.controllers.runtime import params
from handbus.controllers.runtime.ticker import PacedTicker, PacingStats

log = logging.getLogger(__name__)

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = os.O_CLOEXEC
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _timespec(seconds: float) -> _Timespec:
    whole = int(seconds)
    return _Timespec(whole, int(round((seconds - whole) * 1e9)))


_libc = None


def _load_libc():
    global _libc
    if _libc is None:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        lib.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        lib.timerfd_create.restype = ctypes.c_int
        lib.timerfd_settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec),
                                        ctypes.POINTER(_Itimerspec)]
        lib.timerfd_settime.restype = ctypes.c_int
        _libc = lib
    return _libc


def timerfd_available() -> bool:
    """Whether this machine has timerfd (Linux with a libc that exports it)."""
    try:
        lib = _load_libc()
        fd = lib.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    except (OSError, AttributeError):
        return False
    if fd < 0:
        return False
    os.close(fd)
    return True


def monotonic() -> float:
    """The timerfd's clock (CLOCK_MONOTONIC; on Linux also what perf_counter reads)."""
    return time.clock_gettime(time.CLOCK_MONOTONIC)


class TimerFdTicker:
    """Ticks at t0 + k*period on a periodic timerfd (see the module docstring).

    ``on_deadline`` is called when a tick returns, before the loop's work (the rig's
    ``send_sync``: SYNC and the loop share the kernel's clock). Use it from the event loop
    that awaits ``tick()``; ``close()`` releases the descriptor.
    """

    def __init__(self, period_s: float, *, on_deadline: Callable[[], object] | None = None):
        self.period_s = params.positive(period_s, "period_s", "s")
        self._on_deadline = on_deadline
        self.stats = PacingStats()
        lib = _load_libc()
        fd = lib.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self._fd = fd
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiter: asyncio.Future | None = None
        self._deadline: float | None = None     # the next expiry not consumed yet
        self._last: float | None = None         # the deadline the last tick was for
        self.stride = 1                         # ticks every stride-th period (set_stride)
        self._next_stride = 1

    # -- the timer -------------------------------------------------------------------------
    @property
    def interval_s(self) -> float:
        return self.period_s * self.stride

    def _arm(self, first: float) -> None:
        spec = _Itimerspec(_timespec(self.interval_s), _timespec(first))
        if _load_libc().timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")
        self._deadline = first

    def restart(self) -> None:
        """Forget the schedule: the next tick is one period after the next tick() call."""
        self._deadline = None
        self._last = None

    def set_stride(self, stride: int) -> None:
        """Tick every ``stride``-th period of the same grid, from the next tick on (so within
        one interval of the stride in force: at 500 Hz with stride 5, 10 ms at most)."""
        if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
            raise ValueError(f"stride must be a whole number of periods >= 1, got {stride!r}")
        self._next_stride = stride

    def _expirations(self) -> int:
        try:
            return struct.unpack("=Q", os.read(self._fd, 8))[0]
        except BlockingIOError:
            return 0
        except OSError as exc:
            if exc.errno == errno.EAGAIN:
                return 0
            raise

    def _readable(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def tick(self) -> int:
        loop = asyncio.get_running_loop()
        if self._loop is not loop:
            if self._loop is not None:
                self._loop.remove_reader(self._fd)
            loop.add_reader(self._fd, self._readable)
            self._loop = loop
        if self._deadline is None:
            self._arm(monotonic() + self.period_s)
        expired = self._expirations()
        late = expired > 0            # the expiry was already there: the work overran it
        while expired == 0:
            self._waiter = loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
            expired = self._expirations()
        now = monotonic()
        deadline = self._deadline + (expired - 1) * self.interval_s    # the latest expiry
        # The periods since the last tick's deadline: expirations x stride, also across a
        # change of stride (the schedule was re-armed from that deadline).
        periods = expired * self.stride if self._last is None else max(1, round((deadline - self._last) / self.period_s))
        self._last = deadline
        if late:
            self.stats.late_ticks += 1
        self.stats.skipped_periods += (expired - 1) * self.stride
        self._deadline = deadline + self.interval_s
        if self._next_stride != self.stride:
            self.stride = self._next_stride
            self._arm(deadline + self.interval_s)
        self.stats.ticks += 1
        self.stats.lateness_s.append(max(0.0, now - deadline))
        if self._on_deadline is not None:
            self._on_deadline()
        if late:
            await asyncio.sleep(0)    # as PacedTicker: a loop that always overruns still yields
        return periods

    def close(self) -> None:
        if self._fd < 0:
            return
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.remove_reader(self._fd)
            except (RuntimeError, ValueError):
                pass
        os.close(self._fd)
        self._fd = -1

    def __del__(self):
        if getattr(self, "_fd", -1) >= 0:
            try:
                os.close(self._fd)
            except OSError:
                pass


#: How the free-running loop is clocked: "timerfd" (the kernel's timer, nothing runs
#: between ticks) or "spin" (PacedTicker: sleep, then yield-spin to the deadline).
PACING_MODES = ("timerfd", "spin")


def make_free_running_ticker(period_s: float, *, pacing: str = "timerfd", spin_s: float | None = None,
                             on_deadline: Callable[[], object] | None = None):
    """The free-running ticker for ``pacing``; "timerfd" falls back to the spin (logged)
    where the machine has no timerfd."""
    if pacing not in PACING_MODES:
        raise ValueError(f"pacing must be one of {', '.join(PACING_MODES)}, not {pacing!r}")
    if pacing == "timerfd":
        try:
            return TimerFdTicker(period_s, on_deadline=on_deadline)
        except (OSError, AttributeError) as exc:
            log.warning("no timerfd here (%s): the loop is paced by sleeping and spinning instead", exc)
    kwargs = {} if spin_s is None else {"spin_s": spin_s}
    return PacedTicker(period_s, on_deadline=on_deadline, **kwargs)
