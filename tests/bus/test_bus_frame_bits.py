"""frame_bits against a slow, obviously-correct bit-by-bit model of a classic CAN frame."""

from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.bus.frame_bits import FIXED_TAIL_BITS, frame_bits, message_bits


# ------------------------------------------------------------------ reference model


def _bits(value: int, n: int) -> list[int]:
    return [(value >> i) & 1 for i in range(n - 1, -1, -1)]


def ref_crc15(bits: list[int]) -> int:
    """CRC-15/CAN exactly as ISO 11898-1 describes the shift register."""
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def ref_stuff_count(bits: list[int]) -> int:
    """Stuff bits a transmitter inserts into ``bits`` (stuff bits start the next run)."""
    count = 0
    prev, run = None, 0
    for b in bits:
        if b == prev:
            run += 1
        else:
            prev, run = b, 1
        if run == 5:
            count += 1
            prev, run = 1 - b, 1  # the inserted complement
    return count


def ref_frame_bits(aid: int, data: bytes, ext: bool, remote: bool, dlc: int) -> int:
    rtr = 1 if remote else 0
    if ext:
        head = [0] + _bits(aid >> 18, 11) + [1, 1] + _bits(aid & 0x3FFFF, 18) + [rtr, 0, 0]
    else:
        head = [0] + _bits(aid, 11) + [rtr, 0, 0]
    head += _bits(dlc, 4)
    payload = [] if remote else [b for byte in data for b in _bits(byte, 8)]
    crc_region = head + payload
    stuffed_region = crc_region + _bits(ref_crc15(crc_region), 15)
    return len(stuffed_region) + ref_stuff_count(stuffed_region) + 1 + 2 + 7 + 3


# ---------------------------------------------------------------------- the tests


def test_reference_model_sanity():
    # 34 zero bits (standard id 0, DLC 0, and CRC of all zeros is 0): a stuff bit after
    # zeros 5, 10, 15, 20, 25, 30 -> 6; 34 + 6 + 13 = 53.
    assert ref_crc15([0] * 19) == 0
    assert ref_stuff_count([0] * 34) == 6
    assert ref_frame_bits(0, b"", False, False, 0) == 53
    # five equal bits then one more equal bit: one stuff bit after the fifth
    assert ref_stuff_count([1] * 6) == 1
    # the stuff bit counts towards the next run: 00000 (stuff 1) 1111 -> 5 ones -> stuff
    assert ref_stuff_count([0] * 5 + [1] * 4) == 2


def test_all_zero_frames():
    assert frame_bits(0, b"") == 53  # see test_reference_model_sanity
    # 8 zero bytes: long zero runs stuff every 5 bits of the data field
    assert frame_bits(0, bytes(8)) == ref_frame_bits(0, bytes(8), False, False, 8)
    assert frame_bits(0, bytes(8)) == 127
    # 0x7FF with 0xFF data: the dominant RTR/IDE/r0 bits break the runs of ones
    assert frame_bits(0x7FF, b"\xff" * 8) == 126


def test_alternating_data_needs_no_data_stuffing():
    # 0x55 bytes alternate every bit: only header and CRC can stuff
    n = frame_bits(0x155, b"\x55" * 8)
    assert n == ref_frame_bits(0x155, b"\x55" * 8, False, False, 8)
    assert 111 <= n <= 115


def test_remote_frames_carry_no_data_bits():
    assert frame_bits(0x701, b"", is_remote=True, dlc=8) == ref_frame_bits(0x701, b"", False, True, 8)
    # data passed with a remote frame is not on the wire
    assert frame_bits(0x701, b"abc", is_remote=True, dlc=3) == frame_bits(0x701, b"", is_remote=True, dlc=3)


def test_extended_frames():
    for aid in (0, 0x1FFFFFFF, 0x18FF0001, 0x12345678 & 0x1FFFFFFF):
        for data in (b"", bytes(8), b"\xff" * 8, b"\x01\x02\x03"):
            assert frame_bits(aid, data, True) == ref_frame_bits(aid, data, True, False, len(data))


def test_fixed_tail():
    assert FIXED_TAIL_BITS == 1 + 2 + 7 + 3


