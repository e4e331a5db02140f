"""Decoding SocketCAN error frames (linux/can/error.h) into BusError values."""

from __future__ import annotations

import can
import pytest

from handbus.bus.bus_errors import (
    BusError,
    BusErrorKind as K,
    ControllerStatus,
    ProtocolLocation,
    ProtocolViolation,
    TransceiverStatus,
    decode_error_frame,
)


def err(cls: int, data=bytes(8)) -> can.Message:
    return can.Message(arbitration_id=cls, is_error_frame=True, data=bytes(data), timestamp=12.5)


@pytest.mark.parametrize(
    "cls, kind",
    [
        (0x001, K.TX_TIMEOUT),
        (0x020, K.NO_ACK),
        (0x040, K.BUS_OFF),
        (0x080, K.BUS_ERROR),
        (0x100, K.RESTARTED),
    ],
)
def test_class_flags_without_details(cls, kind):
    e = decode_error_frame(err(cls))
    assert e.kinds == {kind}
    assert e.timestamp == 12.5
    assert e.controller is None and e.protocol is None and e.transceiver is None


def test_lost_arbitration_carries_the_bit_number():
    e = decode_error_frame(err(0x002, [17, 0, 0, 0, 0, 0, 0, 0]))
    assert e.kinds == {K.LOST_ARBITRATION}
    assert e.lost_arbitration_bit == 17
    assert decode_error_frame(err(0x002)).lost_arbitration_bit is None  # 0 = unspecified


@pytest.mark.parametrize(
    "status, kinds",
    [
        (0x04, {K.ERROR_WARNING}),  # RX_WARNING
        (0x08, {K.ERROR_WARNING}),  # TX_WARNING
        (0x10, {K.ERROR_PASSIVE}),  # RX_PASSIVE
        (0x20, {K.ERROR_PASSIVE}),  # TX_PASSIVE
        (0x01, {K.CONTROLLER_OVERFLOW}),  # RX_OVERFLOW
        (0x02, {K.CONTROLLER_OVERFLOW}),  # TX_OVERFLOW
        (0x40, {K.ERROR_ACTIVE}),  # recovered
        (0x00, {K.CONTROLLER}),  # unspecified
        (0x28, {K.ERROR_WARNING, K.ERROR_PASSIVE}),
    ],
)
def test_controller_status(status, kinds):
    e = decode_error_frame(err(0x004, [0, status, 0, 0, 0, 0, 0, 0]))
    assert e.kinds == kinds
    assert e.controller == ControllerStatus(status)


def test_controller_flags_are_named():
    e = decode_error_frame(err(0x004, [0, 0x08 | 0x20, 0, 0, 0, 0, 0, 0]))
    assert ControllerStatus.TX_WARNING in e.controller
    assert ControllerStatus.TX_PASSIVE in e.controller
    assert ControllerStatus.RX_PASSIVE not in e.controller


def test_protocol_violation_type_and_location():
    e = decode_error_frame(err(0x008 | 0x080, [0, 0, 0x04 | 0x80, 0x0A, 0, 0, 0, 0]))
    assert e.kinds == {K.PROTOCOL_VIOLATION, K.BUS_ERROR}
    assert e.protocol == ProtocolViolation.STUFF | ProtocolViolation.TX
    assert e.location is ProtocolLocation.DATA


def test_unknown_location_is_kept_as_int():
    e = decode_error_frame(err(0x008, [0, 0, 0x01, 0x3E, 0, 0, 0, 0]))
    assert e.location == 0x3E and not isinstance(e.location, ProtocolLocation)


def test_transceiver():
    e = decode_error_frame(err(0x010, [0, 0, 0, 0, 0x07, 0, 0, 0]))
    assert e.kinds == {K.TRANSCEIVER}
    assert e.transceiver is TransceiverStatus.CANH_SHORT_TO_GND


def test_error_counters_with_cnt_flag():
    e = decode_error_frame(err(0x200 | 0x004, [0, 0x08, 0, 0, 0, 0, 100, 3]))
    assert (e.tx_error_count, e.rx_error_count) == (100, 3)
    # CAN_ERR_CNT alone: a counter report, not an unknown error
    e = decode_error_frame(err(0x200, [0, 0, 0, 0, 0, 0, 0, 0]))
    assert e.kinds == frozenset() and e.tx_error_count == 0


def test_error_counters_from_older_kernels_without_flag():
    e = decode_error_frame(err(0x004, [0, 0x20, 0, 0, 0, 0, 130, 0]))
    assert e.tx_error_count == 130
    assert decode_error_frame(err(0x004, [0, 0x20, 0, 0, 0, 0, 0, 0])).tx_error_count is None


def test_bus_off_with_passive_state():
    e = decode_error_frame(err(0x040 | 0x004, [0, 0x20, 0, 0, 0, 0, 255, 0]))
    assert {K.BUS_OFF, K.ERROR_PASSIVE} <= e.kinds
    assert "bus_off" in str(e)


def test_unknown_class_bits_and_short_frames_do_not_raise():
    e = decode_error_frame(err(0x400))
    assert e.kinds == {K.UNKNOWN}
    short = can.Message(arbitration_id=0x004 | 0x008, is_error_frame=True, data=b"\x00\x10", check=False)
    e = decode_error_frame(short)
    assert K.ERROR_PASSIVE in e.kinds and K.PROTOCOL_VIOLATION in e.kinds
    assert e.raw is short


def test_bus_error_is_a_value_not_an_exception():
    assert not issubclass(BusError, BaseException)
