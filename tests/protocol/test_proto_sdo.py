"""Expedited SDO frames: our client and server codecs against each other, against canopen's
frame layout constants, and against canopen's own SDO server and client over a bus-less
loopback (our request answered by canopen's server, canopen's request answered by ours).
"""

from __future__ import annotations

import functools

import canopen
import pytest
from canopen.sdo import constants as co
from canopen.sdo.exceptions import SdoAbortedError
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.errors import ProtocolError
from handbus.protocol import definition_path, sdo
from handbus.protocol.eds import packaged_eds

PROPERTY = settings(max_examples=300, deadline=None)
NODE_ID = 7

index = st.integers(0, 0xFFFF)
subindex = st.integers(0, 0xFF)
any_value_bytes = st.binary(min_size=1, max_size=4)
u32 = st.integers(0, 0xFFFF_FFFF)
wrong_dlc = st.binary(max_size=16).filter(lambda b: len(b) != 8)


# ---- our two sides against each other ----------------------------------------------------

@PROPERTY
@given(index=index, subindex=subindex)
def test_read_request_round_trip(index, subindex):
    assert sdo.decode_request(sdo.encode_read(index, subindex)) == sdo.SdoFrame("read", index, subindex)


@PROPERTY
@given(index=index, subindex=subindex, value=any_value_bytes)
def test_write_request_round_trip(index, subindex, value):
    frame = sdo.decode_request(sdo.encode_write(index, subindex, value))
    assert frame == sdo.SdoFrame("write", index, subindex, value)


@PROPERTY
@given(index=index, subindex=subindex, value=any_value_bytes)
def test_read_response_round_trip(index, subindex, value):
    frame = sdo.decode_response(sdo.encode_read_response(index, subindex, value))
    assert frame == sdo.SdoFrame("read_ok", index, subindex, value)


@PROPERTY
@given(index=index, subindex=subindex)
def test_write_response_round_trip(index, subindex):
    assert sdo.decode_response(sdo.encode_write_response(index, subindex)) == sdo.SdoFrame(
        "write_ok", index, subindex)


@PROPERTY
@given(index=index, subindex=subindex, code=u32)
def test_abort_round_trip_both_directions(index, subindex, code):
    frame = sdo.encode_abort(index, subindex, code)
    expected = sdo.SdoFrame("abort", index, subindex, abort_code=code)
    assert sdo.decode_response(frame) == expected
    assert sdo.decode_request(frame) == expected  # a client may abort too


@pytest.mark.parametrize("encode", [sdo.encode_write, sdo.encode_read_response])
@pytest.mark.parametrize("length", [0, 5, 8])
def test_expedited_value_must_be_1_to_4_bytes(encode, length):
    with pytest.raises(ValueError, match=f"1..4 bytes, got {length}"):
        encode(0x6040, 0, bytes(length))


# ---- frame layout = canopen's constants ---------------------------------------------------

@PROPERTY
@given(index=index, subindex=subindex, value=any_value_bytes, code=u32)
def test_frame_layout_matches_canopen_constants(index, subindex, value, code):
    size_bits = (4 - len(value)) << 2
    expedited = co.EXPEDITED | co.SIZE_SPECIFIED
    cases = [
        (sdo.encode_read(index, subindex), co.REQUEST_UPLOAD),
        (sdo.encode_write(index, subindex, value), co.REQUEST_DOWNLOAD | expedited | size_bits),
        (sdo.encode_read_response(index, subindex, value), co.RESPONSE_UPLOAD | expedited | size_bits),
        (sdo.encode_write_response(index, subindex), co.RESPONSE_DOWNLOAD),
        (sdo.encode_abort(index, subindex, code), co.RESPONSE_ABORTED),
    ]
    for frame, command in cases:
        assert len(frame) == 8
        assert co.SDO_STRUCT.unpack_from(frame) == (command, index, subindex)
    assert cases[1][0][4:] == value.ljust(4, b"\x00")
    assert cases[2][0][4:] == value.ljust(4, b"\x00")
    assert int.from_bytes(cases[4][0][4:], "little") == code
    assert co.REQUEST_ABORTED == co.RESPONSE_ABORTED == sdo.CS_ABORT << 5


