"""The frame pump's transmit side (pump.py, "Transmit" in its docstring): the non-blocking
send, the ordered backlog with its drop-oldest bound, and the retry on fd writability or a
backoff timer.

FramePump takes these methods from ``_PumpTransmit``; the state they use is set up in
FramePump.__init__.
"""

from __future__ import annotations

import asyncio
import logging
import time

import can

from .counters import NodeCounters
from .frame_bits import message_bits
from .pump_interfaces import _busy_error

# the pump's one logger, whichever of its modules logs
log = logging.getLogger("handbus.bus.pump")

_SENT, _BUSY, _FAILED = 0, 1, 2
_RETRY_MIN = 0.001
_RETRY_MAX = 0.05


class _PumpTransmit:
    """FramePump's transmit side (see the module docstring)."""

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
            udp = self._udp
            if tag is not None and udp is not None:
                # udp_multicast with the datagram path attached: the datagram python-can
                # would send, straight to the socket (no select() per frame, never blocks)
                old = msg.channel
                msg.channel = tag
                try:
                    data = udp.encode(msg)
                finally:
                    msg.channel = old
                udp.send_nowait(data)
            elif tag is not None:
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
