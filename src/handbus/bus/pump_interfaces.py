"""What the frame pump (pump.py) knows of python-can's interfaces, by class name so their
modules are not imported: which have a usable fd, which is udp_multicast, what a "queue full"
send failure looks like, and the ``bus.send`` timeout each takes.
"""

from __future__ import annotations

import errno

import can

_BUSY_ERRNOS = {errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK}
_FD_READER_BUSES = {"SocketcanBus", "UdpMulticastBus", "InProcessBus"}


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

    socketcan (one frame per write), udp_multicast (one datagram), virtual and in-process
    (one queue put) either take the whole frame or raise, so 0 is safe. Serial-line interfaces (slcan
    and friends) write a byte stream: pyserial with write_timeout=0 may write part of a
    command and drop the rest, corrupting the stream, so they keep the blocking default
    (a few bytes into the OS buffer: short unless the adapter stalls).
    """
    names = {c.__name__ for c in type(bus).__mro__}
    if names & {"SocketcanBus", "UdpMulticastBus", "VirtualBus", "InProcessBus"}:
        return 0
    return None
