"""Third paper, eqs. 13 and 15: slip from centre-of-pressure differences of the 86-taxel pad."""

import numpy as np
import pytest

from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor, corner_cut_grid
from handbus.protocol import tactile_layout  # the test may read the wire layout; the law may not

ROW_COL, XY = corner_cut_grid(9, 10, 0.003)
PITCH = 0.003
AREA = PITCH * PITCH


def extractor(**kwargs):
    return SlipExtractor(ROW_COL, XY, (9, 10), **kwargs)


def patch(col_offset, row_offset=0.0, row=3, col=3, peak=20e3):
    """A 3x3 pressure patch centred at (row, col) and moved by (col_offset, row_offset)
    taxels by bilinear interpolation between neighbouring cells: its centre of pressure
    moves exactly offset * 3 mm (+x along the columns, -y down the rows). Kept within
    rows 3..5 and columns 2..7 it stays clear of the pad edge for the Gaussian."""
    grid = np.zeros((9, 10))
    shape = np.array([[0.5, 1.0, 0.5], [1.0, 2.0, 1.0], [0.5, 1.0, 0.5]]) * peak / 2
    c0, r0 = int(np.floor(col_offset)), int(np.floor(row_offset))
    u, v = col_offset - c0, row_offset - r0
    for wc, dc in ((1 - u, c0), (u, c0 + 1)):
        for wr, dr in ((1 - v, r0), (v, r0 + 1)):
            r, c = row + dr, col + dc
            grid[r - 1:r + 2, c - 1:c + 2] += wc * wr * shape
    return grid[ROW_COL[:, 0], ROW_COL[:, 1]]


def test_layout_helper_is_the_wire_layout():
    assert np.array_equal(ROW_COL, tactile_layout.TAXEL_ROW_COL)
    assert np.allclose(XY, tactile_layout.TAXEL_XY)
    assert len(ROW_COL) == 86


def test_stationary_image_gives_zero_slip():
    ex = extractor()
    image = patch(0.3)
    for _ in range(20):
        reading = ex.update(image)
    assert reading.in_contact
    assert reading.e_x == pytest.approx(np.zeros(3)) and reading.e_y == pytest.approx(np.zeros(3))
    assert reading.e_sx == 0.0 and reading.e_sy == 0.0 and reading.e_bar_sx == 0.0


def test_centre_of_pressure_is_the_pressure_weighted_mean_in_metres():
    ex = extractor()
    reading = ex.update(patch(0.5, row=4, col=3))     # between columns 3 and 4 of row 4
    # column 3.5 -> x = (3.5 - 4.5) * 3 mm; row 4 -> y = 0
    assert reading.cop == pytest.approx([-0.003, 0.0], abs=1e-12)
    # total force: the patch sums to 8 * peak / 2 = 80 kPa over 9 mm^2 taxels
    assert reading.normal_force == pytest.approx(80e3 * AREA)


@pytest.mark.parametrize("direction", [+1, -1])
def test_contact_moving_at_constant_speed_by_hand(direction):
    # 0.05 mm per tactile frame along x. Once the averages have filled, dC(k, i) = 0.05 i mm.
    # N = 1 (i = 1, 2; h = 0.1 i): below -> C_s = 1:  e = 0.05 + 0.10        = 0.15
    # N = 2 (i = 1..4; h = 0.01 i): above -> C_l = 2: e = 2 * 0.05 * 10      = 1.0
    # N = 3 (i = 1..8; h = 0.005 i): above -> C_l:   e = 2 * 0.05 * 36       = 3.6
    # eq. 15: e_S = |0.15 + 1.0 + 3.6| = 4.75 whichever way it moves
    ex = extractor()
    step = direction * 0.05 / 3.0      # taxels per frame
    readings = [ex.update(patch(0.5 + step * k, col=4)) for k in range(20)]
    last = readings[-1]
    assert last.e_x == pytest.approx(direction * np.array([0.15, 1.0, 3.6]), rel=1e-9)
    assert last.e_sx == pytest.approx(4.75, rel=1e-9)
    assert last.e_bar_sx == pytest.approx(4.75, rel=1e-9)   # 8 frames of constant slip
    assert last.e_y == pytest.approx(np.zeros(3), abs=1e-9) and last.e_sy == pytest.approx(0.0, abs=1e-9)