#: our abort code names -> canopen's names of the same CiA 301 code
ABORT_NAMES = {
    "TOGGLE_BIT": "ABORT_TOGGLE_NOT_ALTERNATED",
    "TIMEOUT": "ABORT_TIMED_OUT",
    "BAD_COMMAND_SPECIFIER": "ABORT_INVALID_COMMAND_SPECIFIER",
    "OUT_OF_MEMORY": "ABORT_OUT_OF_MEMORY",
    "UNSUPPORTED_ACCESS": "ABORT_UNSUPPORTED_ACCESS",
    "WRITE_ONLY": "ABORT_READ_WRITEONLY",
    "READ_ONLY": "ABORT_WRITE_READONLY",
    "NO_OBJECT": "ABORT_NOT_IN_OD",
    "NOT_MAPPABLE": "ABORT_PDO_CANNOT_MAP",
    "PDO_LENGTH": "ABORT_PDO_LENGTH_EXCEEDED",
    "PARAMETER_INCOMPATIBILITY": "ABORT_PARAMETER_INCOMPATIBLE",
    "GENERAL_INCOMPATIBILITY": "ABORT_INTERNAL_INCOMPATIBILITY",
    "HARDWARE_ERROR": "ABORT_HARDWARE_ERROR",
    "LENGTH_MISMATCH": "ABORT_LENGTH_NOT_MATCHED",
    "LENGTH_TOO_HIGH": "ABORT_LENGTH_TOO_HIGH",
    "LENGTH_TOO_LOW": "ABORT_LENGTH_TOO_LOW",
    "NO_SUBINDEX": "ABORT_NO_SUBINDEX",
    "INVALID_VALUE": "ABORT_INVALID_VALUE",
    "VALUE_TOO_HIGH": "ABORT_VALUE_TOO_HIGH",
    "VALUE_TOO_LOW": "ABORT_VALUE_TOO_LOW",
    "MAX_BELOW_MIN": "ABORT_MAXIMUM_LESS_THAN_MINIMUM",
    "GENERAL_ERROR": "ABORT_GENERAL_ERROR",
    "CANNOT_STORE": "ABORT_STORE_APPLICATION",
    "LOCAL_CONTROL": "ABORT_APPLICATION_LOCAL_CONTROL",
    "DEVICE_STATE": "ABORT_APPLICATION_DEVICE_STATE",
}


def test_abort_codes_equal_canopens():
    assert set(ABORT_NAMES) == {code.name for code in sdo.AbortCode}
    for ours, theirs in ABORT_NAMES.items():
        assert sdo.AbortCode[ours] == getattr(co, theirs), ours


def test_every_abort_code_has_a_text_and_unknown_codes_print_in_hex():
    assert set(sdo.ABORT_TEXT) == set(sdo.AbortCode)
    assert sdo.abort_text(sdo.AbortCode.NO_OBJECT) == "object does not exist in the object dictionary"
    assert sdo.abort_text(0x12345678) == "abort code 0x12345678"


# ---- malformed frames -------------------------------------------------------------------

@PROPERTY
@given(frame=wrong_dlc)
def test_wrong_dlc_is_a_protocol_error(frame):
    for decode in (sdo.decode_request, sdo.decode_response):
        with pytest.raises(ProtocolError, match=f"DLC 8, got {len(frame)}"):
            decode(frame)


@PROPERTY
@given(specifier=st.sampled_from([0, 3, 5, 6, 7]), low_bits=st.integers(0, 31), rest=st.binary(min_size=7, max_size=7))
def test_unknown_client_command_specifier_is_a_protocol_error(specifier, low_bits, rest):
    # 0 segment download, 3 segment upload, 5/6 block transfers, 7 reserved: not served
    with pytest.raises(ProtocolError, match=f"client command specifier {specifier}"):
        sdo.decode_request(bytes([specifier << 5 | low_bits]) + rest)


