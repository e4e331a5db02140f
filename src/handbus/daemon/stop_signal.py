"""The e-stop's path from the MQTT link to the control thread, ahead of everything else.

The MQTT link runs on the main thread, the rig on the control thread (control_thread.py),
and a driver's ``quick_stop`` must run on the control thread (it sends on the control
thread's bus and walks the drive's power state there). A plain ``call_soon_threadsafe``
would run the stop after whatever the control thread's event loop already had queued:
requests started just before, their task steps. So the e-stop is a latch instead:

- ``trip(source)`` (any thread; the link's receive path, before the payload is looked at)
  records it and wakes the control loop (one ``call_soon_threadsafe``);
- ``take()`` (control thread) returns the sources tripped and not acted on yet. The daemon
  calls it first in every entry point of the control thread: that wake-up, each tick of
  the 500 Hz loop just before its SYNC goes out, the supervisor, and every request about to
  start or execute. Whichever of them runs first after ``trip`` does the stop, so nothing
  that was queued on the control thread runs before it.

``pending`` is a plain read (cheap enough for every tick); appending to and popping from a
deque are atomic in CPython, so ``trip`` needs no lock and can never block the link.
"""

from __future__ import annotations

import collections
import time
from typing import Callable


class StopSignal:
    def __init__(self, wake: Callable[[Callable[[], None]], None] | None = None):
        """``wake(fn)`` schedules ``fn()`` on the control thread (``ControlThread.call_soon``);
        ``on_wake`` (set by the daemon) is what that wake-up runs."""
        self._wake = wake
        self._pending: collections.deque[tuple[float, str]] = collections.deque()
        self.on_wake: Callable[[], None] | None = None
        self.tripped = 0            # trips so far (any thread)
        self.taken = 0              # trips acted on (control thread)
        #: time.monotonic() of the oldest trip the last take() acted on, and of that take():
        #: what the estop benchmark reads as receipt-to-stop on the daemon's side.
        self.last_trip_at: float | None = None
        self.last_take_at: float | None = None

    @property
    def pending(self) -> bool:
        return bool(self._pending)

    def trip(self, source: str) -> None:
        """Any thread: latch an e-stop from ``source``; never blocks, never raises from the wake."""
        self._pending.append((time.monotonic(), source))
        self.tripped += 1
        if self._wake is not None and self.on_wake is not None:
            try:
                self._wake(self.on_wake)
            except RuntimeError:      # the control loop is not running (start-up, shutdown): taken later
                pass

    def take(self) -> list[str]:
        """Control thread: the sources tripped since the last take (oldest first)."""
        sources, first = [], None
        while self._pending:
            at, source = self._pending.popleft()
            first = at if first is None else first
            sources.append(source)
        if sources:
            self.taken += len(sources)
            self.last_trip_at, self.last_take_at = first, time.monotonic()
        return sources
