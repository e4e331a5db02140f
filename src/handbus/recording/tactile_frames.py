"""Whole tactile images reassembled from the raw frames of a recording (its 15 segments).

The MCAP writer runs this over the frames it writes, so a recording's /<device>/image
channel needs no driver and a BLF recording converts with its images. An image whose
segments are not all seen before the next image starts (a lost frame) makes no image.
"""

from __future__ import annotations

from handbus.protocol.cob_id import FUNCTION_OF, Function
from handbus.protocol.tactile import decode_segment
from handbus.protocol.tactile_layout import SEGMENTS_PER_IMAGE, TAXEL_COUNT, TAXELS_PER_SEGMENT


class TactileFrames:
    """``feed(msg)`` per frame; returns ``(node_id, codes)`` when an image completes, else None."""

    def __init__(self):
        self._images: dict[int, tuple[int, bytearray, set]] = {}
        self.malformed = 0

    def feed(self, msg) -> tuple[int, bytes] | None:
        entry = FUNCTION_OF.get(msg.arbitration_id)
        if entry is None or entry[0] is not Function.TACTILE_SEGMENT or msg.is_extended_id or msg.is_remote_frame:
            return None
        node = entry[1]
        try:
            seg = decode_segment(bytes(msg.data))
        except Exception:  # noqa: BLE001 - a malformed segment makes no image; it stays in the raw channel
            self.malformed += 1
            return None
        image = self._images.get(node)
        if image is None or image[0] != seg.image_counter:
            image = self._images[node] = (seg.image_counter, bytearray(SEGMENTS_PER_IMAGE * TAXELS_PER_SEGMENT), set())
        _counter, codes, seen = image
        codes[seg.index * TAXELS_PER_SEGMENT:(seg.index + 1) * TAXELS_PER_SEGMENT] = seg.taxels
        seen.add(seg.index)
        if len(seen) < SEGMENTS_PER_IMAGE:
            return None
        del self._images[node]
        return node, bytes(codes[:TAXEL_COUNT])
