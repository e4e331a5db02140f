"""Bus counters: frames and bits per node, errors by kind, drops, and bus load.

The pump updates these for every frame, so updates are plain attribute increments on
``__slots__`` objects (no locks: everything runs in the event loop thread) and bus load
is kept in fixed-width time buckets rather than per frame. ``snapshot()`` turns it all
into a plain dict for printing or JSON.

Clock: bus load works on frame timestamps in python-can's clock (``time.time()``
seconds: SocketCAN kernel stamps, udp_multicast kernel stamps, virtual and slcan
``time.time()``). Frames without a timestamp get ``time.time()`` at the pump; a
monotonic clock would not be comparable with the stamped frames of the same bus.
"""

from __future__ import annotations

import time
from collections import deque

from .bus_errors import BusError, BusErrorKind

__all__ = ["BusCounters", "NodeCounters", "BitWindow"]


class NodeCounters:
    """Traffic of one node (the name given at subscribe time or passed to ``send``)."""

    __slots__ = ("name", "frames_in", "frames_out", "bits_in", "bits_out", "callback_errors")

    def __init__(self, name: str) -> None:
        self.name = name
        self.frames_in = 0
        self.frames_out = 0
        self.bits_in = 0
        self.bits_out = 0
        self.callback_errors = 0

    def snapshot(self) -> dict[str, int]:
        return {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "bits_in": self.bits_in,
            "bits_out": self.bits_out,
            "callback_errors": self.callback_errors,
        }


class BitWindow:
    """Bits on the wire over a sliding window, in buckets of ``resolution`` seconds.

    ``add`` is the hot path: one multiply, one compare, one add in the common case of a
    frame landing in the current bucket. Frames are expected in (roughly) time order; a
    frame older than the current bucket is added to the current bucket.

    The pump inlines that common case (``FramePump._dispatch_batch``): a frame with
    ``0 <= timestamp * _inv < _cur_end`` belongs to the current bucket (``_cur_end`` is
    ``_cur + 1`` as a float, so no int() per frame); anything else goes through ``add``.
    """

    __slots__ = ("window", "resolution", "_inv", "_nbuckets", "_cur", "_cur_end", "_cur_bits", "_old")

    def __init__(self, window: float = 1.0, resolution: float = 0.01) -> None:
        if window <= 0 or resolution <= 0 or resolution > window:
            raise ValueError("need 0 < resolution <= window")
        self.window = window
        self.resolution = resolution
        self._inv = 1.0 / resolution
        self._nbuckets = max(1, round(window / resolution))
        self._cur = -1  # bucket number of the newest bucket
        self._cur_end = 0.0  # float(_cur + 1): see the class docstring
        self._cur_bits = 0
        self._old: deque[tuple[int, int]] = deque()  # (bucket, bits), older buckets

    def add(self, timestamp: float, bits: int) -> None:
        bucket = int(timestamp * self._inv)
        if bucket <= self._cur:
            self._cur_bits += bits
        else:
            self._roll(bucket)
            self._cur_bits = bits

    def _roll(self, bucket: int) -> None:
        if self._cur_bits:
            self._old.append((self._cur, self._cur_bits))
        self._cur = bucket
        self._cur_end = float(bucket + 1)
        self._cur_bits = 0
        oldest = bucket - self._nbuckets
        old = self._old
        while old and old[0][0] <= oldest:
            old.popleft()

    def bits(self, now: float | None = None) -> int:
        """Bits in the window ending at ``now`` (default: ``time.time()``)."""
        bucket = int((time.time() if now is None else now) * self._inv)
        oldest = bucket - self._nbuckets  # buckets (oldest, bucket] are in the window
        total = self._cur_bits if oldest < self._cur <= bucket else 0
        for b, n in self._old:
            if oldest < b <= bucket:
                total += n
        return total


