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
"""

from __future__ import annotations

import asyncio
import collections
import errno
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable
from typing import Literal

import can

from .bus_errors import BusError, decode_error_frame
from .config import DEFAULT_BITRATE, BusConfig, open_bus
from .counters import EXTENDED_KEY, BusCounters, NodeCounters
from .frame_bits import batch_bits, frame_bits, message_bits
from .udp_datagrams import UdpDatagrams

__all__ = ["FramePump"]

log = logging.getLogger(__name__)

FrameCallback = Callable[[can.Message], None]
ErrorCallback = Callable[[BusError], None]

_SENT, _BUSY, _FAILED = 0, 1, 2
_BUSY_ERRNOS = {errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK}
_FD_READER_BUSES = {"SocketcanBus", "UdpMulticastBus"}
_RETRY_MIN = 0.001
_RETRY_MAX = 0.05


class _Sub:
    __slots__ = ("key", "callback", "node", "errors")

    def __init__(self, key: int, callback: FrameCallback, node: NodeCounters) -> None:
        self.key = key
        self.callback = callback
        self.node = node
        self.errors = 0


def _key(arbitration_id: int, extended: bool | None) -> int:
    if extended is None:
        extended = arbitration_id > 0x7FF
    if arbitration_id < 0 or arbitration_id > (0x1FFFFFFF if extended else 0x7FF):
        kind = "extended" if extended else "standard"
        raise ValueError(f"arbitration id 0x{arbitration_id:X} out of range for a {kind} id")
    return arbitration_id | EXTENDED_KEY if extended else arbitration_id


def _is_udp_multicast(bus: can.BusABC) -> bool:
    # by class name, so subclasses count and python-can's module is not imported here
    return any(c.__name__ == "UdpMulticastBus" for c in type(bus).__mro__)


def _bus_fileno(bus: can.BusABC) -> int | None:
    try:
        fd = bus.fileno()
    except (NotImplementedError, can.CanError, OSError, ValueError, AttributeError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


def _busy_error(exc: BaseException) -> bool:
    """Does this send failure mean "transmit queue full, try again later"?"""
    seen = 0
    e: BaseException | None = exc
    while e is not None and seen < 4:  # the exception and its causes
        if isinstance(e, (can.CanTimeoutError, BlockingIOError, TimeoutError)):
            return True
        if type(e).__name__ == "SerialTimeoutException":  # pyserial, without importing it
            return True
        code = getattr(e, "error_code", None) or getattr(e, "errno", None)
        if code in _BUSY_ERRNOS:
            return True
        # socketcan's select()-says-not-writable path carries no errno
        if "buffer full" in str(e).lower():
            return True
        e = e.__cause__
        seen += 1
    return False


def _send_timeout(bus: can.BusABC) -> float | None:
    """timeout for ``bus.send``: 0 (never wait) where a send is atomic, else python-can's default.

    socketcan (one frame per write), udp_multicast (one datagram) and virtual (one queue
    put) either take the whole frame or raise, so 0 is safe. Serial-line interfaces (slcan
    and friends) write a byte stream: pyserial with write_timeout=0 may write part of a
    command and drop the rest, corrupting the stream, so they keep the blocking default
    (a few bytes into the OS buffer: short unless the adapter stalls).
    """
    names = {c.__name__ for c in type(bus).__mro__}
    if names & {"SocketcanBus", "UdpMulticastBus", "VirtualBus"}:
        return 0
    return None


class FramePump:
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
        self._echo_fp: collections.Counter | None = None
        self._echo_fp_order: collections.deque | None = None
        if drop_own_echoes:
            if udp:
                self._echo_tag = f"handbus:{os.getpid()}:{secrets.token_hex(6)}"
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

    # -------------------------------------------------------------------- receive

    def _on_readable(self) -> None:
        udp = self._udp
        batch = []
        try:
            if udp is not None:
                recv_datagram = udp.recv
                for _ in range(self._max_batch):
                    msg = recv_datagram()
                    if msg is None:
                        break
                    batch.append(msg)
            else:
                recv = self.bus.recv
                for _ in range(self._max_batch):
                    msg = recv(0)
                    if msg is None:
                        break
                    batch.append(msg)
        except Exception as exc:  # noqa: BLE001 - any interface failure is counted
            self._on_rx_failure(exc)
        if batch:
            self._rx_fail_streak = 0
            self._dispatch_batch(batch)

    def _reader_thread(self) -> None:
        recv = self.bus.recv
        stop = self._stop_event
        poll = self._poll
        max_batch = self._max_batch
        try:
            while not stop.is_set():
                try:
                    msg = recv(poll)
                except Exception as exc:  # noqa: BLE001
                    if stop.is_set():
                        break
                    if not self._post(self._on_rx_failure, exc):
                        break
                    stop.wait(poll)  # do not spin on a broken interface
                    continue
                if msg is None:
                    continue
                batch = [msg]
                try:
                    while len(batch) < max_batch:
                        msg = recv(0)
                        if msg is None:
                            break
                        batch.append(msg)
                except Exception as exc:  # noqa: BLE001
                    if not self._post(self._on_rx_failure, exc):
                        break
                # backpressure: at most max_pending batches waiting in the loop
                while not self._pending.acquire(timeout=poll):
                    if stop.is_set():
                        return
                if not self._post(self._dispatch_posted, batch):
                    break
        finally:
            self._post(self._on_thread_done)

    def _post(self, fn, *args) -> bool:
        try:
            self._loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed
            return False
        return True

    def _on_thread_done(self) -> None:
        fut = self._thread_done
        if fut is not None and not fut.done():
            fut.set_result(None)

    def _dispatch_posted(self, batch: list) -> None:
        self._pending.release()
        if not self._closed:
            self._dispatch_batch(batch)

    def _on_rx_failure(self, exc: BaseException) -> None:
        self.counters.malformed += 1
        self._rx_fail_streak += 1
        streak = self._rx_fail_streak
        if streak == 1 or streak in (10, 100, 1000):
            log.warning("CAN receive failed on %s (%d in a row): %s", self.bus.channel_info, streak, exc)
        if streak >= 1000 and self._reader_fd is not None:
            # a readable fd that only ever fails (closed socket, vanished device) would
            # spin the loop; give up reading, keep the pump object usable
            log.error("CAN receive keeps failing on %s; reader removed", self.bus.channel_info)
            self._loop.remove_reader(self._reader_fd)
            self._reader_fd = None

    def dispatch(self, msg: can.Message) -> None:
        """Feed one received frame through the pump, as the reader does (tests, replay)."""
        self._dispatch_batch((msg,))

    def _dispatch_batch(self, batch) -> None:
        # The hot path. Bit counts for the whole batch in one call (batch_bits: no Python
        # call per frame), everything else bound to locals once per batch, BitWindow.add's
        # same-bucket case inlined. F/T samples, valgrind, instructions per frame with the
        # subscriber's struct decode: 21.7k with a frame_bits call and window.add per frame,
        # 14.6k now (cantools decode_message alone: 33.6k).
        try:
            all_bits = batch_bits(batch)
        except Exception:  # noqa: BLE001 - something in it is not a frame: go frame by frame
            self._dispatch_checked(batch)
            return
        c = self.counters
        subs_get = self._subs.get
        window = c.window
        inv = window._inv
        echo_tag = self._echo_tag
        echo_fp = self._echo_fp
        taps = self._taps
        now = time.time
        for msg, bits in zip(batch, all_bits):
            try:  # free in CPython 3.11 unless it raises (then exactly as _dispatch_checked)
                if msg.is_error_frame:
                    self._on_error_frame(msg)
                    continue
                if echo_tag is not None and msg.channel == echo_tag:
                    c.own_echoes += 1
                    continue
                if echo_fp and self._is_fp_echo(msg):
                    c.own_echoes += 1
                    continue
                c.frames_in += 1
                c.bits_in += bits
                ts = msg.timestamp or now()
                if 0.0 <= ts * inv < window._cur_end:  # BitWindow.add's common case, inlined
                    window._cur_bits += bits
                else:
                    window.add(ts, bits)
                aid = msg.arbitration_id
                key = aid | EXTENDED_KEY if msg.is_extended_id else aid
            except Exception:  # noqa: BLE001 - not a frame we can even count: skip it
                self._on_malformed(msg)
                continue
            sub = subs_get(key)
            if sub is None:
                self._on_unhandled(key, msg)
            else:
                node = sub.node
                node.frames_in += 1
                node.bits_in += bits
                try:
                    sub.callback(msg)
                except Exception:  # noqa: BLE001 - a driver bug must not stop the bus
                    self._callback_failed(sub, msg)
            if taps:
                self._run_callbacks(taps, msg, "tap")

    def _dispatch_checked(self, batch) -> None:
        """The dispatch loop frame by frame, for a batch with something unusable in it:
        whatever cannot even be counted is dropped and counted as malformed."""
        c = self.counters
        window_add = c.window.add
        echo_tag = self._echo_tag
        echo_fp = self._echo_fp
        now = time.time
        for msg in batch:
            try:
                if msg.is_error_frame:
                    self._on_error_frame(msg)
                    continue
                if echo_tag is not None and msg.channel == echo_tag:
                    c.own_echoes += 1
                    continue
                if echo_fp and self._is_fp_echo(msg):
                    c.own_echoes += 1
                    continue
                if msg.is_fd:
                    bits = message_bits(msg)
                else:
                    bits = frame_bits(
                        msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame, msg.dlc
                    )
                c.frames_in += 1
                c.bits_in += bits
                window_add(msg.timestamp or now(), bits)
                aid = msg.arbitration_id
                key = aid | EXTENDED_KEY if msg.is_extended_id else aid
            except Exception:  # noqa: BLE001 - not a frame we can even count: skip it
                self._on_malformed(msg)
                continue
            self._deliver(key, bits, msg)

    def _deliver(self, key: int, bits: int, msg: can.Message) -> None:
        """Hand one counted frame to its subscriber and the taps (the hot loop of
        ``_dispatch`` inlines this; the checked path calls it)."""
        sub = self._subs.get(key)
        if sub is None:
            self._on_unhandled(key, msg)
        else:
            node = sub.node
            node.frames_in += 1
            node.bits_in += bits
            try:
                sub.callback(msg)
            except Exception:  # noqa: BLE001 - a driver bug must not stop the bus
                self._callback_failed(sub, msg)
        if self._taps:
            self._run_callbacks(self._taps, msg, "tap")

    def _on_malformed(self, msg) -> None:
        self.counters.malformed += 1
        if self.counters.malformed in (1, 10, 100, 1000):
            log.warning("dropped an unusable received object %r", msg, exc_info=True)

    def _on_unhandled(self, key: int, msg: can.Message) -> None:
        self.counters.count_unhandled(key)
        if self._unhandled_subs:
            self._run_callbacks(self._unhandled_subs, msg, "unhandled-frame")

    def _on_error_frame(self, msg: can.Message) -> None:
        try:
            err = decode_error_frame(msg)
        except Exception:  # noqa: BLE001 - decode is total, but never trust input
            self.counters.malformed += 1
            log.exception("could not decode error frame %s", msg)
            return
        self.counters.count_error(err)
        if self._error_subs:
            self._run_callbacks(self._error_subs, err, "bus-error")

    def _run_callbacks(self, callbacks: list, arg, what: str) -> None:
        for cb in tuple(callbacks):
            try:
                cb(arg)
            except Exception:  # noqa: BLE001
                self.counters.callback_errors += 1
                log.exception("%s callback %r raised", what, cb)

    def _callback_failed(self, sub: _Sub, msg: can.Message) -> None:
        self.counters.callback_errors += 1
        sub.node.callback_errors += 1
        sub.errors += 1
        n = sub.errors
        # log the first failure with its traceback, then only at 10, 100, 1000... so a
        # callback failing on every frame at 4 kHz does not flood the log
        if n == 1 or (n >= 10 and str(n).rstrip("0") == "1"):
            log.error(
                "callback of node %r for id 0x%X raised (%d so far) on %s",
                sub.node.name,
                msg.arbitration_id,
                n,
                msg,
                exc_info=True,
            )

    def _is_fp_echo(self, msg: can.Message) -> bool:
        fp = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, bytes(msg.data))
        fps = self._echo_fp
        if fps.get(fp):
            fps[fp] -= 1
            if not fps[fp]:
                del fps[fp]
            return True
        return False

    def _remember_fp(self, msg: can.Message) -> None:
        fp = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, bytes(msg.data))
        self._echo_fp[fp] += 1
        order = self._echo_fp_order
        order.append(fp)
        if len(order) > 1024:  # forget echoes that never came back
            old = order.popleft()
            fps = self._echo_fp
            if fps.get(old):
                fps[old] -= 1
                if not fps[old]:
                    del fps[old]

    # ------------------------------------------------------------------- transmit

    def send(self, msg: can.Message, *, node: str | None = None) -> bool:
        """Hand ``msg`` to the bus without blocking.

        True: the interface took it. False: it waits in the backlog (the transmit queue
        was full, counted in ``tx_queue_full``), or it failed (``tx_errors``), or the pump
        is closed (``tx_dropped``). ``node`` attributes it to that node's counters.
        A backlogged frame is kept by reference: do not mutate a message after sending it.
        """
        nc = self.counters.node(node) if node is not None else None
        if self._closed:
            self.counters.tx_dropped += 1
            return False
        if self._backlog:  # keep order behind frames already waiting
            self._enqueue(msg, nc, None)
            return False
        result = self._transmit(msg)
        if result == _SENT:
            self._account_tx(msg, nc)
            return True
        if result == _BUSY:
            self._enqueue(msg, nc, None)
            self._schedule_flush(progress=True)
        return False

    async def send_wait(self, msg: can.Message, *, node: str | None = None) -> bool:
        """Like ``send`` but, if the frame is backlogged, wait until it went out.

        Returns True once sent, False if it was dropped or failed.
        """
        if self._closed:
            self.counters.tx_dropped += 1
            return False
        nc = self.counters.node(node) if node is not None else None
        was_empty = not self._backlog
        if was_empty:
            result = self._transmit(msg)
            if result == _SENT:
                self._account_tx(msg, nc)
                return True
            if result == _FAILED:
                return False
        fut = asyncio.get_running_loop().create_future()
        self._enqueue(msg, nc, fut)
        if was_empty:
            self._schedule_flush(progress=True)
        return await fut

    def _transmit(self, msg: can.Message) -> int:
        bus = self.bus
        try:
            tag = self._echo_tag
            if tag is not None:
                old = msg.channel
                msg.channel = tag
                try:
                    bus.send(msg, timeout=self._send_timeout)
                finally:
                    msg.channel = old
            else:
                bus.send(msg, timeout=self._send_timeout)
        except Exception as exc:  # noqa: BLE001 - classified below, never propagated
            if isinstance(exc, (can.CanError, OSError)) and _busy_error(exc):
                return _BUSY
            self.counters.tx_errors += 1
            n = self.counters.tx_errors
            if n == 1 or (n >= 10 and str(n).rstrip("0") == "1"):
                log.error("CAN send failed on %s (%d so far): %s", bus.channel_info, n, exc)
            return _FAILED
        if self._echo_fp is not None:
            self._remember_fp(msg)
        return _SENT

    def _account_tx(self, msg: can.Message, nc: NodeCounters | None) -> None:
        bits = message_bits(msg)
        c = self.counters
        c.frames_out += 1
        c.bits_out += bits
        c.window.add(time.time(), bits)
        if nc is not None:
            nc.frames_out += 1
            nc.bits_out += bits
        if self._tx_taps:
            self._run_callbacks(self._tx_taps, msg, "sent-frame tap")

    def _enqueue(self, msg: can.Message, nc: NodeCounters | None, fut) -> None:
        c = self.counters
        backlog = self._backlog
        if len(backlog) >= self._backlog_max:
            _m, _n, old_fut = backlog.popleft()  # drop the oldest (see module docstring)
            c.tx_dropped += 1
            if old_fut is not None and not old_fut.done():
                old_fut.set_result(False)
        backlog.append((msg, nc, fut))
        c.tx_queue_full += 1
        c.tx_backlog = len(backlog)
        if c.tx_backlog > c.tx_backlog_max:
            c.tx_backlog_max = c.tx_backlog

    def _flush_backlog(self) -> bool:
        """Send from the backlog head until the interface refuses; True if any went out."""
        backlog = self._backlog
        progress = False
        while backlog:
            msg, nc, fut = backlog[0]
            result = self._transmit(msg)
            if result == _BUSY:
                break
            backlog.popleft()
            if result == _SENT:
                progress = True
                self._account_tx(msg, nc)
            if fut is not None and not fut.done():
                fut.set_result(result == _SENT)
        self.counters.tx_backlog = len(backlog)
        return progress

    def _schedule_flush(self, progress: bool) -> None:
        loop = self._loop
        if loop is None or self._closed or not self._backlog:
            return
        if progress:
            self._retry_delay = _RETRY_MIN
        if progress and self._fd is not None:
            if not self._writer_on:
                loop.add_writer(self._fd, self._on_writable)
                self._writer_on = True
            return
        if self._writer_on:
            loop.remove_writer(self._fd)
            self._writer_on = False
        if self._flush_handle is None:
            self._flush_handle = loop.call_later(self._retry_delay, self._on_retry_timer)
            self._retry_delay = min(self._retry_delay * 2, _RETRY_MAX)

    def _on_writable(self) -> None:
        progress = self._flush_backlog()
        if not self._backlog:
            self._loop.remove_writer(self._fd)
            self._writer_on = False
        elif not progress:
            # writable but still refused (e.g. a full socketcan qdisc): use the timer
            self._schedule_flush(progress=False)

    def _on_retry_timer(self) -> None:
        self._flush_handle = None
        progress = self._flush_backlog()
        self._schedule_flush(progress=progress)
