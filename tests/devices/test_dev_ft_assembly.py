"""Properties of the F/T sample pairing and of the folded counts -> wrench conversion.

The pairing is driven directly with decoded halves (no bus) so hypothesis can try many
arrival patterns: every sample sent ends in exactly one of samples / torn / gaps, and a
delivered sample is always the A and B of one acquisition.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.devices.ft_board.assembly import FtCounters, SampleAssembler
from handbus.devices.ft_board.conversion import WrenchConverter
from handbus.ft_calibration import load_calibration
from handbus.protocol.ft_board import SampleHalf

CALIBRATION_DIR = Path(__file__).resolve().parents[2] / "rigs" / "calibration"
CALIBRATIONS = [load_calibration(CALIBRATION_DIR / f"ft_{s}.toml") for s in (10001, 10002)]

WHOLE, A_ONLY, B_ONLY, STATUS_MISMATCH, DUP_A, DUP_B = "whole", "a", "b", "mismatch", "dup_a", "dup_b"
# Each step: (gap before it: samples lost entirely, what arrives of this sample).
steps = st.lists(
    st.tuples(st.integers(0, 20) | st.just(0),
              st.sampled_from([WHOLE, WHOLE, A_ONLY, B_ONLY, STATUS_MISMATCH, DUP_A, DUP_B])),
    min_size=1, max_size=120)


def counts_of(index: int) -> tuple[int, ...]:
    return tuple((index * 37 + gauge * 101) % 4096 for gauge in range(6))


def halves(index: int, status_b_differs: bool = False):
    counts, seq = counts_of(index), index & 0xFF
    status = index % 3  # some saturation bits, the same in A and B
    a = SampleHalf(counts[:3], seq, status)
    b = SampleHalf(counts[3:], seq, status ^ 0x40 if status_b_differs else status)
    return a, b


@settings(max_examples=300, deadline=None)
@given(steps, st.integers(0, 255))
def test_every_sample_ends_in_exactly_one_counter(plan, start):
    counters = FtCounters()
    assembler = SampleAssembler(counters)
    delivered, expected = [], []
    torn = duplicates = 0
    index = start
    gaps = 0
    for position, (gap, fate) in enumerate(plan):
        if position > 0:
            gaps += gap
        index += gap if position > 0 else 0
        a, b = halves(index, status_b_differs=fate == STATUS_MISMATCH)
        frames = {WHOLE: "AB", A_ONLY: "A", B_ONLY: "B", STATUS_MISMATCH: "AB", DUP_A: "AAB", DUP_B: "ABB"}[fate]
        for kind in frames:
            if kind == "A":
                assembler.on_a(a, float(index))
            else:
                whole = assembler.on_b(b)
                if whole is not None:
                    half_a, timestamp = whole
                    delivered.append((half_a.counts + b.counts, half_a.sequence, timestamp))
        if fate in (WHOLE, DUP_A, DUP_B):
            expected.append((counts_of(index), index & 0xFF, float(index)))
        if fate in (A_ONLY, B_ONLY, STATUS_MISMATCH):
            torn += 1
        if fate in (DUP_A, DUP_B):
            duplicates += 1
        index += 1
    if plan[-1][1] == A_ONLY:
        torn -= 1  # still waiting for its B: not torn yet
        assert assembler.pending
    assert delivered == expected
    assert counters.torn_samples == torn
    assert counters.sequence_gaps == gaps
    assert counters.duplicate_frames == duplicates


def test_reset_forgets_the_sequence_history():
    counters = FtCounters()
    assembler = SampleAssembler(counters)
    a, b = halves(40)
    assembler.on_a(a, 0.0)
    assembler.on_b(b)
    assembler.reset()  # stream restarted: its counter may restart anywhere
    a, b = halves(3)
    assembler.on_a(a, 1.0)
    assert assembler.on_b(b) is not None
    assert counters.sequence_gaps == 0 and counters.torn_samples == 0


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(CALIBRATIONS),
       st.lists(st.integers(1, 4094), min_size=6, max_size=6),
       st.lists(st.integers(1, 65535), min_size=6, max_size=6),
       st.lists(st.floats(-50, 50), min_size=6, max_size=6))
def test_folded_conversion_equals_the_calibration_chain(cal, counts, registers, tare):
    converter = WrenchConverter(cal, tuple(registers))
    gains = np.asarray(registers, dtype=float) / 100.0
    reference = cal.counts_to_wrench(np.asarray(counts), gains)
    scale = np.abs(cal.matrix).sum(axis=1) * cal.adc_full_scale_volts / gains.min()
    np.testing.assert_allclose(converter.wrench(counts), reference, rtol=1e-9, atol=1e-12 * scale.max())
    converter.set_tare(np.asarray(tare))
    np.testing.assert_allclose(converter.wrench(counts), reference - np.asarray(tare),
                               rtol=1e-9, atol=1e-9 * (1 + scale.max()))


def test_one_count_on_each_gauge_is_the_calibrations_resolution():
    cal = CALIBRATIONS[0]
    converter = WrenchConverter(cal, cal.gain_registers)
    base = np.array(converter.wrench([2048] * 6))
    for gauge in range(6):
        counts = [2048] * 6
        counts[gauge] += 1
        step = converter.wrench(counts) - base
        assert np.isclose(abs(step[gauge]), cal.count_resolution()[gauge], rtol=1e-9)
    assert np.isclose(cal.count_resolution()[0], 25.0 / 4096, rtol=1e-12)