def test_fast_slip_uses_the_large_weight_everywhere_and_y_has_its_sign():
    # 0.3 mm per frame down the rows (-y): every |dC| >= i h_C, so K = C_l = 2 throughout:
    # e_y(N) = -2 * 0.3 * (3, 10, 36) = (-1.8, -6.0, -21.6), e_Sy = 29.4
    ex = extractor()
    for k in range(20):
        reading = ex.update(patch(0.0, 0.3e-3 * k / PITCH, row=3, col=4))
    assert reading.e_y == pytest.approx([-1.8, -6.0, -21.6], rel=1e-9)
    assert reading.e_sy == pytest.approx(29.4, rel=1e-9)
    assert reading.e_sx == pytest.approx(0.0, abs=1e-9)


def test_history_fills_gradually_from_the_first_image():
    # The oldest image stands for the missing past: no slip from a standing start, and
    # until 8 images exist every longer interval sees the motion since the first.
    ex = extractor(cop_average_frames=1)
    first = ex.update(patch(1.0))
    second = ex.update(patch(1.0 + 0.1 / 3))       # 0.1 mm in one frame
    assert first.e_sx == 0.0
    # dC(k, i) = 0.1 for all i. N=1: i=1 0.1 >= 0.1 -> 2 * 0.1, i=2 0.1 < 0.2 -> 0.1: 0.3;
    # N=2: all four >= 0.01 i -> 2 * 0.1 * 4 = 0.8; N=3: 2 * 0.1 * 8 = 1.6
    assert second.e_x == pytest.approx([0.3, 0.8, 1.6])


def test_contact_lost_and_found_elsewhere_is_not_slip():
    ex = extractor()
    for _ in range(10):
        ex.update(patch(0.0))
    lost = ex.update(np.zeros(86))
    assert not lost.in_contact and lost.e_sx == 0.0
    found = ex.update(patch(2.0))
    assert found.in_contact and found.e_sx == 0.0


def test_reset_with_the_measured_image_reads_zero_until_it_moves():
    ex = extractor()
    ex.reset(patch(1.5))
    assert ex.update(patch(1.5)).e_sx == 0.0
    assert ex.update(patch(1.6)).e_sx > 0.0


def test_gaussian_leaves_a_uniform_pad_uniform_up_to_its_edges():
    ex = extractor()
    smooth = ex.smoothed(np.full(86, 7.0))
    assert smooth == pytest.approx(np.full(86, 7.0))
    # and spreads a single interior taxel as [1 2 1; 2 4 2; 1 2 1] / 16
    image = np.zeros((9, 10))
    image[4, 4] = 16.0
    out = ex.smoothed(image[ROW_COL[:, 0], ROW_COL[:, 1]])
    grid = np.zeros((9, 10))
    grid[ROW_COL[:, 0], ROW_COL[:, 1]] = out
    assert grid[3:6, 3:6] == pytest.approx(np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], float))


@pytest.mark.parametrize("kwargs, name", [
    (dict(thresholds=(0.1, -0.01, 0.005)), "thresholds"),
    (dict(cop_average_frames=0), "cop_average_frames"),
    (dict(slip_average_frames=2.5), "slip_average_frames"),
    (dict(c_l=float("nan")), "c_l"),
    (dict(length_unit=0.0), "length_unit"),
])
def test_bad_parameters_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        extractor(**kwargs)


def test_bad_layouts_and_images_are_named():
    with pytest.raises(ValueError, match="taxel_row_col"):
        SlipExtractor(ROW_COL + 5, XY, (9, 10))
    with pytest.raises(ValueError, match="taxel_xy"):
        SlipExtractor(ROW_COL, XY[:10], (9, 10))
    with pytest.raises(ValueError, match="pressures"):
        extractor().update(np.zeros(85))
