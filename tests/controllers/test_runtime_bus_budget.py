"""Bus budget: frames per period against the bit rate, checked on the reference rig."""

from __future__ import annotations

import math
import random

import pytest

from handbus.controllers.runtime import (BusBudget, BusBudgetError, FrameBits, drive_traffic, ft_board_traffic,
                                 minimum_frame_bits, sync_traffic, tactile_traffic, worst_case_frame_bits)
from handbus.bus.frame_bits import frame_bits

#: Measured by the host (hand-demo, exact stuffing) on the reference rig, rigs/reference.toml.
MEASURED_BITS = {0.001: 1258, 0.002: 1394}
BITRATE = 1_000_000


def reference_rig(bits: FrameBits = FrameBits()):
    """rigs/reference.toml: gripper (commanded) and table drives, two F/T boards in sync
    mode, two tactile arrays; every node beats its heart every 50 ms."""
    return [sync_traffic(bits), drive_traffic("gripper", commanded=True, bits=bits),
            drive_traffic("table", commanded=False, bits=bits),
            ft_board_traffic("ft_left", bits=bits), ft_board_traffic("ft_right", bits=bits),
            tactile_traffic("tactile_left", bits=bits), tactile_traffic("tactile_right", bits=bits)]


def expected_bits(period_s: float, wc=worst_case_frame_bits) -> dict[str, float]:
    """The reference rig's frames per period, counted by hand from docs/protocol.md."""
    return {"sync": wc(1),
            "drive": 2 * (wc(7) + wc(8)) + wc(7),                  # TPDO1+TPDO2 each, gripper RPDO1
            "ft_board": 2 * 2 * wc(8),                              # A + B per SYNC
            "tactile_array": 2 * 15 * wc(8) * 38.8 * period_s,      # 15 segments per 1/38.8 s
            "heartbeat": 6 * wc(1) * period_s / 0.05}


def test_worst_case_formula_bounds_the_exact_stuffed_length():
    assert [worst_case_frame_bits(n) for n in (0, 1, 8)] == [55, 65, 135]
    assert [minimum_frame_bits(n) for n in (0, 8)] == [47, 111]
    rng = random.Random(7)
    patterns = [bytes([0x00] * 8), bytes([0xFF] * 8), bytes([0x0F, 0x83, 0xE0, 0xF8, 0x3E, 0x0F, 0x83, 0xE0])]
    for n in range(9):
        for data in [p[:n] for p in patterns] + [rng.randbytes(n) for _ in range(200)]:
            bits = frame_bits(rng.randrange(0x800), data)
            assert minimum_frame_bits(n) <= bits <= worst_case_frame_bits(n), (n, data.hex())
    for bad in (-1, 9, 2.0, True):
        with pytest.raises(ValueError, match="0..8"):
            worst_case_frame_bits(bad)


def test_reference_rig_at_1khz_is_refused_with_the_numbers():
    budget = BusBudget(reference_rig(), BITRATE, max_utilisation=0.9)
    with pytest.raises(BusBudgetError) as err:
        budget.check(0.001)
    message = str(err.value)
    rows = expected_bits(0.001)
    total = sum(rows.values())
    assert message.startswith("loop rate 1000 Hz does not fit the bus")
    for group, bits in rows.items():
        assert f"{group} {bits:.1f}" in message, group
    assert "drive 645.0 (2 nodes)" in message and "heartbeat 7.8 (6 nodes)" in message
    assert f"{total:.1f} bits per 1 ms period" in message
    assert "against 1000 bits per period at 1000000 bit/s" in message
    assert f"{100 * total / 1000:.1f} % of the bus (90 % allowed)" in message
    best = (0.9 * BITRATE - (rows["tactile_array"] + rows["heartbeat"]) / 0.001) / (
        rows["sync"] + rows["drive"] + rows["ft_board"])
    assert f"highest loop rate that fits is {best:.0f} Hz" in message


def test_reference_rig_at_500hz_fits():
    report = BusBudget(reference_rig(), BITRATE).check(0.002)
    assert report.fits
    assert report.total_bits == pytest.approx(sum(expected_bits(0.002).values()))
    assert report.capacity_bits == 2000
    assert 0.7 < report.utilisation < 0.9


@pytest.mark.parametrize("period_s", sorted(MEASURED_BITS))
def test_the_host_measurement_lies_between_the_unstuffed_and_worst_case_budgets(period_s):
    measured = MEASURED_BITS[period_s]
    low = BusBudget(reference_rig(FrameBits.unstuffed()), BITRATE).report(period_s)
    high = BusBudget(reference_rig(), BITRATE).report(period_s)
    assert low.total_bits == pytest.approx(sum(expected_bits(period_s, minimum_frame_bits).values()))
    assert low.total_bits < measured < high.total_bits
    # and all three agree on the verdict: 1 ms does not fit, 2 ms does
    verdict = measured / (BITRATE * period_s) <= 0.9
    assert low.fits == high.fits == verdict == (period_s == 0.002)


def test_highest_rate_is_the_edge_of_fitting():
    budget = BusBudget(reference_rig(), BITRATE)
    best = budget.max_rate_hz()
    assert 500 < best < 1000
    assert budget.check(1 / best).fits
    with pytest.raises(BusBudgetError):
        budget.check(1 / (best * 1.001))
    # a threshold is a parameter: at 70 % the same rig tops out lower
    assert BusBudget(reference_rig(), BITRATE, max_utilisation=0.7).max_rate_hz() < best


def test_traffic_that_does_not_depend_on_the_loop_can_fill_the_bus_alone():
    budget = BusBudget([sync_traffic(), ft_board_traffic("ft", sync=False, rate_hz=2000)], 125_000)
    assert budget.max_rate_hz() == 0.0
    with pytest.raises(BusBudgetError, match="even with no loop traffic"):
        budget.check(0.01)
    assert BusBudget([tactile_traffic("t")], BITRATE).max_rate_hz() == math.inf


def test_bad_budget_parameters_name_themselves():
    with pytest.raises(ValueError, match="bitrate"):
        BusBudget(reference_rig(), -1)
    with pytest.raises(ValueError, match="max_utilisation"):
        BusBudget(reference_rig(), BITRATE, max_utilisation=1.5)
    with pytest.raises(ValueError, match="period_s"):
        BusBudget(reference_rig(), BITRATE).check(math.nan)
    with pytest.raises(ValueError, match="FrameBits.tpdo2"):
        FrameBits(tpdo2=0)
    with pytest.raises(ValueError, match="ft: rate_hz"):
        ft_board_traffic("ft", sync=False, rate_hz=-5)
    with pytest.raises(ValueError, match="t: heartbeat_s"):
        tactile_traffic("t", heartbeat_s=math.inf)
