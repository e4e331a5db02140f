"""The precompiled F/T and tactile codecs equal what cantools reads from hand.dbc.

Both directions, byte for byte: our frame decoded by cantools gives the fields we encoded,
and cantools' frame for the same fields is our frame and decodes back through our codec.
"""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.errors import ProtocolError
from handbus.protocol import definition_path, ft_board, tactile
from handbus.protocol.tactile_layout import (
    PRESSURE_LSB_PA, SEGMENTS_PER_IMAGE, TAXEL_COUNT, TAXELS_PER_SEGMENT,
)

PROPERTY = settings(max_examples=500, deadline=None)
LIGHT = settings(max_examples=200, deadline=None)  # properties with a small input space
DBC = cantools.database.load_file(str(definition_path("hand.dbc")))

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
adc = st.integers(0, ft_board.ADC_MAX)
frames8 = st.binary(min_size=8, max_size=8)
wrong_dlc = st.binary(max_size=16).filter(lambda b: len(b) != 8)


def _dbc_decode(name: str, frame: bytes, scaling: bool = True) -> dict:
    return DBC.get_message_by_name(name).decode(frame, decode_choices=False, scaling=scaling)


def _dbc_encode(name: str, fields: dict) -> bytes:
    return DBC.get_message_by_name(name).encode(fields, scaling=True, strict=True)


# ---- F/T samples ------------------------------------------------------------------------

def _sample_fields(half: str, counts, sequence: int, status: int) -> dict:
    """The DBC signals of one sample frame, from the docs' description of the status byte."""
    first = 0 if half == "A" else 3
    fields = {f"Gauge{first + i}": c for i, c in enumerate(counts)}
    fields["Sequence"] = sequence
    fields.update({f"Saturated{i}": status >> i & 1 for i in range(6)})
    fields["SyncMode"] = status >> 6 & 1
    fields["BoardFault"] = status >> 7 & 1
    return fields


@PROPERTY
@given(half=st.sampled_from("AB"), counts=st.tuples(adc, adc, adc), sequence=u8, status=u8)
def test_sample_half_equals_dbc_both_ways(half, counts, sequence, status):
    name = f"FT_SAMPLE_{half}"
    ours = ft_board.encode_sample_half(*counts, sequence, status)
    fields = _sample_fields(half, counts, sequence, status)
    assert _dbc_decode(name, ours) == fields
    theirs = _dbc_encode(name, fields)
    assert theirs == ours
    assert ft_board.decode_sample_half(theirs) == ft_board.SampleHalf(counts, sequence, status)


@LIGHT
@given(counts=st.tuples(adc, adc, adc), sequence=st.integers(0, 10**6), status=u8)
def test_sample_sequence_wraps_modulo_256(counts, sequence, status):
    frame = ft_board.encode_sample_half(*counts, sequence, status)
    assert ft_board.decode_sample_half(frame).sequence == sequence % 256


def test_status_bit_constants_are_the_dbc_signals():
    message = DBC.get_message_by_name("FT_SAMPLE_A")
    status_byte_start = message.get_signal_by_name("Sequence").start + 8
    bit = {s.name: 1 << (s.start - status_byte_start) for s in message.signals if s.length == 1}
    assert bit["SyncMode"] == ft_board.STATUS_SYNC_MODE
    assert bit["BoardFault"] == ft_board.STATUS_FAULT
    assert sum(bit[f"Saturated{i}"] for i in range(ft_board.CHANNELS)) == ft_board.SATURATION_MASK
    gauge = message.get_signal_by_name("Gauge0")
    assert (gauge.length, gauge.maximum) == (ft_board.ADC_BITS, ft_board.ADC_MAX)


@PROPERTY
@given(frame=frames8)
def test_any_sample_frame_decodes_like_dbc_or_is_rejected_for_counts_above_12_bits(frame):
    raw = [int.from_bytes(frame[i:i + 2], "little") for i in (0, 2, 4)]
    if max(raw) > ft_board.ADC_MAX:
        with pytest.raises(ProtocolError, match="12-bit"):
            ft_board.decode_sample_half(frame)
        return
    half = ft_board.decode_sample_half(frame)
    fields = _dbc_decode("FT_SAMPLE_A", frame)
    assert half.counts == (fields["Gauge0"], fields["Gauge1"], fields["Gauge2"])
    assert _sample_fields("A", half.counts, half.sequence, half.status) == fields


