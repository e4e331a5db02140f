"""Wire units <-> SI: round trips (hypothesis) and the factor objects' meaning."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from handbus.devices.cia402.units import linear_scale, per_mille_scale, rotary_scale
from handbus.errors import ConfigError

I32 = st.integers(-(2**31), 2**31 - 1)
factors = st.integers(1, 100_000)


@given(raw=I32, inc=factors, revs=st.integers(1, 16))
def test_rotary_increments_round_trip(raw, inc, revs):
    s = rotary_scale(inc, revs)
    assert s.to_raw(s.to_si(raw)) == raw


@given(rad=st.floats(-1e4, 1e4, allow_nan=False), inc=factors)
def test_rotary_si_round_trip_within_half_an_increment(rad, inc):
    s = rotary_scale(inc)
    assert abs(s.to_si(s.to_raw(rad)) - rad) <= s.factor / 2 * (1 + 1e-9)


def test_rotary_one_revolution_is_two_pi():
    s = rotary_scale(16000)
    assert s.to_si(16000) == pytest.approx(2 * math.pi)
    assert s.to_raw(math.pi) == 8000          # rad/s -> increments/s uses the same factor


@given(raw=I32, inc=factors, gm=st.integers(1, 100), gs=st.integers(1, 100),
       feed=st.integers(1, 100_000), fs=st.integers(1, 10))
def test_linear_increments_round_trip(raw, inc, gm, gs, feed, fs):
    s = linear_scale(inc, 1, gm, gs, feed, fs)
    assert s.to_raw(s.to_si(raw)) == raw


@given(m=st.floats(-1.0, 1.0, allow_nan=False), inc=factors, feed=st.integers(1, 100_000))
def test_linear_si_round_trip_within_half_an_increment(m, inc, feed):
    s = linear_scale(inc, 1, 1, 1, feed, 1)
    assert abs(s.to_si(s.to_raw(m)) - m) <= s.factor / 2 * (1 + 1e-9)


def test_linear_chain_of_factors():
    # 4000 inc per motor rev, 2 motor revs per shaft rev, 10 mm feed per shaft rev
    s = linear_scale(4000, 1, 2, 1, 10_000, 1)
    assert s.to_si(8000) == pytest.approx(0.010)
    assert s.to_raw(-0.15) == -120_000


@given(pm=st.integers(-32768, 32767), rated=st.integers(1, 100_000))
def test_per_mille_round_trip(pm, rated):
    s = per_mille_scale(rated, "current")
    assert s.to_raw(s.to_si(pm)) == pm


def test_per_mille_meaning():
    s = per_mille_scale(2000, "current")      # 2 A rated
    assert s.to_si(500) == pytest.approx(1.0)
    assert s.to_raw(-0.25) == -125


@given(limit=st.floats(0.0, 1e4, allow_nan=False), inc=factors)
def test_limit_raw_never_exceeds_the_limit(limit, inc):
    s = rotary_scale(inc)
    raw = s.limit_raw(limit)
    assert raw * s.factor <= limit * (1 + 1e-9)
    assert (raw + 1) * s.factor > limit


def test_limit_raw_keeps_decimal_limits_whole():
    from handbus.devices.cia402.units import per_mille_scale
    assert per_mille_scale(50, "torque").limit_raw(1.5 * 0.02) == 600


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf")])
def test_bad_factors_are_config_errors(bad):
    with pytest.raises(ConfigError, match="0x608F"):
        rotary_scale(bad)
