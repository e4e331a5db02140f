"""Geometry of the 86-taxel fingertip array: 10 x 9 grid at 3 mm pitch, corners removed,
row-major from the top-left, centred on the pad."""

from __future__ import annotations

import numpy as np
import pytest

from handbus.protocol import tactile_layout as layout


def test_taxel_count_and_segmentation():
    assert layout.TAXEL_COUNT == 86 == layout.ROWS * layout.COLUMNS - 4
    assert layout.TAXEL_XY.shape == (86, 2) and layout.TAXEL_ROW_COL.shape == (86, 2)
    assert layout.SEGMENTS_PER_IMAGE == 15
    per = layout.TAXELS_PER_SEGMENT
    assert (layout.SEGMENTS_PER_IMAGE - 1) * per < layout.TAXEL_COUNT <= layout.SEGMENTS_PER_IMAGE * per


def test_pitch_is_3_mm_and_positions_are_unique():
    xy = layout.TAXEL_XY
    assert layout.PITCH_M == pytest.approx(0.003)
    assert len({tuple(np.round(p / layout.PITCH_M, 9)) for p in xy}) == layout.TAXEL_COUNT
    distances = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    np.fill_diagonal(distances, np.inf)
    np.testing.assert_allclose(distances.min(axis=1), layout.PITCH_M, rtol=1e-12)
    # on a 3 mm lattice (offset by half a pitch on the even-sized axis)
    steps = xy / layout.PITCH_M + np.array([(layout.COLUMNS - 1) / 2, (layout.ROWS - 1) / 2])
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)


def test_array_is_centred_on_the_pad():
    xy = layout.TAXEL_XY
    np.testing.assert_allclose(xy.mean(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(xy.max(axis=0), -xy.min(axis=0))
    assert xy[:, 0].max() == pytest.approx((layout.COLUMNS - 1) / 2 * layout.PITCH_M)
    assert xy[:, 1].max() == pytest.approx((layout.ROWS - 1) / 2 * layout.PITCH_M)
    assert np.all(np.abs(xy[:, 0]) < layout.PAD_WIDTH_M / 2)
    assert np.all(np.abs(xy[:, 1]) < layout.PAD_HEIGHT_M / 2)
    assert (layout.PAD_WIDTH_M, layout.PAD_HEIGHT_M) == pytest.approx((0.030, 0.027))
    assert layout.TAXEL_AREA_M2 == pytest.approx(9e-6)


def test_row_major_from_top_left_without_corners():
    rc = [tuple(p) for p in layout.TAXEL_ROW_COL]
    assert rc == sorted(rc)
    last_row, last_col = layout.ROWS - 1, layout.COLUMNS - 1
    assert not {(0, 0), (0, last_col), (last_row, 0), (last_row, last_col)} & set(rc)
    assert rc[0] == (0, 1) and rc[-1] == (last_row, last_col - 1)
    # row 0 is the top (largest y), column 0 the left (smallest x)
    xy = layout.TAXEL_XY
    for (row, col), (x, y) in zip(rc, xy):
        assert x == pytest.approx((col - last_col / 2) * layout.PITCH_M)
        assert y == pytest.approx((last_row / 2 - row) * layout.PITCH_M)


def test_to_grid_places_each_taxel_and_fills_corners():
    values = np.arange(layout.TAXEL_COUNT, dtype=float) + 1.0
    grid = layout.to_grid(values, fill=-1.0)
    assert grid.shape == (layout.ROWS, layout.COLUMNS)
    rows, cols = layout.TAXEL_ROW_COL.T
    np.testing.assert_array_equal(grid[rows, cols], values)
    corners = grid[[0, 0, -1, -1], [0, -1, 0, -1]]
    np.testing.assert_array_equal(corners, -1.0)
    assert np.count_nonzero(grid == -1.0) == 4


def test_pressure_resolution_and_frame_rate():
    assert layout.PRESSURE_LSB_PA == 500.0  # docs: 0.5 kPa per LSB
    assert layout.FRAME_RATE_HZ == pytest.approx(38.8)
