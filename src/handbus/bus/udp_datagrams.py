"""Datagram-level I/O for python-can's ``udp_multicast`` bus: the same frames, less per frame.

Why: on udp_multicast every frame costs python-can ~12 us to receive on the development box
(``BusABC.recv`` bookkeeping, a ``select(0)`` per call, ``recvmsg``, msgpack, a checked
``Message``) and a sender hears its own frames back through the multicast loopback, so
the emulator receives twice the frames it needs. With the datagram in hand, an echo can be
recognised by its bytes (a multiset of the datagrams we sent) without decoding it, and a
drain loop needs no ``select`` per frame.

What it relies on, python-can 4.6 ``can/interfaces/udp_multicast``: ``UdpMulticastBus``
keeps a ``GeneralPurposeUdpMulticastBus`` in ``_multicast``, which owns the socket
(``_socket``), the destination (``_send_destination``), ``max_buffer`` and the
``SO_TIMESTAMPNS`` ancillary layout; frames are ``utils.pack_message`` /
``utils.unpack_message`` msgpack blobs. ``UdpDatagrams.attach`` checks every one of those
and returns None when anything differs (another python-can, macOS without nanosecond
stamps), and callers then use ``bus.recv``/``bus.send`` as before.

Equivalence with ``bus.recv(0)``: the same datagram, kernel timestamp and decoding
(``unpack_message(..., check=True)``, errors as ``CanOperationError``), FD frames dropped
on a non-FD bus, the bus's software filters applied. Not replicated: python-can's
per-frame debug log line (level 9 on the ``can`` logger).
"""

from __future__ import annotations

import select
import socket
import struct

import can

__all__ = ["UdpDatagrams"]

try:  # python-can's own codec, so the bytes are exactly what UdpMulticastBus sends
    from can.interfaces.udp_multicast.utils import pack_message, unpack_message
except ImportError:  # pragma: no cover - msgpack or the interface missing
    pack_message = unpack_message = None

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)


