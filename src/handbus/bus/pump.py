"""The frame pump: one per bus, moving frames between python-can and the asyncio loop.

Receive. Frames are read where the loop already waits: ``loop.add_reader`` on the bus
file descriptor for interfaces whose ``recv(0)`` is a non-blocking poll plus one read
(socketcan, udp_multicast), draining every ready frame per readiness event. Other
interfaces get one daemon thread blocking in ``bus.recv(timeout)`` that hands frames to
the loop in batches (one ``call_soon_threadsafe`` per batch, not per frame), with a bound
on batches in flight so a stalled loop pushes back on the interface instead of growing
memory. What python-can 4.6 offers per interface:

- socketcan: ``fileno()`` is the CAN_RAW socket; ``recv(0)`` = select(0) + recvmsg. fd.
- udp_multicast: ``fileno()`` is the UDP socket; ``recv(0)`` = select(0) + recvmsg. fd.
- virtual: ``fileno()`` raises NotImplementedError (frames sit in a queue.Queue). Thread.
- slcan: ``fileno()`` works on a real tty or pty, but ``recv(0)`` parses the serial
  stream byte by byte in Python and, when no byte is waiting, blocks for the serial
  timeout (1 ms by default): not something to run in the loop. Thread.
- anything else: thread, unless ``reader="fd"`` is forced.

On udp_multicast the fd reader takes datagrams straight off python-can's socket
(``handbus.bus.udp_datagrams``): the same frames, decoded by python-can's own codec, without
a ``select(0)`` and ``BusABC.recv`` bookkeeping per frame.

Dispatch. One dict lookup by arbitration id (extended ids keyed with CAN_EFF_FLAG so
0x100 and extended 0x100 differ) to the one subscriber that owns the id; callbacks are
plain functions run in the loop thread. A raising callback is counted and logged, the
pump goes on. Error frames go, decoded, to ``subscribe_errors`` callbacks; frames on ids
nobody owns are counted per id and go to ``subscribe_unhandled`` callbacks.

Own echoes. python-can's udp_multicast delivers a sender's datagrams back to its own
socket (multicast loopback), so a pump would hear itself. The fingerprint is exact:
python-can serialises the message's ``channel`` field and, on receive, replaces only
``timestamp`` (``can/interfaces/udp_multicast/utils.py``: ``pack_message`` /
``unpack_message(replace={"timestamp": ...})``). So the pump stamps every frame it sends
with a tag unique to this pump (``handbus:<pid>:<random>``) in ``msg.channel`` for the
duration of ``bus.send`` (restored afterwards) and drops received frames carrying its own
tag: no timing window, no confusion with an identical frame from another node. Peers see
the sender's tag in ``msg.channel``. The tag is never used on other interfaces
(socketcan reads ``msg.channel`` as the destination). With ``drop_own_echoes=True`` on
another interface the pump falls back to a bounded multiset of recently sent
(id, remote, data) and drops the first matching received frame: approximate, because an
identical frame from another node inside the window is taken for an echo.

Transmit. ``send`` does not wait: python-can ``send(msg, timeout=0)`` on socketcan,
udp_multicast and virtual; serial-line interfaces keep python-can's default, since a
partial serial write would corrupt the stream (see ``_send_timeout``). When the interface
says its queue is full (socketcan ENOBUFS or "Transmit buffer full", EAGAIN, a send
timeout) the frame goes to a bounded FIFO backlog, and so does every later frame until the
backlog is empty again (order is kept). The backlog is retried on fd writability where
there is an fd (falling back to a timer when writability does not help: a full socketcan
qdisc leaves the socket writable) and on a 1..50 ms backoff timer elsewhere. When the
backlog is full the *oldest* frame is dropped (``tx_dropped``): on a control bus a stale
setpoint is worth less than the newest one. Other send failures (bad message, closed bus,
interface down) are counted in ``tx_errors`` and not retried. Every frame given to
``send`` ends up counted exactly once as sent (``frames_out``), dropped (``tx_dropped``),
failed (``tx_errors``) or still waiting (``tx_backlog``).

Threading: all methods except the reader thread run in the loop thread; ``send`` and
``subscribe`` must be called from it.

Where things are: FramePump's state, lifecycle and subscribing are here; its receive side
(readers, the dispatch hot path, the echo filter) in pump_receive.py, its transmit side
(send, backlog, retry) in pump_transmit.py, what it knows of python-can's interfaces in
pump_interfaces.py.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable
from typing import Literal

import can

from .bus_errors import BusError
from .config import DEFAULT_BITRATE, BusConfig, open_bus
from .counters import EXTENDED_KEY, BusCounters
from .udp_datagrams import UdpDatagrams
# The receive side (readers, dispatch), the transmit side (send, backlog, retry) and the
# interface facts are their own modules; FramePump is put together from them here, and the
# names other modules and tests import from here stay importable.
from .pump_interfaces import (_BUSY_ERRNOS, _FD_READER_BUSES, _bus_fileno, _busy_error,  # noqa: F401
                              _is_udp_multicast, _send_timeout)
from .pump_receive import _PumpReceive, _Sub
from .pump_transmit import _BUSY, _FAILED, _RETRY_MAX, _RETRY_MIN, _SENT, _PumpTransmit  # noqa: F401

__all__ = ["FramePump"]

log = logging.getLogger(__name__)

FrameCallback = Callable[[can.Message], None]
ErrorCallback = Callable[[BusError], None]


def _key(arbitration_id: int, extended: bool | None) -> int:
    if extended is None:
        extended = arbitration_id > 0x7FF
    if arbitration_id < 0 or arbitration_id > (0x1FFFFFFF if extended else 0x7FF):
        kind = "extended" if extended else "standard"
        raise ValueError(f"arbitration id 0x{arbitration_id:X} out of range for a {kind} id")
    return arbitration_id | EXTENDED_KEY if extended else arbitration_id

class FramePump(_PumpReceive, _PumpTransmit):
    """One asyncio frame pump for one python-can bus. See the module docstring.

    ``bitrate`` is what bus load is measured against. ``drop_own_echoes=None`` enables
    echo dropping on udp_multicast only. ``tx_backlog`` bounds the transmit backlog.
    ``reader`` is "auto", "fd" (``add_reader`` on ``bus.fileno()``) or "thread".
    ``owns_bus`` makes ``stop``/``close`` shut the bus down too.

    ``start()`` is synchronous and must run in the loop thread with the loop running
    (e.g. inside a coroutine); ``async with FramePump(...)`` calls it and ``stop()``.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        bitrate: int = DEFAULT_BITRATE,
        drop_own_echoes: bool | None = None,
        tx_backlog: int = 256,
        reader: Literal["auto", "fd", "thread"] = "auto",
        owns_bus: bool = False,
        poll_interval: float = 0.05,
        max_batch: int = 512,
        max_pending_batches: int = 16,
    ) -> None:
        if tx_backlog < 1:
            raise ValueError("tx_backlog must be at least 1")
        if reader not in ("auto", "fd", "thread"):
            raise ValueError(f"reader must be 'auto', 'fd' or 'thread', got {reader!r}")
        self.bus = bus
        self.counters = BusCounters(bitrate)
        self._send_timeout = _send_timeout(bus)
        self.owns_bus = owns_bus
        self._reader_choice = reader
        self._poll = poll_interval
        self._max_batch = max_batch

        udp = _is_udp_multicast(bus)
        if drop_own_echoes is None:
            drop_own_echoes = udp
        # exact tag on udp_multicast; approximate fingerprints elsewhere (see docstring)
        self._echo_tag: str | None = None
        self._echo_tag_bytes: bytes | None = None
        self._echo_fp: collections.Counter | None = None
        self._echo_fp_order: collections.deque | None = None
        if drop_own_echoes:
            if udp:
                self._echo_tag = f"handbus:{os.getpid()}:{secrets.token_hex(6)}"
                # as it appears in the datagram (msgpack keeps a str's UTF-8 bytes as they are)
                self._echo_tag_bytes = self._echo_tag.encode()
            else:
                self._echo_fp = collections.Counter()
                self._echo_fp_order = collections.deque()

        self._subs: dict[int, _Sub] = {}
        self._error_subs: list[ErrorCallback] = []
        self._unhandled_subs: list[FrameCallback] = []
        self._taps: list[FrameCallback] = []
        self._tx_taps: list[FrameCallback] = []

        self._backlog: collections.deque = collections.deque()
        self._backlog_max = tx_backlog
        self._retry_delay = _RETRY_MIN
        self._flush_handle: asyncio.TimerHandle | asyncio.Handle | None = None
        self._writer_on = False

        self._loop: asyncio.AbstractEventLoop | None = None
        self._fd: int | None = None
        self._reader_fd: int | None = None
        self._udp: UdpDatagrams | None = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._pending = threading.BoundedSemaphore(max_pending_batches)
        self._thread_done: asyncio.Future | None = None
        self._rx_fail_streak = 0
        self._started = False
        self._closed = False

    # ------------------------------------------------------------------ lifecycle

    @classmethod
    def open(cls, cfg: BusConfig, **kwargs) -> FramePump:
        """Open the bus ``cfg`` names (``open_bus``) and make a pump that owns it."""
        return cls(open_bus(cfg), bitrate=cfg.bitrate, owns_bus=True, **kwargs)

    @property
    def reader_mode(self) -> str | None:
        """"fd" or "thread" once started, else None."""
        if self._reader_fd is not None:
            return "fd"
        if self._thread is not None:
            return "thread"
        return None

    @property
    def echo_tag(self) -> str | None:
        """The ``msg.channel`` tag this pump stamps on udp_multicast (None elsewhere)."""
        return self._echo_tag

    def start(self) -> None:
        """Start receiving. Synchronous; call it in the loop thread with the loop running."""
        if self._closed:
            raise RuntimeError("this FramePump was stopped; make a new one")
        if self._started:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            raise RuntimeError(
                "FramePump.start() needs a running asyncio loop: call it from a coroutine "
                "or use `async with FramePump(...)`"
            ) from None
        self._loop = loop
        self._fd = _bus_fileno(self.bus)
        choice = self._reader_choice
        if choice == "auto":
            names = {c.__name__ for c in type(self.bus).__mro__}
            choice = "fd" if names & _FD_READER_BUSES else "thread"
        if choice == "fd" and self._fd is None:
            raise RuntimeError(f"reader='fd' but {type(self.bus).__name__} has no usable fileno()")
        if choice == "fd":
            # udp_multicast: read datagrams straight off python-can's socket (same frames,
            # no select(0) and BusABC bookkeeping per frame; see udp_datagrams.py)
            self._udp = UdpDatagrams.attach(self.bus)
            loop.add_reader(self._fd, self._on_readable)
            self._reader_fd = self._fd
        else:
            self._thread_done = loop.create_future()
            self._thread = threading.Thread(
                target=self._reader_thread,
                name=f"handbus-pump-rx-{self.bus.channel_info}",
                daemon=True,
            )
            self._thread.start()
        self._started = True
        if self._backlog:
            self._schedule_flush(progress=True)

    async def stop(self, *, drain_timeout: float = 0.0) -> None:
        """Stop receiving, join the reader thread, settle the backlog. Idempotent.

        With ``drain_timeout`` > 0 the backlog gets that long to go out first; whatever is
        still in it then is tried once more and the rest counted as ``tx_dropped``.
        """
        if self._closed:
            return
        if drain_timeout > 0 and self._backlog and self._started:
            deadline = time.monotonic() + drain_timeout
            while self._backlog and time.monotonic() < deadline:
                await asyncio.sleep(_RETRY_MIN)
        self._stop_event.set()
        self._remove_fd_handlers()
        thread_done = self._thread_done
        if thread_done is not None and not thread_done.done():
            # the thread notices the stop flag within one poll interval
            try:
                await asyncio.wait_for(asyncio.shield(thread_done), timeout=self._poll * 4 + 1.0)
            except asyncio.TimeoutError:
                log.warning("frame pump reader thread did not stop in time")
        self.close()

    def close(self) -> None:
        """Synchronous stop (blocks up to about one poll interval for the thread). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop_event.set()
        self._remove_fd_handlers()
        if self._thread is not None:
            self._thread.join(timeout=self._poll * 4 + 1.0)
            if self._thread.is_alive():
                log.warning("frame pump reader thread still running after close()")
        if self._flush_handle is not None:
            self._flush_handle.cancel()
            self._flush_handle = None
        if self._backlog:
            self._flush_backlog()  # one last non-blocking try
        while self._backlog:
            _msg, _nc, fut = self._backlog.popleft()
            self.counters.tx_dropped += 1
            if fut is not None and not fut.done():
                fut.set_result(False)
        self.counters.tx_backlog = 0
        if self.owns_bus:
            try:
                self.bus.shutdown()
            except Exception:  # shutdown is documented as never raising; be safe
                log.exception("error shutting down the CAN bus")

    async def __aenter__(self) -> FramePump:
        self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    def _remove_fd_handlers(self) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            self._reader_fd = None
            self._writer_on = False
            return
        if self._reader_fd is not None:
            loop.remove_reader(self._reader_fd)
            self._reader_fd = None
        if self._writer_on and self._fd is not None:
            loop.remove_writer(self._fd)
            self._writer_on = False

    # ---------------------------------------------------------------- subscribing

    def subscribe(
        self,
        arbitration_id: int,
        callback: FrameCallback,
        *,
        node: str,
        extended: bool | None = None,
    ) -> Callable[[], None]:
        """Route frames on ``arbitration_id`` to ``callback(msg)``; returns an unsubscriber.

        One owner per id: subscribing an id another callback owns raises ValueError.
        ``extended`` defaults to ``arbitration_id > 0x7FF``.
        """
        key = _key(arbitration_id, extended)
        owner = self._subs.get(key)
        if owner is not None:
            raise ValueError(
                f"arbitration id 0x{arbitration_id:X} is already owned by node {owner.node.name!r}"
            )
        sub = _Sub(key, callback, self.counters.node(node))
        self._subs[key] = sub

        def unsubscribe() -> None:
            if self._subs.get(key) is sub:
                del self._subs[key]

        return unsubscribe

    def unsubscribe(self, arbitration_id: int, *, extended: bool | None = None) -> FrameCallback | None:
        """Drop the owner of ``arbitration_id``; returns its callback (None if none)."""
        sub = self._subs.pop(_key(arbitration_id, extended), None)
        return None if sub is None else sub.callback

    def unsubscribe_node(self, node: str) -> int:
        """Drop every id ``node`` owns; returns how many."""
        keys = [k for k, s in self._subs.items() if s.node.name == node]
        for k in keys:
            del self._subs[k]
        return len(keys)

    def owner(self, arbitration_id: int, *, extended: bool | None = None) -> str | None:
        sub = self._subs.get(_key(arbitration_id, extended))
        return None if sub is None else sub.node.name

    def subscribe_errors(self, callback: ErrorCallback) -> Callable[[], None]:
        """Call ``callback(BusError)`` for every error frame; returns an unsubscriber."""
        return self._add(self._error_subs, callback)

    def subscribe_unhandled(self, callback: FrameCallback) -> Callable[[], None]:
        """Call ``callback(msg)`` for frames on ids nobody owns; returns an unsubscriber."""
        return self._add(self._unhandled_subs, callback)

    def subscribe_all(self, callback: FrameCallback) -> Callable[[], None]:
        """A tap (bus monitor, logger): ``callback(msg)`` for every received frame."""
        return self._add(self._taps, callback)

    def subscribe_sent(self, callback: FrameCallback) -> Callable[[], None]:
        """A tap on this pump's own frames: ``callback(msg)`` once each is on the wire
        (counted in ``frames_out``), so a logger sees both directions. The message is the
        sender's object: copy it, do not mutate it."""
        return self._add(self._tx_taps, callback)

    @staticmethod
    def _add(lst: list, callback) -> Callable[[], None]:
        lst.append(callback)

        def remove() -> None:
            if callback in lst:
                lst.remove(callback)

        return remove