@PROPERTY
@given(specifier=st.sampled_from([0, 1, 5, 6, 7]), low_bits=st.integers(0, 31), rest=st.binary(min_size=7, max_size=7))
def test_unknown_server_command_specifier_is_a_protocol_error(specifier, low_bits, rest):
    with pytest.raises(ProtocolError, match=f"server command specifier {specifier}"):
        sdo.decode_response(bytes([specifier << 5 | low_bits]) + rest)


@PROPERTY
@given(size_indicated=st.booleans(), index=index, subindex=subindex, size=u32)
def test_segmented_initiate_is_a_protocol_error(size_indicated, index, subindex, size):
    # e = 0: the 4 data bytes carry the total size of a segmented transfer
    flags = co.SIZE_SPECIFIED if size_indicated else 0
    download = co.SDO_STRUCT.pack(co.REQUEST_DOWNLOAD | flags, index, subindex) + size.to_bytes(4, "little")
    upload = co.SDO_STRUCT.pack(co.RESPONSE_UPLOAD | flags, index, subindex) + size.to_bytes(4, "little")
    with pytest.raises(ProtocolError, match="segmented SDO download"):
        sdo.decode_request(download)
    with pytest.raises(ProtocolError, match="segmented SDO upload"):
        sdo.decode_response(upload)


@PROPERTY
@given(index=index, subindex=subindex, payload=st.binary(min_size=4, max_size=4))
def test_expedited_without_size_carries_four_bytes(index, subindex, payload):
    # CiA 301: e = 1, s = 0 means "4 bytes, size unspecified"; canopen's server reads it so too
    frame = co.SDO_STRUCT.pack(co.REQUEST_DOWNLOAD | co.EXPEDITED, index, subindex) + payload
    assert sdo.decode_request(frame).data == payload
    frame = co.SDO_STRUCT.pack(co.RESPONSE_UPLOAD | co.EXPEDITED, index, subindex) + payload
    assert sdo.decode_response(frame).data == payload


# ---- against canopen's server and client -------------------------------------------------

class LoopbackNetwork(canopen.Network):
    """A bus-less network: every frame a node sends goes to ``answer`` instead of a bus."""

    def __init__(self, answer):
        super().__init__()
        self.answer = answer

    def send_message(self, can_id, data, remote=False):
        self.answer(can_id, bytes(data))


@functools.lru_cache(maxsize=None)
def _od(eds: str):
    return canopen.import_od(str(definition_path(eds)), NODE_ID)


@functools.lru_cache(maxsize=None)
def _ours(eds: str):
    return packaged_eds(eds, NODE_ID)


def _canopen_server(eds: str):
    """canopen's SDO server on ``eds``; returns (node, ask) where ask(frame) -> response."""
    responses = []
    network = LoopbackNetwork(lambda can_id, data: responses.append((can_id, data)))
    node = canopen.LocalNode(NODE_ID, _od(eds))
    network.add_node(node)

    def ask(frame: bytes) -> bytes:
        responses.clear()
        node.sdo.on_request(0x600 + NODE_ID, frame, 0.0)
        [(can_id, response)] = responses
        assert can_id == 0x580 + NODE_ID
        return response

    return node, ask


def _entries(eds: str, want):
    return sorted(k for k, e in _ours(eds).entries.items() if want(e))


