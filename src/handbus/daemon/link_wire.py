"""The pipe between hand-daemon and its MQTT link process (link_process.py, link_child.py):
length-prefixed pickled tuples, one per message.

Pickle because both ends are this package's own code, started by the daemon itself, and it
is the cheapest encoding for the dicts that cross (a telemetry message, a reply): nothing
from the network is unpickled here; what clients send crosses as the raw bytes of their
payload.

Messages, child -> daemon: ``("estop", stats, sent)`` the moment anything arrives on
cmd/estop (``sent``: the byte on the e-stop's own pipe went, link_process.StopPipe);
``("request", name, payload, response_topic, correlation, retained, stopped, stats)``;
``("stats", stats)``. Daemon -> child: ``("config", dict)`` first, then ``("reply",
response_topic, correlation, name, payload)``, ``("telemetry", device, message)``,
``("event", kind, message)``, ``("status", snapshot)``, ``("close",)``.
"""

from __future__ import annotations

import pickle
import struct

_LENGTH = struct.Struct(">I")
#: Far above any message the daemon sends (a reply is capped by the API at 64 KiB of JSON).
MAX_FRAME = 16 * 1024 * 1024


def frame(message: tuple) -> bytes:
    body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _LENGTH.pack(len(body)) + body


class FrameReader:
    """Bytes in, whole messages out (``feed(data)`` returns the messages completed)."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[tuple]:
        self._buffer += data
        out = []
        view = self._buffer
        start = 0
        while len(view) - start >= _LENGTH.size:
            (length,) = _LENGTH.unpack_from(view, start)
            if length > MAX_FRAME:
                raise ValueError(f"link pipe: a frame of {length} bytes (most {MAX_FRAME}): the stream is corrupt")
            end = start + _LENGTH.size + length
            if len(view) < end:
                break
            out.append(pickle.loads(view[start + _LENGTH.size:end]))
            start = end
        del self._buffer[:start]
        return out
