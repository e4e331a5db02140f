"""Reassembly of tactile images from their 15 segments (docs/protocol.md "Tactile array").

Segments of one image may arrive in any order, but an image is whole only when all 15
indices with its counter arrived. Frames of one node keep their order on CAN, so once a
segment with another counter arrives, the image being assembled can no longer complete:
it is torn, counted and dropped (never passed on half old, half new). Every image the
array sent ends up in exactly one counter (while fewer than 256 in a row are lost):
``images`` (whole), ``torn_images`` (some segments arrived), ``lost_images`` (none did,
from jumps in the counter). A segment index seen twice for one image, or a segment of the
image just completed, is a duplicate: counted and dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

from handbus.protocol.tactile import Segment
from handbus.protocol.tactile_layout import SEGMENTS_PER_IMAGE, TAXEL_COUNT, TAXELS_PER_SEGMENT

_ALL_SEGMENTS = (1 << SEGMENTS_PER_IMAGE) - 1


@dataclass
class TactileCounters:
    images: int = 0              # whole images delivered
    torn_images: int = 0
    lost_images: int = 0
    duplicate_segments: int = 0
    malformed_frames: int = 0    # wrong DLC or segment index > 14


class ImageAssembler:
    """Feed it decoded segments in arrival order; it returns each whole image once."""

    __slots__ = ("_counters", "_codes", "_received", "_counter", "_timestamp", "_last_counter")

    def __init__(self, counters: TactileCounters):
        self._counters = counters
        self._codes = bytearray(SEGMENTS_PER_IMAGE * TAXELS_PER_SEGMENT)
        self._received = 0               # bit i set: segment i of the current image arrived
        self._counter: int | None = None  # counter of the image being assembled
        self._timestamp = 0.0
        self._last_counter: int | None = None  # counter of the newest image started

    def reset(self) -> None:
        """Forget the partial image and the counter history (stream restarted)."""
        self._received = 0
        self._counter = None
        self._last_counter = None

    @property
    def pending(self) -> bool:
        """Some segments of an image arrived and it is not complete yet."""
        return self._counter is not None

    def on_segment(self, segment: Segment, timestamp: float) -> tuple[bytes, int, float] | None:
        """(86 pressure codes, image counter, first segment's timestamp) when whole, else None."""
        counter = segment.image_counter
        if counter != self._counter:
            if self._counter is None and counter == self._last_counter:
                self._counters.duplicate_segments += 1  # late copy from the image just completed
                return None
            counters = self._counters
            if self._counter is not None:
                counters.torn_images += 1
            if self._last_counter is not None:
                counters.lost_images += (counter - self._last_counter - 1) & 0xFF
            self._counter = self._last_counter = counter
            self._received = 0
            self._timestamp = timestamp
        bit = 1 << segment.index
        if self._received & bit:
            self._counters.duplicate_segments += 1
            return None
        self._received |= bit
        start = segment.index * TAXELS_PER_SEGMENT
        self._codes[start:start + TAXELS_PER_SEGMENT] = segment.taxels
        if self._received != _ALL_SEGMENTS:
            return None
        self._counter = None
        self._counters.images += 1
        return bytes(self._codes[:TAXEL_COUNT]), counter, self._timestamp