@LIGHT
@given(counts=st.tuples(adc, adc, adc), bad=st.integers(ft_board.ADC_MAX + 1, 0xFFFF),
       where=st.integers(0, 2))
def test_sample_with_a_count_above_4095_is_a_protocol_error(counts, bad, where):
    counts = list(counts)
    counts[where] = bad
    frame = bytes(b for c in counts for b in c.to_bytes(2, "little")) + b"\x00\x00"
    with pytest.raises(ProtocolError):
        ft_board.decode_sample_half(frame)


# ---- F/T and tactile command/response (one layout, two DBC messages) --------------------

@PROPERTY
@given(name=st.sampled_from(["FT_COMMAND", "TACTILE_COMMAND"]), command=u8, argument=u8, value=u16)
def test_command_equals_dbc_both_ways(name, command, argument, value):
    ours = ft_board.encode_command(command, argument, value)
    fields = {"Command": command, "Argument": argument, "Value": value}
    assert _dbc_decode(name, ours) == fields
    assert ours[4:] == b"\x00\x00\x00\x00"  # docs: bytes 4-7 zero
    theirs = _dbc_encode(name, fields)
    assert theirs == ours
    assert ft_board.decode_command(theirs) == ft_board.CommandFrame(command, argument, value)


@PROPERTY
@given(name=st.sampled_from(["FT_RESPONSE", "TACTILE_RESPONSE"]), command=u8,
       result=st.sampled_from(list(ft_board.FtResult)), argument=u8, value=u32)
def test_response_equals_dbc_both_ways(name, command, result, argument, value):
    ours = ft_board.encode_response(command, result, argument, value)
    fields = {"Command": command, "Result": int(result), "Argument": argument, "Value": value}
    assert _dbc_decode(name, ours) == fields
    assert ours[3] == 0  # docs: byte 3 zero
    theirs = _dbc_encode(name, fields)
    assert theirs == ours
    assert ft_board.decode_response(theirs) == ft_board.ResponseFrame(command, result, argument, value)


@PROPERTY
@given(frame=frames8)
def test_any_command_and_response_frame_decodes_like_dbc(frame):
    command = ft_board.decode_command(frame)
    assert command._asdict() == {k.lower(): v for k, v in _dbc_decode("FT_COMMAND", frame).items()}
    response = ft_board.decode_response(frame)
    assert response._asdict() == {k.lower(): v for k, v in _dbc_decode("FT_RESPONSE", frame).items()}


@pytest.mark.parametrize("name", ["FT_COMMAND", "FT_RESPONSE", "TACTILE_COMMAND", "TACTILE_RESPONSE"])
def test_dbc_value_tables_name_the_codec_enums(name):
    message = DBC.get_message_by_name(name)
    commands = {int(v): str(n) for v, n in message.get_signal_by_name("Command").choices.items()}
    assert commands == {int(c): c.name for c in ft_board.FtCommand}
    if name.endswith("RESPONSE"):
        results = {int(v): str(n) for v, n in message.get_signal_by_name("Result").choices.items()}
        assert results == {int(r): r.name for r in ft_board.FtResult}
        assert message.get_signal_by_name("Result").maximum == max(ft_board.FtResult)


def test_every_result_has_a_text():
    assert set(ft_board.RESULT_TEXT) == set(ft_board.FtResult)


def test_tactile_commands_are_the_documented_subset():
    c = ft_board.FtCommand
    assert tactile.TACTILE_COMMANDS == {c.START_STREAM, c.STOP_STREAM, c.READ_SERIAL, c.READ_STATUS, c.READ_SCALE}
    assert c.READ_SCALE == 0x08  # docs/protocol.md: the array's pressure LSB in whole Pa


def test_dbc_says_the_taxel_scale_is_only_the_default():
    # The 500 Pa scale cantools applies is right only for arrays that do not say otherwise.
    message = DBC.get_message_by_name("TACTILE_SEGMENT")
    assert "READ_SCALE" in message.comment
    for slot in range(TAXELS_PER_SEGMENT):
        comment = message.get_signal_by_name(f"Taxel{slot}").comment
        assert "READ_SCALE" in comment and "default" in comment


# ---- tactile segments ---------------------------------------------------------------------

