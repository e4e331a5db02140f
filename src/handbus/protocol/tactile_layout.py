"""Geometry of the 86-taxel fingertip array (third paper, Table I: 3 x 3 mm, 86 points).

A 10-column x 9-row grid at 3 mm pitch with the four corner taxels removed, numbered
row-major from the top-left. Coordinates are in the pad frame, metres, origin at the
pad centre: x along the columns, y along the rows. Shared by the firmware (which samples
pressure at these points) and the driver (which computes centre of pressure from them).
"""

from __future__ import annotations

import numpy as np

PITCH_M = 0.003
COLUMNS = 10
ROWS = 9
TAXEL_COUNT = 86
TAXEL_AREA_M2 = PITCH_M * PITCH_M
#: Default pressure code resolution on the wire: one LSB of a taxel byte. An array reports
#: its own LSB (READ_SCALE, docs/protocol.md); this is the reference rig's and the value
#: assumed for firmware that does not know READ_SCALE.
#: 0.5 kPa: a 4 N grasp spread over the whole pad is ~5 kPa, so a coarser step (2 kPa was
#: tried) biased the total force by 16 %; 8 bits then span 0..127.5 kPa (20 N on 2 cm^2).
PRESSURE_LSB_PA = 500.0
#: The top pressure code of a taxel byte.
CODE_MAX = 255
#: What READ_SCALE can carry: the LSB in whole Pa as a u16 (0 would make every code 0 Pa).
PRESSURE_LSB_RANGE_PA = (1, 0xFFFF)
FRAME_RATE_HZ = 38.8
TAXELS_PER_SEGMENT = 6
SEGMENTS_PER_IMAGE = -(-TAXEL_COUNT // TAXELS_PER_SEGMENT)  # 15

_CORNERS = {(0, 0), (0, COLUMNS - 1), (ROWS - 1, 0), (ROWS - 1, COLUMNS - 1)}


def _grid() -> tuple[np.ndarray, np.ndarray]:
    xy, rc = [], []
    for row in range(ROWS):
        for col in range(COLUMNS):
            if (row, col) in _CORNERS:
                continue
            xy.append(((col - (COLUMNS - 1) / 2) * PITCH_M, ((ROWS - 1) / 2 - row) * PITCH_M))
            rc.append((row, col))
    return np.asarray(xy, dtype=float), np.asarray(rc, dtype=int)


#: (86, 2) taxel centres in metres, pad frame.
TAXEL_XY, TAXEL_ROW_COL = _grid()
assert len(TAXEL_XY) == TAXEL_COUNT

PAD_WIDTH_M = COLUMNS * PITCH_M   # 30 mm
PAD_HEIGHT_M = ROWS * PITCH_M     # 27 mm


def to_grid(values: np.ndarray, fill: float = 0.0) -> np.ndarray:
    """Place 86 taxel values into the 9 x 10 grid (corners = ``fill``), for plots and filters."""
    grid = np.full((ROWS, COLUMNS), fill, dtype=float)
    grid[TAXEL_ROW_COL[:, 0], TAXEL_ROW_COL[:, 1]] = values
    return grid