class BusCounters:
    """Everything the pump counts on one bus.

    Attributes are public ints so the pump (and tests) update and read them directly:

    - ``frames_in`` / ``frames_out`` / ``bits_in`` / ``bits_out``: all data and remote
      frames received (own echoes excluded) / sent on the wire.
    - ``unhandled``: received frames on an id nobody subscribed; per id in
      ``unhandled_ids`` (at most ``MAX_UNHANDLED_IDS`` distinct ids, the rest lumped).
    - ``error_frames`` and ``errors`` (kind -> count): decoded SocketCAN error frames.
    - drops: ``own_echoes`` (our own frames coming back, dropped), ``tx_queue_full``
      (sends the interface refused because its queue was full, each one queued for
      retry), ``tx_dropped`` (frames given up: backlog overflow or left at shutdown),
      ``callback_errors`` (subscriber callbacks that raised), ``malformed`` (receive
      failures: undecodable datagrams, interface read errors).
    - ``tx_errors``: sends that failed for another reason than a full queue.
    """

    MAX_UNHANDLED_IDS = 1024

    __slots__ = (
        "bitrate",
        "frames_in",
        "frames_out",
        "bits_in",
        "bits_out",
        "unhandled",
        "unhandled_ids",
        "error_frames",
        "errors",
        "own_echoes",
        "tx_queue_full",
        "tx_dropped",
        "tx_errors",
        "callback_errors",
        "malformed",
        "tx_backlog",
        "tx_backlog_max",
        "nodes",
        "window",
    )

    def __init__(self, bitrate: int, *, window: float = 1.0, resolution: float = 0.01) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate!r}")
        self.bitrate = bitrate
        self.frames_in = 0
        self.frames_out = 0
        self.bits_in = 0
        self.bits_out = 0
        self.unhandled = 0
        self.unhandled_ids: dict[int, int] = {}
        self.error_frames = 0
        self.errors: dict[BusErrorKind, int] = {}
        self.own_echoes = 0
        self.tx_queue_full = 0
        self.tx_dropped = 0
        self.tx_errors = 0
        self.callback_errors = 0
        self.malformed = 0
        self.tx_backlog = 0  # frames waiting in the pump's backlog right now
        self.tx_backlog_max = 0  # high-water mark
        self.nodes: dict[str, NodeCounters] = {}
        self.window = BitWindow(window, resolution)  # rx and tx bits together

    def node(self, name: str) -> NodeCounters:
        """The counters of node ``name``, created on first use."""
        nc = self.nodes.get(name)
        if nc is None:
            nc = self.nodes[name] = NodeCounters(name)
        return nc

    def count_unhandled(self, key: int) -> None:
        self.unhandled += 1
        ids = self.unhandled_ids
        if key in ids:
            ids[key] += 1
        elif len(ids) < self.MAX_UNHANDLED_IDS:
            ids[key] = 1
        else:
            ids[-1] = ids.get(-1, 0) + 1  # -1: "other ids"

    def count_error(self, err: BusError) -> None:
        self.error_frames += 1
        errors = self.errors
        for kind in err.kinds:
            errors[kind] = errors.get(kind, 0) + 1

    def bus_load(self, now: float | None = None) -> float:
        """Fraction of the bit rate used over the window ending at ``now``.

        Both directions count: on CAN every frame on the wire occupies the one medium,
        whoever sent it. ``now`` defaults to ``time.time()`` (the frames' clock).
        """
        return self.window.bits(now) / (self.window.window * self.bitrate)

    def snapshot(self, now: float | None = None) -> dict:
        """A plain dict (str keys, ints and floats) for printing or ``json.dumps``."""
        return {
            "bitrate": self.bitrate,
            "bus_load": round(self.bus_load(now), 6),
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "bits_in": self.bits_in,
            "bits_out": self.bits_out,
            "unhandled": self.unhandled,
            "unhandled_ids": {
                ("other" if k == -1 else _id_name(k)): n for k, n in self.unhandled_ids.items()
            },
            "error_frames": self.error_frames,
            "errors": {k.value: n for k, n in self.errors.items()},
            "drops": {
                "own_echoes": self.own_echoes,
                "tx_queue_full": self.tx_queue_full,
                "tx_dropped": self.tx_dropped,
                "callback_errors": self.callback_errors,
                "malformed": self.malformed,
            },
            "tx_errors": self.tx_errors,
            "tx_backlog": self.tx_backlog,
            "tx_backlog_max": self.tx_backlog_max,
            "nodes": {name: nc.snapshot() for name, nc in self.nodes.items()},
        }


EXTENDED_KEY = 0x80000000  # dispatch keys: extended ids carry CAN_EFF_FLAG, as in SocketCAN


def _id_name(key: int) -> str:
    if key & EXTENDED_KEY:
        return f"0x{key & 0x1FFFFFFF:08X}x"
    return f"0x{key:03X}"