def _segment_fields(counter: int, index: int, codes: bytes) -> dict:
    fields = {"ImageCounter": counter, "SegmentIndex": index}
    fields.update({f"Taxel{i}": code * PRESSURE_LSB_PA for i, code in enumerate(codes)})
    return fields


def test_dbc_taxel_scale_is_the_pressure_lsb():
    message = DBC.get_message_by_name("TACTILE_SEGMENT")
    taxels = [s for s in message.signals if s.name.startswith("Taxel")]
    assert len(taxels) == TAXELS_PER_SEGMENT
    assert {(s.length, s.scale, s.offset, s.unit) for s in taxels} == {(8, PRESSURE_LSB_PA, 0, "Pa")}
    assert message.get_signal_by_name("SegmentIndex").maximum == SEGMENTS_PER_IMAGE - 1


@PROPERTY
@given(counter=u8, index=st.integers(0, SEGMENTS_PER_IMAGE - 1),
       codes=st.binary(min_size=TAXELS_PER_SEGMENT, max_size=TAXELS_PER_SEGMENT))
def test_segment_equals_dbc_both_ways(counter, index, codes):
    ours = tactile.encode_segment(counter, index, codes)
    fields = _segment_fields(counter, index, codes)
    assert _dbc_decode("TACTILE_SEGMENT", ours) == fields
    assert _dbc_decode("TACTILE_SEGMENT", ours, scaling=False)["Taxel0"] == codes[0]
    theirs = _dbc_encode("TACTILE_SEGMENT", fields)
    assert theirs == ours
    assert tactile.decode_segment(theirs) == tactile.Segment(counter, index, codes)


@LIGHT
@given(counter=st.integers(0, 10**6), codes=st.binary(max_size=TAXELS_PER_SEGMENT - 1))
def test_short_segment_is_zero_padded_and_counter_wraps(counter, codes):
    segment = tactile.decode_segment(tactile.encode_segment(counter, 14, codes))
    assert segment.image_counter == counter % 256
    assert segment.taxels == codes + bytes(TAXELS_PER_SEGMENT - len(codes))


@PROPERTY
@given(counter=u8, image=st.binary(min_size=TAXEL_COUNT, max_size=TAXEL_COUNT))
def test_split_image_reassembles_through_the_dbc(counter, image):
    payloads = tactile.split_image(counter, image)
    assert len(payloads) == SEGMENTS_PER_IMAGE
    pressures = {}
    for payload in payloads:
        fields = _dbc_decode("TACTILE_SEGMENT", payload)
        assert fields["ImageCounter"] == counter
        for slot in range(TAXELS_PER_SEGMENT):
            pressures[fields["SegmentIndex"] * TAXELS_PER_SEGMENT + slot] = fields[f"Taxel{slot}"]
    assert [pressures[i] for i in range(TAXEL_COUNT)] == [code * PRESSURE_LSB_PA for code in image]
    # docs: segment 14 carries taxels 84-85 and four zero bytes
    assert [pressures[i] for i in range(TAXEL_COUNT, SEGMENTS_PER_IMAGE * TAXELS_PER_SEGMENT)] == [0] * 4


@pytest.mark.parametrize("length", [0, TAXEL_COUNT - 1, TAXEL_COUNT + 1])
def test_split_image_rejects_wrong_taxel_count(length):
    with pytest.raises(ValueError, match="86"):
        tactile.split_image(0, bytes(length))


@PROPERTY
@given(frame=frames8)
def test_any_segment_frame_decodes_like_dbc_or_is_rejected_for_index_above_14(frame):
    if frame[1] >= SEGMENTS_PER_IMAGE:
        with pytest.raises(ProtocolError, match="index"):
            tactile.decode_segment(frame)
        return
    segment = tactile.decode_segment(frame)
    assert _segment_fields(*segment) == _dbc_decode("TACTILE_SEGMENT", frame)


# ---- wrong DLC ---------------------------------------------------------------------------

@LIGHT
@given(decode=st.sampled_from([ft_board.decode_sample_half, ft_board.decode_command,
                               ft_board.decode_response, tactile.decode_segment]),
       frame=wrong_dlc)
def test_wrong_dlc_is_a_protocol_error_naming_the_length(decode, frame):
    with pytest.raises(ProtocolError, match=f"DLC 8, got {len(frame)}"):
        decode(frame)
