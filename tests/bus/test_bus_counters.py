"""BusCounters: per-node counts, errors by kind, bus load over a sliding window."""

from __future__ import annotations

import json

import can
import pytest

from handbus.bus.bus_errors import BusErrorKind, decode_error_frame
from handbus.bus.counters import EXTENDED_KEY, BitWindow, BusCounters


def test_bit_window_sums_the_last_window():
    w = BitWindow(window=1.0, resolution=0.01)
    w.add(100.000, 100)
    w.add(100.004, 100)  # same bucket
    w.add(100.500, 50)
    assert w.bits(now=100.6) == 250
    assert w.bits(now=100.995) == 250
    # the first bucket [100.00, 100.01) leaves the window once now reaches 101.00
    assert w.bits(now=101.0) == 50
    assert w.bits(now=101.6) == 0


def test_bit_window_forgets_old_buckets_on_roll():
    w = BitWindow(window=0.1, resolution=0.01)
    for i in range(1000):
        w.add(10.005 + i * 0.01, 1)  # bucket centres: no float edge cases
    assert len(w._old) <= 10
    assert w.bits(now=10.005 + 999 * 0.01) == 10


def test_bit_window_rejects_bad_shapes():
    with pytest.raises(ValueError):
        BitWindow(window=0.01, resolution=0.1)


def test_bus_load_is_a_fraction_of_the_bitrate():
    c = BusCounters(bitrate=500_000)
    for i in range(1000):  # 1000 frames of 125 bits in 0.5 s
        c.window.add(50.0 + i * 0.0005, 125)
    assert c.bus_load(now=50.5) == pytest.approx(125_000 / 500_000)
    assert c.bus_load(now=52.0) == 0.0


def test_nodes_errors_unhandled_and_snapshot():
    c = BusCounters(bitrate=1_000_000)
    ft = c.node("ft0")
    assert c.node("ft0") is ft
    ft.frames_in += 3
    c.count_unhandled(0x123)
    c.count_unhandled(0x123)
    c.count_unhandled(0x100 | EXTENDED_KEY)
    c.count_error(decode_error_frame(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8))))
    snap = c.snapshot(now=0.0)
    json.dumps(snap)  # plain data only
    assert snap["nodes"]["ft0"]["frames_in"] == 3
    assert snap["unhandled"] == 3
    assert snap["unhandled_ids"] == {"0x123": 2, "0x00000100x": 1}
    assert snap["errors"] == {"bus_off": 1}
    assert c.errors[BusErrorKind.BUS_OFF] == 1
    assert set(snap["drops"]) == {"own_echoes", "tx_queue_full", "tx_dropped", "callback_errors", "malformed"}


def test_unhandled_ids_are_bounded():
    c = BusCounters(bitrate=1_000_000)
    for i in range(c.MAX_UNHANDLED_IDS + 10):
        c.count_unhandled(i)
    assert len(c.unhandled_ids) == c.MAX_UNHANDLED_IDS + 1
    assert c.unhandled_ids[-1] == 10
    assert c.snapshot(now=0.0)["unhandled_ids"]["other"] == 10


def test_bitrate_must_be_positive():
    with pytest.raises(ValueError):
        BusCounters(bitrate=0)
