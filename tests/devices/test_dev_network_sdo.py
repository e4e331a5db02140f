"""SdoClient against a scripted SDO server on a virtual bus."""

from __future__ import annotations

import asyncio

import pytest
from test_dev_cia402_peer import bus_with_peer, until

from handbus.devices.network import (
    SdoAbort,
    SdoClient,
    SdoError,
    SdoProtocolError,
    SdoTimeout,
    SdoValueError,
)
from handbus.errors import HandbusError
from handbus.protocol import od_index as odi
from handbus.protocol.cob_id import Function
from handbus.protocol.eds import packaged_eds
from handbus.protocol.sdo import AbortCode, abort_text, encode_read_response, encode_write_response

NODE = 3


def client(pump, **kwargs) -> SdoClient:
    kwargs.setdefault("od", packaged_eds("servo_amp.eds", NODE))
    return SdoClient(pump, NODE, name="amp", **kwargs)


async def test_read_decodes_with_od_data_types():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.values[(odi.MODES_DISPLAY, 0)] = -3        # INTEGER8
        peer.values[(odi.RATED_CURRENT, 0)] = 2345      # UNSIGNED32
        peer.values[(odi.TARGET_TORQUE, 0)] = -1200     # INTEGER16
        sdo = client(pump)
        assert await sdo.read(odi.MODES_DISPLAY) == -3
        assert await sdo.read(odi.RATED_CURRENT) == 2345
        assert await sdo.read(odi.TARGET_TORQUE) == -1200
        assert await sdo.read(odi.IDENTITY, 4) == peer.values[(odi.IDENTITY, 4)]
        assert await sdo.read_raw(odi.TARGET_TORQUE) == (-1200).to_bytes(2, "little", signed=True)


async def test_read_without_od_is_unsigned_and_raw_bytes():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.values[(odi.TARGET_TORQUE, 0)] = -2
        sdo = client(pump, od=None)
        assert await sdo.read(odi.TARGET_TORQUE) == 0xFFFE
        assert await sdo.read_raw(odi.TARGET_TORQUE) == b"\xfe\xff"


async def test_write_round_trip_encodes_to_the_object_size():
    async with bus_with_peer(NODE) as (pump, peer):
        sdo = client(pump)
        await sdo.write(odi.TARGET_TORQUE, 0, -321)
        await sdo.write(odi.PRODUCER_HEARTBEAT, 0, 77)
        assert peer.values[(odi.TARGET_TORQUE, 0)] == -321
        assert peer.values[(odi.PRODUCER_HEARTBEAT, 0)] == 77
        assert await sdo.read(odi.TARGET_TORQUE) == -321
        writes = [m for m in peer.frames(Function.SDO_REQUEST) if m.data[0] >> 5 == 1]
        # expedited, size indicated: n = 4 - size in bits 2-3
        assert [(m.data[0] >> 2) & 3 for m in writes] == [2, 2]


@pytest.mark.parametrize("index, value", [
    (odi.QUICK_STOP_OPTION, 9),    # EDS limits 0..8
    (odi.QUICK_STOP_OPTION, -1),
    (odi.MAX_CURRENT, 70000),      # UNSIGNED16
    (odi.MAX_CURRENT, -5),
])
async def test_write_out_of_od_range_raises_before_sending(index, value):
    async with bus_with_peer(NODE) as (pump, peer):
        sdo = client(pump)
        before = pump.counters.frames_out
        with pytest.raises(SdoValueError) as err:
            await sdo.write(index, 0, value)
        assert pump.counters.frames_out == before
        name = sdo.od[(index, 0)].name
        assert name in str(err.value) and f"0x{index:04X}" in str(err.value)
        assert str(value) in str(err.value)
        assert isinstance(err.value, ValueError) and isinstance(err.value, HandbusError)


async def test_write_of_read_only_object_is_refused_before_sending():
    async with bus_with_peer(NODE) as (pump, peer):
        sdo = client(pump)
        before = pump.counters.frames_out
        with pytest.raises(SdoValueError, match="Statusword"):
            await sdo.write(odi.STATUSWORD, 0, 1)
        assert pump.counters.frames_out == before


@pytest.mark.parametrize("code", [AbortCode.NO_OBJECT, AbortCode.VALUE_TOO_HIGH,
                                  AbortCode.DEVICE_STATE])
async def test_server_abort_becomes_named_error(code):
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_abort[(odi.MAX_CURRENT, 0)] = code
        sdo = client(pump)
        with pytest.raises(SdoAbort) as err:
            await sdo.write(odi.MAX_CURRENT, 0, 500)
        assert err.value.code == code and isinstance(err.value.code, AbortCode)
        text = str(err.value)
        assert "Max current" in text and "0x6073" in text and abort_text(code) in text
        assert f"0x{int(code):08X}" in text
        assert (err.value.node, err.value.index, err.value.subindex) == (NODE, odi.MAX_CURRENT, 0)


