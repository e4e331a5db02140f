"""Properties of tactile image reassembly and of the pressure / force / CoP conversion.

Driven directly with decoded segments (no bus) so hypothesis can try many arrival orders,
losses and duplicates: every image sent ends in exactly one of images / torn / lost, and a
delivered image is always all 15 segments of one counter.
"""

from __future__ import annotations

import numpy as np

from handbus.protocol.tactile_layout import PRESSURE_LSB_PA
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.devices.tactile.assembly import ImageAssembler, TactileCounters
from handbus.devices.tactile.image import make_image
from handbus.protocol.tactile import decode_segment, split_image
from handbus.protocol.tactile_layout import PITCH_M, SEGMENTS_PER_IMAGE, TAXEL_AREA_M2, TAXEL_COUNT, TAXEL_XY

WHOLE, PARTIAL, LOST = "whole", "partial", "lost"


def codes_of(index: int) -> bytes:
    return bytes((index * 13 + taxel * 7) % 256 for taxel in range(TAXEL_COUNT))


@st.composite
def image_plans(draw):
    """A list of (fate, segment order incl. duplicates) for consecutive image counters."""
    plan = []
    for _ in range(draw(st.integers(1, 25))):
        fate = draw(st.sampled_from([WHOLE, WHOLE, PARTIAL, LOST]))
        if fate == LOST:
            plan.append((fate, [], 0))
            continue
        order = draw(st.permutations(range(SEGMENTS_PER_IMAGE)))
        if fate == PARTIAL:
            order = order[:draw(st.integers(1, SEGMENTS_PER_IMAGE - 1))]
        order = list(order)
        duplicates = draw(st.integers(0, 2))
        for _ in range(duplicates):
            original = draw(st.integers(0, len(order) - 1))
            position = draw(st.integers(original + 1, len(order)))
            order.insert(position, order[original])
        plan.append((fate, order, duplicates))
    return plan


@settings(max_examples=300, deadline=None)
@given(image_plans(), st.integers(0, 255))
def test_every_image_ends_in_exactly_one_counter(plan, first_counter):
    counters = TactileCounters()
    assembler = ImageAssembler(counters)
    delivered, expected = [], []
    torn = duplicates = 0
    pending_partial = False
    for offset, (fate, order, dups) in enumerate(plan):
        counter = (first_counter + offset) & 0xFF
        payloads = split_image(counter, codes_of(offset))
        for index in order:
            whole = assembler.on_segment(decode_segment(payloads[index]), float(offset))
            if whole is not None:
                delivered.append(whole)
        if fate == LOST:
            continue
        if fate == WHOLE:
            expected.append((codes_of(offset), counter, float(offset)))
        if pending_partial:
            torn += 1  # the previous partial image was torn when this one began
        pending_partial = fate == PARTIAL
        duplicates += dups
    # lost images are seen from the counter jump: only those between two that arrived
    present = [i for i, (fate, _, _) in enumerate(plan) if fate != LOST]
    lost = sum(1 for i in range(present[0], present[-1]) if plan[i][0] == LOST) if present else 0
    assert delivered == expected
    assert counters.images == len(expected)
    assert counters.torn_images == torn
    assert counters.lost_images == lost
    assert counters.duplicate_segments == duplicates
    assert assembler.pending == pending_partial


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 255), min_size=TAXEL_COUNT, max_size=TAXEL_COUNT),
       st.lists(st.floats(0, 100_000), min_size=TAXEL_COUNT, max_size=TAXEL_COUNT))
def test_force_and_centre_of_pressure_are_the_pressure_weighted_sums(codes, baseline):
    baseline = np.asarray(baseline)
    image = make_image(bytes(codes), 7, 1.5, baseline, cop_min_force_n=0.05)
    pressure = np.clip(np.asarray(codes) * PRESSURE_LSB_PA - baseline, 0, None)
    np.testing.assert_allclose(image.pressure, pressure, rtol=1e-12, atol=1e-9)
    assert np.isclose(image.total_force, pressure.sum() * PITCH_M ** 2, rtol=1e-12)
    if pressure.sum() * TAXEL_AREA_M2 < 0.05:
        assert image.centre_of_pressure is None
    else:
        expected = (pressure[:, None] * TAXEL_XY).sum(axis=0) / pressure.sum()
        np.testing.assert_allclose(image.centre_of_pressure, expected, rtol=1e-9, atol=1e-15)
        # the CoP of non-negative pressures lies within the pad
        assert abs(image.centre_of_pressure[0]) <= 4.5 * PITCH_M + 1e-12
        assert abs(image.centre_of_pressure[1]) <= 4.0 * PITCH_M + 1e-12