class UdpDatagrams:
    """Raw datagram access to one python-can ``UdpMulticastBus`` (see the module docstring)."""

    __slots__ = ("bus", "_socket", "_destination", "_max_buffer", "_ancillary", "_stamp", "_fd_ok", "_templates")

    _TEMPLATES_MAX = 4096

    def __init__(self, bus: can.BusABC, multicast) -> None:
        self.bus = bus
        self._socket: socket.socket = multicast._socket
        self._destination = multicast._send_destination
        self._max_buffer = multicast.max_buffer
        self._ancillary = multicast.received_ancillary_buffer_size
        self._stamp = struct.Struct(multicast.received_timestamp_struct)
        self._fd_ok = getattr(bus, "protocol", None) is can.CanProtocol.CAN_FD
        # (arbitration id, data length) -> (bytes before the data, bytes after it)
        self._templates: dict[tuple[int, int], tuple[bytes, bytes] | bool] = {}

    @classmethod
    def attach(cls, bus: can.BusABC) -> UdpDatagrams | None:
        """For a python-can 4.x ``UdpMulticastBus`` whose internals are as expected, else None."""
        if pack_message is None or not _DONTWAIT:
            return None
        if not any(c.__name__ == "UdpMulticastBus" for c in type(bus).__mro__):
            return None
        multicast = getattr(bus, "_multicast", None)
        needed = ("_socket", "_send_destination", "max_buffer", "received_ancillary_buffer_size",
                  "received_timestamp_struct", "timestamp_nanosecond")
        if multicast is None or not all(hasattr(multicast, name) for name in needed):
            return None
        if multicast.timestamp_nanosecond is not True or not isinstance(multicast._socket, socket.socket):
            return None
        if not callable(getattr(bus, "_matches_filters", None)):
            return None
        try:
            return cls(bus, multicast)
        except (AttributeError, TypeError, ValueError, struct.error):
            return None

    # -- receive ---------------------------------------------------------------------------
    def receive(self) -> tuple[bytes, float] | None:
        """The next datagram and its kernel timestamp without waiting; None if none is queued."""
        sock = self._socket
        flags = _DONTWAIT  # one syscall, no select(0) before it
        if sock.gettimeout():
            # timeout mode (a send with a positive timeout put it there): CPython would wait
            # up to that long before reading, so look first, as python-can does
            if not select.select([sock], [], [], 0)[0]:
                return None
            flags = 0
        try:
            data, ancillary, _flags, _sender = sock.recvmsg(self._max_buffer, self._ancillary, flags)
        except BlockingIOError:
            return None
        if len(ancillary) != 1:
            raise can.CanOperationError("Only requested a single extra field but got a different amount")
        level, kind, stamp = ancillary[0]
        if level != socket.SOL_SOCKET or kind != _SO_TIMESTAMPNS:
            raise can.CanOperationError("received control message type that was not requested")
        seconds, nanoseconds = self._stamp.unpack(stamp)
        if nanoseconds >= 1e9:
            raise can.CanOperationError(
                f"Timestamp nanoseconds field was out of range: {nanoseconds} not less than 1e9")
        return data, seconds + nanoseconds * 1.0e-9

    def decode(self, data: bytes, timestamp: float) -> can.Message | None:
        """The message of one datagram, as ``bus.recv`` returns it; None if the bus drops it."""
        try:
            msg = unpack_message(data, replace={"timestamp": timestamp}, check=True)
        except Exception as exc:  # noqa: BLE001 - python-can wraps every decoding failure so
            raise can.CanOperationError("could not unpack received message") from exc
        if msg.is_fd and not self._fd_ok:
            return None
        return msg if self.bus._matches_filters(msg) else None

    def recv(self) -> can.Message | None:
        """``bus.recv(0)``: the next frame if one is queued, else None."""
        got = self.receive()
        return None if got is None else self.decode(*got)

    # -- send ------------------------------------------------------------------------------
    def encode(self, msg: can.Message) -> bytes:
        """The datagram ``bus.send(msg)`` would put on the wire."""
        if msg.is_fd and not self._fd_ok:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        return pack_message(msg)

    def encode_frame(self, arbitration_id: int, data: bytes) -> bytes:
        """``encode`` of a standard-id data frame ``Message(arbitration_id, data)``, without
        building the Message: the datagram of a frame differs from another of the same id
        and length only in the data bytes, so it is a cached prefix + data + suffix (taken
        from ``pack_message`` itself, and checked, the first time)."""
        key = (arbitration_id, len(data))
        template = self._templates.get(key)
        if template is None:
            template = self._template(arbitration_id, len(data))
        if template is False:
            return self.encode(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        return template[0] + data + template[1]

    def _template(self, arbitration_id: int, n: int):
        zeros, ones = bytes(n), b"\xff" * n
        a = self.encode(can.Message(arbitration_id=arbitration_id, data=zeros, is_extended_id=False))
        b = self.encode(can.Message(arbitration_id=arbitration_id, data=ones, is_extended_id=False))
        i = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), len(a)) if n else len(a)
        template = (a[:i], a[i + n:])
        probe = bytes(range(n))
        if (len(a) != len(b) or a[i:i + n] != zeros or b[i:i + n] != ones or b[:i] != template[0]
                or b[i + n:] != template[1]
                or template[0] + probe + template[1]
                != self.encode(can.Message(arbitration_id=arbitration_id, data=probe, is_extended_id=False))):
            template = False  # not the layout expected: build Messages for this one
        if len(self._templates) >= self._TEMPLATES_MAX:
            self._templates.clear()
        self._templates[(arbitration_id, n)] = template
        return template

    def send_nowait(self, data: bytes) -> None:
        """Send one datagram from ``encode`` without ever blocking, whatever the socket's
        timeout mode: BlockingIOError when the socket's buffer is full (the pump's "busy":
        it backlogs the frame), other failures as python-can's ``CanOperationError``."""
        try:
            self._socket.sendto(data, _DONTWAIT, self._destination)
        except BlockingIOError:
            raise
        except OSError as error:
            raise can.CanOperationError("failed to send via socket") from error

    def send(self, data: bytes) -> None:
        """Send one datagram from ``encode``; errors as python-can's blocking ``send``."""
        sock = self._socket
        if sock.gettimeout() is not None:  # python-can's default send blocks
            sock.settimeout(None)
            multicast = self.bus._multicast
            multicast._last_send_timeout = None  # keep python-can's cache of it right
        try:
            sent = sock.sendto(data, self._destination)
        except TimeoutError:  # pragma: no cover - blocking socket
            raise can.CanTimeoutError() from None
        except OSError as error:
            raise can.CanOperationError("failed to send via socket") from error
        if sent < len(data):  # pragma: no cover - a datagram is sent whole or not at all
            raise can.CanTimeoutError()