async def test_abort_for_object_missing_from_server():
    async with bus_with_peer(NODE) as (pump, peer):
        sdo = client(pump)
        with pytest.raises(SdoAbort) as err:
            await sdo.read(0x6092, 1)   # the servo amp has no feed constant
        assert err.value.code == AbortCode.NO_OBJECT


async def test_timeout_sends_abort_to_server_and_raises():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_silent = True
        sdo = client(pump, timeout_s=0.05)
        with pytest.raises(SdoTimeout) as err:
            await sdo.read(odi.RATED_TORQUE)
        assert (err.value.node, err.value.index, err.value.subindex) == (NODE, odi.RATED_TORQUE, 0)
        assert "Motor rated torque" in str(err.value)
        await until(lambda: peer.sdo_aborts_received)
        assert peer.sdo_aborts_received == [(odi.RATED_TORQUE, 0, AbortCode.TIMEOUT)]


async def test_retries_repeat_the_request_after_a_timeout():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_silent = True
        sdo = client(pump, timeout_s=0.05, retries=2)
        with pytest.raises(SdoTimeout, match="3 attempts"):
            await sdo.read(odi.RATED_TORQUE)
        await until(lambda: len(peer.sdo_aborts_received) == 3)
        assert peer.sdo_requests == [("read", odi.RATED_TORQUE, 0)] * 3


async def test_concurrent_requests_are_serialised():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_delay_s = 0.005
        sdo = client(pump)
        keys = [(odi.RATED_CURRENT, 0), (odi.RATED_TORQUE, 0), (odi.IDENTITY, 4),
                (odi.MAX_CURRENT, 0), (odi.PRODUCER_HEARTBEAT, 0)]
        results = await asyncio.gather(*(sdo.read(i, s) for i, s in keys))
        assert results == [peer.values[k] for k in keys]
        assert peer.sdo_max_in_flight == 1
        assert [(i, s) for _, i, s in peer.sdo_requests] == keys


async def test_reply_for_another_object_is_a_protocol_error():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_reply_override = lambda msg: encode_read_response(odi.RATED_TORQUE, 0, b"\x01\x00\x00\x00")
        sdo = client(pump)
        with pytest.raises(SdoProtocolError, match="0x6076"):
            await sdo.read(odi.RATED_CURRENT)


async def test_wrong_command_specifier_is_a_protocol_error():
    async with bus_with_peer(NODE) as (pump, peer):
        # a download (write) confirmation in answer to an upload (read)
        peer.sdo_reply_override = lambda msg: encode_write_response(odi.RATED_CURRENT, 0)
        sdo = client(pump)
        with pytest.raises(SdoProtocolError, match="command specifier") as err:
            await sdo.read(odi.RATED_CURRENT)
        assert isinstance(err.value, SdoError) and isinstance(err.value, HandbusError)


async def test_malformed_reply_is_a_protocol_error_and_client_recovers():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_reply_override = lambda msg: b"\x43\x75\x60"   # DLC 3
        sdo = client(pump)
        with pytest.raises(SdoProtocolError, match="malformed"):
            await sdo.read(odi.RATED_CURRENT)
        peer.sdo_reply_override = None
        assert await sdo.read(odi.RATED_CURRENT) == peer.values[(odi.RATED_CURRENT, 0)]


async def test_reply_with_wrong_size_for_the_od_type_is_a_protocol_error():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_reply_override = lambda msg: encode_read_response(odi.RATED_CURRENT, 0, b"\x01\x02")
        sdo = client(pump)
        with pytest.raises(SdoProtocolError, match="2 bytes"):
            await sdo.read(odi.RATED_CURRENT)


async def test_late_reply_after_timeout_is_counted_not_taken():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.sdo_delay_s = 0.2
        sdo = client(pump, timeout_s=0.02)
        with pytest.raises(SdoTimeout):
            await sdo.read(odi.RATED_CURRENT)
        await until(lambda: sdo.unexpected_responses == 1)


async def test_an_answer_to_a_transfer_two_back_is_a_second_node_with_this_id():
    # A second emulator on the bus, slower than the first, answered 0x1000 again while the
    # client was two transfers on (seen on a loaded machine): a duplicate id, not a garbled reply.
    from handbus.devices.network.errors import DuplicateNodeId
    async with bus_with_peer(NODE) as (pump, peer):
        sdo = client(pump)
        await sdo.read(odi.RATED_CURRENT)
        await sdo.read(odi.RATED_TORQUE)
        peer.sdo_reply_override = lambda msg: encode_read_response(odi.RATED_CURRENT, 0, b"\x01\x00\x00\x00")
        with pytest.raises(DuplicateNodeId, match="two nodes with id 3"):
            await sdo.read(odi.MODES_DISPLAY)