@PROPERTY
@given(data=st.data())
@pytest.mark.parametrize("eds", ["servo_amp.eds", "ball_screw_table.eds"])
def test_our_requests_served_by_canopen(eds, data):
    _, ask = _canopen_server(eds)
    key = data.draw(st.sampled_from(_entries(eds, lambda e: e.readable)), label="object")
    entry = _ours(eds)[key]
    read = sdo.decode_response(ask(sdo.encode_read(*key)))
    assert read == sdo.SdoFrame("read_ok", *key, entry.encode(entry.default))
    # canopen's LocalNode starts a periodic heartbeat task when 0x1017 is written: no bus here
    if entry.writable and key != (0x1017, 0):
        value = data.draw(st.integers(*entry.limits()), label="value")
        written = sdo.decode_response(ask(sdo.encode_write(*key, entry.encode(value))))
        assert written == sdo.SdoFrame("write_ok", *key)
        assert entry.decode(sdo.decode_response(ask(sdo.encode_read(*key))).data) == value
    elif not entry.writable:
        refused = sdo.decode_response(ask(sdo.encode_write(*key, entry.encode(entry.default))))
        assert refused == sdo.SdoFrame("abort", *key, abort_code=sdo.AbortCode.READ_ONLY)


def test_canopen_server_aborts_decode_with_our_codes():
    _, ask = _canopen_server("servo_amp.eds")
    missing = sdo.decode_response(ask(sdo.encode_read(0x6092, 1)))  # ball screw only
    assert missing == sdo.SdoFrame("abort", 0x6092, 1, abort_code=sdo.AbortCode.NO_OBJECT)
    wrong_length = sdo.decode_response(ask(sdo.encode_write(0x6040, 0, b"\x0f")))  # u16 as 1 byte
    assert wrong_length.abort_code == sdo.AbortCode.LENGTH_MISMATCH


class _OurServer:
    """An SDO server built from our codecs over our EDS reader, answering a canopen client."""

    def __init__(self, eds: str, client: canopen.RemoteNode):
        self.od = _ours(eds)
        self.values = self.od.defaults()
        self.client = client
        self.requests = []

    def __call__(self, can_id: int, data: bytes) -> None:
        assert can_id == 0x600 + NODE_ID
        request = sdo.decode_request(data)
        self.requests.append(request)
        key = (request.index, request.subindex)
        entry = self.od.get(*key)
        if request.kind == "abort":
            return
        if entry is None:
            response = sdo.encode_abort(*key, sdo.AbortCode.NO_OBJECT)
        elif request.kind == "read":
            response = sdo.encode_read_response(*key, entry.encode(self.values[key]))
        elif not entry.writable:
            response = sdo.encode_abort(*key, sdo.AbortCode.READ_ONLY)
        else:
            self.values[key] = entry.decode(request.data)
            response = sdo.encode_write_response(*key)
        self.client.sdo.on_response(0x580 + NODE_ID, response, 0.0)


def _canopen_client(eds: str) -> tuple[canopen.RemoteNode, _OurServer]:
    client = canopen.RemoteNode(NODE_ID, _od(eds))
    server = _OurServer(eds, client)
    LoopbackNetwork(server).add_node(client)
    return client, server


@PROPERTY
@given(data=st.data())
@pytest.mark.parametrize("eds", ["servo_amp.eds", "ball_screw_table.eds"])
def test_canopen_client_served_by_our_codecs(eds, data):
    client, server = _canopen_client(eds)
    key = data.draw(st.sampled_from(_entries(eds, lambda e: e.writable)), label="object")
    entry = server.od[key]
    value = data.draw(st.integers(*entry.limits()), label="value")
    obj = client.sdo[key[0]]
    variable = obj if isinstance(obj, canopen.sdo.SdoVariable) else obj[key[1]]
    variable.raw = value
    assert server.requests[-1] == sdo.SdoFrame("write", *key, entry.encode(value))
    assert server.values[key] == value
    assert variable.raw == value
    assert server.requests[-1] == sdo.SdoFrame("read", *key)


def test_canopen_client_sees_our_abort():
    client, _ = _canopen_client("servo_amp.eds")
    with pytest.raises(SdoAbortedError) as raised:
        client.sdo.upload(0x6092, 1)
    assert raised.value.code == sdo.AbortCode.NO_OBJECT
    with pytest.raises(SdoAbortedError) as raised:
        client.sdo.download(0x6041, 0, b"\x00\x00")
    assert raised.value.code == sdo.AbortCode.READ_ONLY