@settings(max_examples=400, deadline=None)
@given(
    ext=st.booleans(),
    remote=st.booleans(),
    aid=st.integers(0, 0x1FFFFFFF),
    data=st.binary(max_size=8),
    dlc_remote=st.integers(0, 15),
)
def test_matches_bit_by_bit_reference(ext, remote, aid, data, dlc_remote):
    if not ext:
        aid &= 0x7FF
    dlc = dlc_remote if remote else len(data)
    expected = ref_frame_bits(aid, data, ext, remote, dlc)
    assert frame_bits(aid, data, ext, remote, dlc) == expected
    # the header caches must not change anything on a second call
    assert frame_bits(aid, data, ext, remote, dlc) == expected


@settings(max_examples=200, deadline=None)
@given(aid=st.integers(0, 0x7FF), data=st.binary(min_size=8, max_size=8))
def test_bounds_standard_8_bytes(aid, data):
    # 34 + 64 + 13 = 111 without stuffing; worst case floor((98 - 1) / 4) = 24 stuff bits
    assert 111 <= frame_bits(aid, data) <= 135


@settings(max_examples=200, deadline=None)
@given(aid=st.integers(0, 0x1FFFFFFF), data=st.binary(max_size=8))
def test_bounds_extended(aid, data):
    core = 54 + 8 * len(data)
    assert core + 13 <= frame_bits(aid, data, True) <= core + (core - 1) // 4 + 13


def test_dlc_above_8_is_8_bytes_on_the_wire():
    data = bytes(range(8))
    # DLC 9..15 is a legal code meaning 8 bytes; the DLC bits themselves differ
    assert frame_bits(0x123, data, dlc=15) == ref_frame_bits(0x123, data, False, False, 15)


def test_malformed_input_never_raises():
    assert frame_bits(0x123, bytes(20)) == frame_bits(0x123, bytes(8))  # > 8 bytes clipped
    assert frame_bits(0x123, b"\x01", dlc=8) > 0  # DLC says more than the data holds


def test_message_bits():
    msg = can.Message(arbitration_id=0x101, data=bytes(range(8)), is_extended_id=False)
    assert message_bits(msg) == frame_bits(0x101, bytes(range(8)))
    ext = can.Message(arbitration_id=0x18FF0001, data=b"\x01", is_extended_id=True)
    assert message_bits(ext) == frame_bits(0x18FF0001, b"\x01", True)
    rtr = can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False)
    assert message_bits(rtr) == frame_bits(0x701, b"", False, True, 1)
    err = can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8))
    assert message_bits(err) == 0
    fd = can.Message(arbitration_id=0x101, is_fd=True, data=bytes(64), is_extended_id=False)
    assert message_bits(fd) > 34 + 8 * 64


# ------------------------------------------------------------ batch_bits (pump hot path)

_message_kinds = st.fixed_dictionaries({
    "aid": st.integers(0, 0x1FFFFFFF),
    "ext": st.booleans(),
    "remote": st.booleans(),
    "error": st.booleans(),
    "data": st.binary(max_size=8) | st.binary(min_size=8, max_size=8),
    "dlc": st.none() | st.integers(0, 15),
})


def _message(kind) -> can.Message:
    aid = kind["aid"] if kind["ext"] else kind["aid"] & 0x7FF
    msg = can.Message(arbitration_id=aid, data=kind["data"], is_extended_id=kind["ext"],
                      is_remote_frame=kind["remote"], is_error_frame=kind["error"], check=False)
    if kind["dlc"] is not None:
        msg.dlc = kind["dlc"]
    return msg


@settings(max_examples=300, deadline=None)
@given(kinds=st.lists(_message_kinds, max_size=20))
def test_batch_bits_equals_message_bits_frame_by_frame(kinds):
    from handbus.bus.frame_bits import batch_bits

    msgs = [_message(k) for k in kinds]
    # twice: the first pass fills the header caches, the second takes the cached path
    assert batch_bits(msgs) == [message_bits(m) for m in msgs]
    assert batch_bits(msgs) == [ref_frame_bits(m.arbitration_id, bytes(m.data), m.is_extended_id,
                                               m.is_remote_frame, m.dlc) if not m.is_error_frame else 0
                                for m in msgs]


def test_batch_bits_raises_on_something_that_is_not_a_message():
    import pytest
    from handbus.bus.frame_bits import batch_bits

    with pytest.raises(AttributeError):
        batch_bits([can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False), object()])
