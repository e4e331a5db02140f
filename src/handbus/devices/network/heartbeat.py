"""Heartbeat consumer (CiA 301 7.2.8.3.2.2): is a node alive, in which NMT state, did it reboot?

One consumer per node. Timeout detection uses a single event-loop timer that is armed at
``last heartbeat + timeout`` and, when it fires early (heartbeats kept coming), re-armed for
the remaining time: at most one timer callback per timeout period, however fast the node
beats, instead of cancelling and creating a timer on every heartbeat.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Callable

from handbus.devices.network.errors import DeviceTimeout
from handbus.errors import ProtocolError
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.nmt import NmtState, decode_heartbeat

log = logging.getLogger(__name__)


class HeartbeatConsumer:
    """Tracks one node's heartbeat.

    - ``on_state(old, new)`` is called when the reported NMT state changes (``old`` is None
      before the first heartbeat).
    - ``on_boot_up()`` is called for every boot-up heartbeat (state 0x00): the node has just
      (re)started with power-on values, so whoever configured it must configure it again.
    - ``on_timeout()`` is called once when no heartbeat arrived within ``timeout_s``; then
      ``alive`` is False until the next heartbeat.

    Monitoring starts at the first heartbeat (as CiA 301 specifies for consumers), or at
    ``start_monitoring()`` so that a node that never shows up times out as well.
    ``clock`` only stamps ``last_seen``; the timeout runs on the event loop's own timers.
    """

    def __init__(
        self,
        pump,
        node_id: int,
        *,
        name: str,
        timeout_s: float,
        on_timeout: Callable[[], None] | None = None,
        on_state: Callable[[NmtState | None, NmtState], None] | None = None,
        on_boot_up: Callable[[], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not timeout_s > 0:
            raise ValueError(f"{name}: heartbeat timeout must be > 0 s, got {timeout_s}")
        self.name = name
        self.node_id = node_id
        self.timeout_s = timeout_s
        self.on_timeout = on_timeout
        self.on_state = on_state
        self.on_boot_up = on_boot_up
        self._clock = clock
        self._pump = pump
        self._id = cob_id(Function.HEARTBEAT, node_id)

        self.state: NmtState | None = None
        self.alive = False
        self.last_seen: float | None = None   # clock() of the last valid heartbeat
        self.received = 0
        self.malformed = 0
        self.boot_ups = 0
        self.timeouts = 0

        self._last_loop_time = 0.0
        self._timer: asyncio.TimerHandle | None = None
        self._monitoring = False
        self._timed_out = False
        self._waiters: list[tuple[NmtState, asyncio.Future]] = []
        self._unsubscribe = pump.subscribe(self._id, self._on_frame, node=name)

    # -- lifecycle -----------------------------------------------------------------------
    def start_monitoring(self) -> None:
        """Start the timeout clock now (call from inside the running event loop)."""
        loop = asyncio.get_running_loop()
        self._monitoring = True
        if self._timer is not None:
            self._timer.cancel()
        if self.last_seen is None:
            self._last_loop_time = loop.time()
        self._arm(loop)

    def close(self) -> None:
        self._unsubscribe()
        self._monitoring = False
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for _, fut in self._waiters:
            if not fut.done():
                fut.cancel()
        self._waiters.clear()

    # -- frames --------------------------------------------------------------------------
    def _on_frame(self, msg) -> None:
        try:
            state = decode_heartbeat(bytes(msg.data))
        except ProtocolError as exc:
            # A bad frame says nothing about liveness either way: count it, do not crash
            # the pump, and do not refresh the timeout.
            self.malformed += 1
            log.debug("%s: ignoring malformed heartbeat: %s", self.name, exc)
            return
        loop = asyncio.get_running_loop()
        self.received += 1
        self.last_seen = self._clock()
        self._last_loop_time = loop.time()
        self.alive = True
        self._timed_out = False
        self._monitoring = True
        if self._timer is None:
            self._arm(loop)
        old, self.state = self.state, state
        if state == NmtState.BOOT_UP:
            self.boot_ups += 1
            self._call(self.on_boot_up)
        if old != state:
            self._call(self.on_state, old, state)
        self._wake_waiters(state)

    def _call(self, callback, *args) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception:  # a listener's bug must not stop heartbeat tracking
            log.exception("%s: heartbeat listener %r failed", self.name, callback)

    # -- timeout -------------------------------------------------------------------------
    def _arm(self, loop: asyncio.AbstractEventLoop) -> None:
        deadline = self._last_loop_time + self.timeout_s
        self._timer = loop.call_at(deadline, self._check_timeout)

    def _check_timeout(self) -> None:
        self._timer = None
        if not self._monitoring:
            return
        loop = asyncio.get_running_loop()
        if loop.time() < self._last_loop_time + self.timeout_s:
            self._arm(loop)  # heartbeats came in since we armed: wait for the rest
            return
        # Timed out: report once per loss; the next heartbeat clears it and re-arms.
        self.alive = False
        if not self._timed_out:
            self._timed_out = True
            self.timeouts += 1
            log.warning("%s: no heartbeat from node %d within %.3f s",
                        self.name, self.node_id, self.timeout_s)
            self._call(self.on_timeout)

    # -- waiting -------------------------------------------------------------------------
    def _wake_waiters(self, state: NmtState) -> None:
        if not self._waiters:
            return
        keep = []
        for wanted, fut in self._waiters:
            if fut.done():
                continue
            if wanted == state:
                fut.set_result(state)
            else:
                keep.append((wanted, fut))
        self._waiters = keep

    async def wait_for_state(self, state: NmtState, timeout: float) -> NmtState:
        """Return when the node reports ``state`` (at once if its last heartbeat did).

        Raises DeviceTimeout naming the last state seen.
        """
        state = NmtState(state)
        if self.state == state:
            return state
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((state, fut))
        try:
            return await asyncio.wait_for(fut, timeout)
        except asyncio.TimeoutError:
            seen = "no heartbeat at all" if self.state is None else f"last state {self.state.name}"
            raise DeviceTimeout(
                f"{self.name}: node {self.node_id} did not report {state.name} within "
                f"{timeout:g} s ({seen})"
            ) from None
        finally:
            self._waiters = [(s, f) for s, f in self._waiters if f is not fut]
