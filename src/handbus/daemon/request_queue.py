"""The control thread's queue of requests to start: a few per turn of its event loop, so a
burst of commands never sits in front of the loop's tick.

Each valid request reaches the control thread as one ``call_soon_threadsafe``. Started
there at once, a burst of them (a client's 2,000 commands/s arrive in bursts of ten) ran
back to back in one turn of the event loop, ahead of the timer that clocks the loop: the
flood bench measured the 500 Hz tick delayed by the whole burst. Here requests wait in a
FIFO and at most ``per_turn`` start per turn; the rest start on later turns, and between two
turns the selector is polled: a tick that fell due runs behind at most ``per_turn``
requests, not behind the whole burst. The queue is
bounded by the daemon's in-flight limit (``MAX_REQUESTS_IN_FLIGHT``: beyond it the main
thread answers ``busy``), and everything still queued at shutdown is handed back to be
answered, never dropped.
"""

from __future__ import annotations

import asyncio
import collections
from typing import Any, Callable

#: Requests started per turn of the control loop's event loop. Four is 2,000 commands/s at
#: 500 Hz with turns to spare (a turn is far shorter than a period when the loop is idle).
REQUESTS_PER_TURN = 4


class RequestQueue:
    """Control thread only: ``put(item)``; ``start(item)`` is called for each, in order,
    at most ``per_turn`` per event-loop turn."""

    def __init__(self, start: Callable[[Any], None], per_turn: int = REQUESTS_PER_TURN):
        if per_turn < 1:
            raise ValueError(f"per_turn must be >= 1, not {per_turn}")
        self._start = start
        self.per_turn = per_turn
        self._items: collections.deque = collections.deque()
        self._armed = False

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: Any) -> None:
        self._items.append(item)
        if not self._armed:
            self._armed = True
            asyncio.get_running_loop().call_soon(self._drain)

    def _drain(self) -> None:
        self._armed = False
        for _ in range(min(self.per_turn, len(self._items))):
            self._start(self._items.popleft())
        if self._items:
            # call_soon from a callback runs on the next turn, after the selector is polled:
            # the loop's timer (or a frame) that became ready meanwhile runs in that turn.
            self._armed = True
            asyncio.get_running_loop().call_soon(self._drain)

    def take_all(self) -> list:
        """Everything not started yet (at shutdown: each still gets its one reply)."""
        items = list(self._items)
        self._items.clear()
        return items
