"""The frame pump's receive side (pump.py, "Receive" and "Dispatch" in its docstring): the fd
reader and the reader thread, the dispatch hot path, error frames, unhandled ids, failing
callbacks and the fingerprint echo filter.

FramePump takes these methods from ``_PumpReceive``; the state they use is set up in
FramePump.__init__. The hot loop (``_dispatch_batch``) is a method of FramePump like before:
the split adds no call or lookup per frame.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import can

from .bus_errors import decode_error_frame
from .counters import EXTENDED_KEY, NodeCounters
from .frame_bits import batch_bits, frame_bits, message_bits

if TYPE_CHECKING:
    from .pump import FrameCallback

# the pump's one logger, whichever of its modules logs
log = logging.getLogger("handbus.bus.pump")


class _Sub:
    __slots__ = ("key", "callback", "node", "errors")

    def __init__(self, key: int, callback: FrameCallback, node: NodeCounters) -> None:
        self.key = key
        self.callback = callback
        self.node = node
        self.errors = 0


class _PumpReceive:
    """FramePump's receive side (see the module docstring)."""

    # -------------------------------------------------------------------- receive

    def _on_readable(self) -> None:
        udp = self._udp
        batch = []
        try:
            if udp is not None:
                receive, decode = udp.receive, udp.decode
                # Our own frames come back through the multicast loopback carrying our tag
                # (pump.py, "Own echoes"): recognised in the datagram's bytes, they are
                # dropped before msgpack and Message construction (a quarter of what the
                # daemon receives is its own SYNC and RPDOs).
                tag = self._echo_tag_bytes
                for _ in range(self._max_batch):
                    got = receive()
                    if got is None:
                        break
                    data, stamp = got
                    if tag is not None and tag in data:
                        self.counters.own_echoes += 1
                        continue
                    msg = decode(data, stamp)
                    if msg is not None:          # None: the bus's filters or FD rule drop it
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

    def read_queued(self) -> None:
        """Read and dispatch now what the bus already holds, as the reader callback would on
        the event loop's next turn. For the in-process link (bus/in_process.py), whose end
        says how many frames wait (``waiting``): the emulator answers a SYNC inside the
        host's send, so a lock-step step finds its answers dispatched without a turn of the
        loop (a wake-up and two waits less per step). Elsewhere nothing is queued in Python
        and this does nothing; a pump with a reader thread reads by itself."""
        if self._reader_fd is not None and not self._closed and getattr(self.bus, "waiting", 0):
            self._on_readable()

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
