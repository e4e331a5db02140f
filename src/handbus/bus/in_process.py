"""An in-process CAN link: two python-can bus ends in one process, with no threads and no
syscall per frame, for lock-step runs where the emulated rig lives in the host's process
(the experiments, most tests).

Why: on python-can's ``virtual`` interface every frame of a lock-step step crossed four
threads (the host's loop, the pump's reader thread, the emulator's receive thread and its
simulation thread), each hand-off a queue, a wake-up and a turn of the interpreter lock.
Here the host's ``send`` hands the frame to the device end's handler on the calling thread
(the emulator steps its world and answers right there, lock-step), and what the device end
sends queues on the host end, whose ``fileno()`` is readable while frames wait, so the frame
pump reads it in its loop like a socket (``add_reader``), one wake-up per burst.

    host_end, device_end = in_process_pair()
    device_end.on_frame = handler            # called with every frame the host sends
    FramePump(host_end)                      # reads what the device end sends

Each frame arrives as a copy of the sender's ``can.Message``, stamped when sent, as python-can's
``virtual`` delivers it; a sender never hears itself (like ``virtual`` with
receive_own_messages off). Thread-safe: either end may send from any
thread (the device end's wall-clock timers send from their own).
"""

from __future__ import annotations

import collections
import select
import socket
import threading
import time
from typing import Callable

import can

__all__ = ["InProcessBus", "in_process_pair"]


class InProcessBus(can.BusABC):
    """One end of an `in_process_pair`. Frames sent here go to the peer: to its ``on_frame``
    handler when it has one (synchronously), else into its receive queue."""

    def __init__(self, channel: str = "in-process", **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"in-process {channel}"
        self.peer: InProcessBus | None = None
        #: Called with each frame the peer sends, on the peer's sending thread (None: queue it).
        self.on_frame: Callable[[can.Message], None] | None = None
        self._queue: collections.deque[can.Message] = collections.deque()
        self._lock = threading.Lock()
        self._signalled = False
        # Readiness for a selector: one byte in the socket pair while frames wait.
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._closed = False

    # -- python-can ----------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        peer = self.peer
        if self._closed or peer is None or peer._closed:
            raise can.CanOperationError("in-process bus: the link is closed")
        # A copy stamped now, as python-can's virtual bus delivers: the sender may reuse its
        # Message (the drivers' precompiled RPDOs), the receiver may keep this one.
        peer._arrive(can.Message(
            timestamp=time.time(), arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, dlc=msg.dlc,
            data=bytes(msg.data), is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator, channel=self.channel_info, check=False))

    def _recv_internal(self, timeout: float | None):
        with self._lock:
            if self._queue:
                msg = self._queue.popleft()
                if not self._queue:
                    self._clear_signal()
                return msg, False
        if not timeout:
            return None, False
        # A blocking read (python-can's recv with a timeout): wait on the readiness socket.
        ready, _, _ = select.select([self._wake_r], [], [], timeout)
        if not ready:
            return None, False
        return self._recv_internal(0)

    def fileno(self) -> int:
        return self._wake_r.fileno()

    def shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._wake_r.close()
        self._wake_w.close()
        super().shutdown()

    # -- the link ------------------------------------------------------------------------
    def _arrive(self, msg: can.Message) -> None:
        handler = self.on_frame
        if handler is not None:
            handler(msg)
            return
        with self._lock:
            self._queue.append(msg)
            if not self._signalled:
                self._signalled = True
                try:
                    self._wake_w.send(b"\0")
                except OSError:      # closed under us: the frame is dropped with the link
                    pass

    def _clear_signal(self) -> None:
        if self._signalled:
            self._signalled = False
            try:
                self._wake_r.recv(64)
            except OSError:
                pass

    @property
    def waiting(self) -> int:
        """Frames queued at this end, not read yet."""
        return len(self._queue)


def in_process_pair(channel: str = "in-process") -> tuple[InProcessBus, InProcessBus]:
    """(host end, device end), linked to each other."""
    host, device = InProcessBus(f"{channel}/host"), InProcessBus(f"{channel}/device")
    host.peer, device.peer = device, host
    return host, device
