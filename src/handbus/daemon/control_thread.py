"""The control thread: the rig, the control loop and the commands that touch the rig run
on an asyncio event loop of their own, in a thread of their own.

hand-daemon has two event loops (docs/design-decisions.md, "The control loop in its own
thread"):

- the **control thread** (this module): the frame pump, the drivers, the ControlLoop and
  its ticker (SYNC at 500 Hz), telemetry sampling, events, the supervisor, and every
  command's handler (they read and write the drivers, which belong to this loop);
- the **main thread**: signals, the pipe to the MQTT link's process (link_process.py: paho's
  packet parsing and all JSON encoding happen there), schema checks of requests, the answer
  to ``info`` (from the control thread's snapshot), the recorder's telemetry rows, the
  hand-sim child and the embedded broker's process.

The two talk only through ``ControlThread.call_soon`` / ``run`` (main -> control:
``loop.call_soon_threadsafe``, ``run_coroutine_threadsafe``) and ``Outbox.post``
(control -> main, batched: one wake-up of the main loop per burst, not one per message).
Nothing the network does can make the control thread wait: it never awaits the main
thread, and the main thread's queues are bounded there.

The GIL: both threads run Python, so the control thread must get the interpreter back
quickly when it wakes. CPython hands the GIL to a waiting thread only after the holder ran
for the switch interval (5 ms by default: two and a half control periods). The daemon sets
``SWITCH_INTERVAL_S`` instead: a waiting control thread waits at most that long.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import logging
import sys
import threading
import time
from typing import Any, Callable, Coroutine

from handbus.realtime import enter_fifo, pin_thread

log = logging.getLogger(__name__)

#: The GIL's switch interval in the daemon (CPython's default is 5 ms). Measured with
#: python -m handbus.daemon.flood_bench (docs/design-decisions.md).
SWITCH_INTERVAL_S = 0.0002


class ControlThread:
    """An asyncio event loop running in a daemon thread until ``stop()``."""

    def __init__(self, name: str = "control-loop", *, switch_interval_s: float | None = SWITCH_INTERVAL_S,
                 rt_priority: int | None = None, rt_cpus: frozenset[int] | None = None):
        self.name = name
        self.rt_priority = rt_priority
        self.rt_cpus = rt_cpus
        self.switch_interval_s = switch_interval_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        #: time.monotonic() of the control thread's last sign of life (``beat()``).
        self.last_beat = time.monotonic()

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise RuntimeError("the control thread is not running: start() it first")
        return self._loop

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def in_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def start(self) -> "ControlThread":
        if self.switch_interval_s is not None:
            sys.setswitchinterval(self.switch_interval_s)
        self._thread = threading.Thread(target=self._main, name=self.name, daemon=True)
        self._thread.start()
        self._ready.wait()
        return self

    def _main(self) -> None:
        self._realtime()
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            try:
                pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
                for task in pending:
                    task.cancel()
                if pending:
                    loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()

    def _realtime(self) -> None:
        """This thread (only) under SCHED_FIFO at ``rt_priority``, when one is asked for and
        the daemon may (root, or CAP_SYS_NICE: deploy/systemd's AmbientCapabilities): on a
        loaded machine the kernel then runs the loop's tick as soon as it is due instead of
        after a time slice of every other runnable process. Refused: logged, and the loop
        runs at normal priority. Pinned to ``rt_cpus`` when given (HANDBUS_RT_CPUS: a core
        reserved for it)."""
        enter_fifo(self.rt_priority, "the control thread")
        pin_thread(self.rt_cpus, "the control thread")

    def beat(self) -> None:
        """Called by the control thread's supervisor: it is alive and its loop turns."""
        self.last_beat = time.monotonic()

    # -- main thread -> control thread ---------------------------------------------------
    def call_soon(self, fn: Callable, *args) -> None:
        """Run ``fn(*args)`` on the control thread's loop, soon (never blocks the caller)."""
        if self.in_thread():
            self.loop.call_soon(fn, *args)
        else:
            self.loop.call_soon_threadsafe(fn, *args)

    def submit(self, coro: Coroutine) -> concurrent.futures.Future:
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    async def run(self, coro: Coroutine) -> Any:
        """Await ``coro`` run on the control thread, from the main thread's loop (cancelling
        the await cancels it there)."""
        return await asyncio.wrap_future(self.submit(coro))

    def stop(self, timeout_s: float = 5.0) -> None:
        if self._thread is None:
            return
        if self._loop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("the control thread did not end within %g s", timeout_s)


class Outbox:
    """Control thread -> main thread: ``post(fn, *args)`` queues a call for the main loop.

    One ``call_soon_threadsafe`` (a write to the loop's self-pipe) per burst: the flag is
    cleared before the drain pops, so an item posted while a drain runs is either taken by
    it or schedules the next one; nothing is left behind."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self._loop = loop
        self._items: collections.deque[tuple[Callable, tuple]] = collections.deque()
        self._scheduled = False
        self.closed = False

    def post(self, fn: Callable, *args) -> None:
        if self.closed:
            return
        self._items.append((fn, args))
        if not self._scheduled:
            self._scheduled = True
            try:
                self._loop.call_soon_threadsafe(self._drain)
            except RuntimeError:         # the main loop is closed: the daemon is gone
                self.closed = True

    def _drain(self) -> None:
        self._scheduled = False
        items = self._items
        while items:
            fn, args = items.popleft()
            try:
                fn(*args)
            except Exception:
                log.exception("%s failed on the main thread", getattr(fn, "__qualname__", fn))

    def flush(self) -> None:
        """Run what is queued now (main thread, at shutdown)."""
        self._drain()
