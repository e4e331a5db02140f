"""The idle clock's choice of stride (daemon/idle_clock.py), with a recording ticker: what it
asks for from what the rig does, never how fast anything runs."""

from __future__ import annotations

import pytest

from handbus.daemon.idle_clock import IdleClock, idle_stride

T = 0.002


def test_the_stride_is_the_largest_divisor_of_every_streams_decimation_within_the_idle_rate():
    assert idle_stride(T, 50.0, [10, 25, 50, 500]) == 5        # the reference rig's defaults
    assert idle_stride(T, 50.0, [10, 50, 500]) == 10           # without the table's 20 Hz
    assert idle_stride(T, 100.0, [10, 50]) == 5
    assert idle_stride(T, 50.0, [3, 500]) == 1                 # nothing above 1 divides both
    assert idle_stride(T, 50.0, []) == 10                       # every stream off
    assert idle_stride(T, 0.0, [10]) == 1                       # --idle-rate 0: never idle
    assert idle_stride(T, 1000.0, [10]) == 1                    # faster than the control rate


class _Ticker:
    def __init__(self, can_stride: bool = True):
        self.can_stride = can_stride
        self.strides: list[int] = []

    def set_stride(self, stride: int) -> None:
        self.strides.append(stride)


def test_the_clock_asks_for_the_idle_stride_and_back_only_on_changes():
    ticker = _Ticker()
    clock = IdleClock(ticker, T, lambda: [10, 25, 50, 500], 50.0)
    for idle in (True, True, False, False, True):
        clock.update(idle)
    assert ticker.strides == [5, 1, 5] and clock.idle


def test_a_ticker_that_cannot_stride_and_an_idle_rate_of_zero_stay_at_the_control_rate():
    for ticker, rate in ((_Ticker(can_stride=False), 50.0), (_Ticker(), 0.0)):
        clock = IdleClock(ticker, T, lambda: [10], rate)
        clock.update(True)
        assert ticker.strides == [] and not clock.idle


def test_a_negative_idle_rate_is_refused():
    with pytest.raises(ValueError, match="idle rate"):
        IdleClock(_Ticker(), T, lambda: [10], -1.0)
