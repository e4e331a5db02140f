"""Third paper (Adaptive Grasping by Multi Fingered Hand ...), eqs. 13 and 15: slip extractor from centre-of-pressure differences of the tactile image.

Per tactile image k (38.8 Hz), for one fingertip pad:
1. the pressure image is smoothed by the 3x3 Gaussian [[1,2,1],[2,4,2],[1,2,1]]/16 on the
   taxel grid; taxels the pad lacks (its removed corners) and the outside of the pad are
   left out of each weighted sum (normalised convolution), so the pad edge biases nothing;
2. the centre of pressure C_OP(k) is the pressure-weighted mean of the taxel positions;
3. a moving average over ``cop_average_frames`` images gives C_bar(k), and
   dC_bar(k, i) = C_bar(k) - C_bar(k - i), i in tactile frames;
4. eq. 13: e_x(k, N) = sum_{i=1..2^N} K_x(i) dC_bar_x(k, i), K_x(i) = C_s if
   |dC_bar_x(k, i)| < i h_Cx(N) else C_l (the text compares dC_bar with the threshold;
   slip either way is slip, so we compare its magnitude), the same for y;
5. eq. 15: e_Sx(k) = |sum_{N=1..3} e_x(k, N)|, and e_bar_Sx its moving average over
   ``slip_average_frames`` images (used by eq. 20).

Units: taxel positions are given in metres; e and the thresholds h_C are in
``length_unit`` metres. The paper names no unit for its centre of pressure; Table II's
values are in its sensor's own. The default (millimetres) is kept for callers that think
in SI; the tactile-adaptive-grasp experiment reads them in taxel pitches (3 mm), the
sensor's unit: on the emulated hand, millimetres put the held pads' quantisation noise
(one pressure code flipping moves the centre of pressure by ~3 um, e_S 0.15-0.4 mm) above
Table II's 0.075 suppression threshold, so the force never came down. The paper gives no
window lengths for its moving averages; 3 and 8 images (77 ms and 0.2 s) are assumed.

The layout is data, given to the constructor: ``taxel_row_col`` (n, 2) the grid row and
column of each taxel in the order of the pressure vector, ``taxel_xy`` (n, 2) their
centres in metres, ``grid_shape`` (rows, columns). The hand's pads (Table I, protocol.md)
are 10 columns x 9 rows at 3 mm pitch with the four corners removed, 86 taxels numbered
row-major from the top-left, x along the columns and y up the rows, origin at the pad
centre: `corner_cut_grid(9, 10, 0.003)` builds exactly that.
When the pad's total force is below ``min_contact_force`` there is no centre of pressure:
the outputs are zero and the history restarts with the next contact, so touching down is
never read as slip.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from . import _checks as checks

#: Table II: threshold h_C (per frame of interval, length_unit) for N = 1, 2, 3.
PAPER_COP_THRESHOLDS = (0.1, 0.01, 0.005)
PAPER_C_S = 1.0
PAPER_C_L = 2.0
_GAUSSIAN_3X3 = np.array([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]]) / 16.0


def corner_cut_grid(rows: int, columns: int, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """(row_col, xy) of a rows x columns grid at ``pitch`` (m) without its four corners,
    row-major from the top-left, x along the columns, y up the rows, origin at the centre."""
    pitch = checks.positive("pitch", pitch, "m")
    row_col, xy = [], []
    corners = {(0, 0), (0, columns - 1), (rows - 1, 0), (rows - 1, columns - 1)}
    for row in range(rows):
        for col in range(columns):
            if (row, col) in corners:
                continue
            row_col.append((row, col))
            xy.append(((col - (columns - 1) / 2.0) * pitch, ((rows - 1) / 2.0 - row) * pitch))
    return np.array(row_col, dtype=int), np.array(xy, dtype=float)


@dataclass(frozen=True)
class SlipReading:
    in_contact: bool
    normal_force: float          # N, sum of pressure x taxel area (the f_i of eqs. 16-22)
    cop: np.ndarray              # (2,) m, after the Gaussian; zeros without contact
    e_x: np.ndarray              # (3,) e_x(k, N) for N = 1, 2, 3 (eq. 13), length_unit
    e_y: np.ndarray
    e_sx: float                  # eq. 15
    e_sy: float
    e_bar_sx: float              # moving average of e_sx
    e_bar_sy: float


class SlipExtractor:
    """Eqs. 13, 15 for one pad: one pressure image (Pa, per taxel) per `update`."""

    def __init__(self, taxel_row_col, taxel_xy, grid_shape=(9, 10), *, taxel_area: float = 9e-6,
                 cop_average_frames: int = 3, slip_average_frames: int = 8,
                 thresholds=PAPER_COP_THRESHOLDS, c_s: float = PAPER_C_S, c_l: float = PAPER_C_L,
                 length_unit: float = 1e-3, min_contact_force: float = 0.01):
        self.grid_shape = tuple(int(v) for v in grid_shape)
        if len(self.grid_shape) != 2 or min(self.grid_shape) < 1:
            raise ValueError(f"grid_shape must be (rows, columns) >= 1, got {grid_shape!r}")
        row_col = np.asarray(taxel_row_col)
        if row_col.ndim != 2 or row_col.shape[1] != 2 or not np.issubdtype(row_col.dtype, np.integer):
            raise ValueError(f"taxel_row_col must be an (n, 2) array of integer grid indices, "
                             f"got shape {row_col.shape} dtype {row_col.dtype}")
        rows, cols = self.grid_shape
        if np.any(row_col < 0) or np.any(row_col[:, 0] >= rows) or np.any(row_col[:, 1] >= cols):
            raise ValueError(f"taxel_row_col must lie inside grid_shape {self.grid_shape}")
        if len({tuple(rc) for rc in row_col}) != len(row_col):
            raise ValueError("taxel_row_col names a grid cell twice")
        self.taxel_row_col = row_col.astype(int)
        self.taxels = len(row_col)
        self.taxel_xy = checks.array("taxel_xy", taxel_xy, (self.taxels, 2))
        self.taxel_area = checks.positive("taxel_area", taxel_area, "m^2")
        for name, value in (("cop_average_frames", cop_average_frames),
                            ("slip_average_frames", slip_average_frames)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a whole number of images >= 1, got {value!r}")
        self.cop_average_frames = cop_average_frames
        self.slip_average_frames = slip_average_frames
        self.thresholds = checks.array("thresholds", thresholds, (3,))
        if np.any(self.thresholds <= 0.0):
            raise ValueError(f"thresholds h_C must be > 0 for N = 1, 2, 3, got {self.thresholds.tolist()}")
        self.c_s = checks.non_negative("c_s", c_s)
        self.c_l = checks.non_negative("c_l", c_l)
        self.length_unit = checks.positive("length_unit", length_unit, "m")
        self.min_contact_force = checks.non_negative("min_contact_force", min_contact_force, "N")
        self._mask = np.zeros(self.grid_shape)
        self._mask[self.taxel_row_col[:, 0], self.taxel_row_col[:, 1]] = 1.0
        self._mask_weight = self._smooth_grid(self._mask)[self.taxel_row_col[:, 0], self.taxel_row_col[:, 1]]
        self.reset()

    # 2^3 = 8 past averaged COPs are needed for eq. 13 at N = 3.
    _LONGEST_INTERVAL = 8

    def reset(self, pressures=None) -> None:
        """Forget the history; with ``pressures`` (the measured image) it becomes the start,
        so a pad already in contact reads zero slip until the contact moves."""
        self._raw_cops: deque[np.ndarray] = deque(maxlen=self.cop_average_frames)
        self._averaged: deque[np.ndarray] = deque(maxlen=self._LONGEST_INTERVAL + 1)
        self._slips: deque[np.ndarray] = deque(maxlen=self.slip_average_frames)
        if pressures is not None:
            self.update(pressures)
            self._slips.clear()

    def _smooth_grid(self, grid: np.ndarray) -> np.ndarray:
        padded = np.pad(grid, 1)
        rows, cols = self.grid_shape
        out = np.zeros(self.grid_shape)
        for dr in range(3):
            for dc in range(3):
                out += _GAUSSIAN_3X3[dr, dc] * padded[dr:dr + rows, dc:dc + cols]
        return out

    def smoothed(self, pressures) -> np.ndarray:
        """The Gaussian-filtered image at each taxel (Pa), missing cells left out."""
        pressures = checks.array("pressures", pressures, (self.taxels,))
        grid = np.zeros(self.grid_shape)
        grid[self.taxel_row_col[:, 0], self.taxel_row_col[:, 1]] = pressures
        summed = self._smooth_grid(grid)[self.taxel_row_col[:, 0], self.taxel_row_col[:, 1]]
        return summed / self._mask_weight

    def _eq13(self, axis: int) -> np.ndarray:
        latest = self._averaged[-1][axis]
        history = list(self._averaged)
        out = np.zeros(3)
        for n in range(1, 4):
            for i in range(1, 2 ** n + 1):
                # Before i images of history exist, the oldest stands for the past (0 slip).
                past = history[-1 - i][axis] if i < len(history) else history[0][axis]
                delta = latest - past
                weight = self.c_s if abs(delta) < i * self.thresholds[n - 1] else self.c_l
                out[n - 1] += weight * delta
        return out

    def update(self, pressures) -> SlipReading:
        pressures = checks.array("pressures", pressures, (self.taxels,))
        normal_force = float(np.sum(pressures) * self.taxel_area)
        smooth = np.clip(self.smoothed(pressures), 0.0, None)
        if normal_force < self.min_contact_force or not np.sum(smooth) > 0.0:
            self._raw_cops.clear()
            self._averaged.clear()
            self._slips.clear()
            zero = np.zeros(3)
            return SlipReading(False, normal_force, np.zeros(2), zero, zero.copy(), 0.0, 0.0, 0.0, 0.0)
        cop = smooth @ self.taxel_xy / np.sum(smooth)
        self._raw_cops.append(cop / self.length_unit)
        self._averaged.append(np.mean(self._raw_cops, axis=0))
        e_x, e_y = self._eq13(0), self._eq13(1)
        slip = np.array([abs(np.sum(e_x)), abs(np.sum(e_y))])      # eq. 15
        self._slips.append(slip)
        average = np.mean(self._slips, axis=0)
        return SlipReading(True, normal_force, cop, e_x, e_y, float(slip[0]), float(slip[1]),
                           float(average[0]), float(average[1]))
