"""Frames of the tactile array: image segments and the command/response pair (hand.dbc).

The command and response frames share the F/T board's layout (docs/protocol.md), so their
codecs are those of ``ft_board``; the array understands START/STOP/READ_SERIAL/READ_STATUS
and READ_SCALE (its pressure LSB in Pa: the codes' unit is the array's, not a constant).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from handbus.errors import ProtocolError
from handbus.protocol.tactile_layout import SEGMENTS_PER_IMAGE, TAXEL_COUNT, TAXELS_PER_SEGMENT

_SEGMENT = struct.Struct("<BB6s")

TACTILE_COMMANDS = frozenset({0x01, 0x02, 0x06, 0x07, 0x08})


class Segment(NamedTuple):
    image_counter: int
    index: int
    taxels: bytes  # 6 pressure codes


def encode_segment(image_counter: int, index: int, taxels: bytes) -> bytes:
    if not 0 <= index < SEGMENTS_PER_IMAGE:
        raise ValueError(f"tactile segment index {index} out of range 0..{SEGMENTS_PER_IMAGE - 1}")
    if len(taxels) > TAXELS_PER_SEGMENT:
        raise ValueError(f"a tactile segment carries at most {TAXELS_PER_SEGMENT} taxels, got {len(taxels)}")
    return _SEGMENT.pack(image_counter & 0xFF, index, taxels.ljust(TAXELS_PER_SEGMENT, b"\x00"))


def decode_segment(data: bytes) -> Segment:
    if len(data) != 8:
        raise ProtocolError(f"tactile segment must have DLC 8, got {len(data)}")
    counter, index, taxels = _SEGMENT.unpack(data)
    if index >= SEGMENTS_PER_IMAGE:
        raise ProtocolError(f"tactile segment index {index} out of range 0..{SEGMENTS_PER_IMAGE - 1}")
    return Segment(counter, index, taxels)


def split_image(image_counter: int, codes: bytes) -> list[bytes]:
    """Payloads of the 15 segments of one 86-byte image of pressure codes."""
    if len(codes) != TAXEL_COUNT:
        raise ValueError(f"a tactile image has {TAXEL_COUNT} taxels, got {len(codes)}")
    step = TAXELS_PER_SEGMENT
    return [encode_segment(image_counter, i, codes[i * step:(i + 1) * step]) for i in range(SEGMENTS_PER_IMAGE)]
