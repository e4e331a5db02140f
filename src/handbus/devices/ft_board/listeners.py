"""Listener registry and async iteration over a driver's samples (shared with the tactile array).

Listeners run inside the frame pump's callback, in the event-loop thread: they must be quick
and must not block. A listener that raises is logged and counted, never allowed to break the
pump or the other listeners.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from typing import Any, AsyncIterator, Callable, Generic, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
Listener = Callable[[T], Any]


class ListenerSet(Generic[T]):
    def __init__(self, owner: str):
        self._owner = owner
        self._all: list[Listener] = []
        self._valid_only: list[Listener] = []
        self.errors = 0

    def add(self, callback: Listener, *, valid_only: bool = False) -> Listener:
        (self._valid_only if valid_only else self._all).append(callback)
        return callback

    def remove(self, callback: Listener) -> None:
        for group in (self._all, self._valid_only):
            if callback in group:
                group.remove(callback)
                return
        raise ValueError(f"{self._owner}: {callback!r} is not a registered listener")

    def dispatch(self, item: T, valid: bool = True) -> None:
        if self._all:
            self._call(self._all, item)
        if valid and self._valid_only:
            self._call(self._valid_only, item)

    def _call(self, group: list[Listener], item: T) -> None:
        for callback in tuple(group):  # a listener may remove itself while called
            try:
                callback(item)
            except Exception:  # noqa: BLE001 - one bad listener must not stop the stream
                self.errors += 1
                log.exception("%s: listener %r raised; it stays registered", self._owner, callback)


async def iterate(listeners: ListenerSet[T], *, valid_only: bool, maxlen: int) -> AsyncIterator[T]:
    """Yield items as they arrive; when the consumer is slower, the oldest are dropped."""
    if maxlen < 1:
        raise ValueError(f"maxlen must be >= 1, got {maxlen}")
    buffer: collections.deque[T] = collections.deque(maxlen=maxlen)
    ready = asyncio.Event()

    def on_item(item: T) -> None:
        buffer.append(item)
        ready.set()

    listeners.add(on_item, valid_only=valid_only)
    try:
        while True:
            if not buffer:
                ready.clear()
                await ready.wait()
            yield buffer.popleft()
    finally:
        listeners.remove(on_item)


class Collector(Generic[T]):
    """Gather ``n`` items from a listener set for an averaging operation (tare, baseline).

    ``await collector.run()`` returns the items, or raises the error made by
    ``on_stall(received)`` when no item arrives for ``idle_timeout_s``.
    """

    def __init__(self, listeners: ListenerSet[T], n: int, *, valid_only: bool, idle_timeout_s: float,
                 progress_bar=None):
        if n < 1:
            raise ValueError(f"number of samples must be >= 1, got {n}")
        if not idle_timeout_s > 0:
            raise ValueError(f"timeout must be > 0 s, got {idle_timeout_s!r}")
        self._listeners = listeners
        self._n = n
        self._valid_only = valid_only
        self._idle_timeout_s = idle_timeout_s
        self._bar = progress_bar
        self.items: list[T] = []

    async def run(self, on_stall: Callable[[int], Exception]) -> list[T]:
        arrived = asyncio.Event()

        def on_item(item: T) -> None:
            if len(self.items) < self._n:
                self.items.append(item)
                arrived.set()

        self._listeners.add(on_item, valid_only=self._valid_only)
        try:
            shown = 0
            while len(self.items) < self._n:
                try:
                    await asyncio.wait_for(arrived.wait(), self._idle_timeout_s)
                except asyncio.TimeoutError:
                    raise on_stall(len(self.items)) from None
                arrived.clear()
                if self._bar is not None:
                    self._bar.update(len(self.items) - shown)
                    shown = len(self.items)
        finally:
            self._listeners.remove(on_item)
            if self._bar is not None:
                self._bar.close()
        return self.items


def progress_bar(enabled: bool | None, total: int, description: str):
    """A tqdm bar on stderr when ``enabled`` (None: only when stderr is a terminal), else None."""
    import sys

    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=description, file=sys.stderr, leave=False)
