"""What the tactile driver hands out: one whole image converted to pressure, force and CoP.

Codes are converted with the array's own LSB (READ_SCALE, docs/protocol.md), which the
driver passes in; ``PRESSURE_LSB_PA`` is only the default of arrays that do not say.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handbus.protocol.tactile_layout import PRESSURE_LSB_PA, TAXEL_AREA_M2, TAXEL_XY, to_grid

#: Below this total force the centre of pressure is noise: report None.
DEFAULT_COP_MIN_FORCE_N = 0.05


@dataclass(frozen=True, slots=True, eq=False)
class TactileImage:
    """``pressure``: (86,) Pa per taxel, baseline subtracted and clipped at 0, read-only.

    ``total_force``: N, the sum of pressure x taxel area. ``centre_of_pressure``: (x, y) in
    metres in the pad frame (handbus.protocol.tactile_layout), None when the total force is
    below the driver's threshold. ``codes``: the 86 raw wire bytes (the array's LSB per
    code, 0.5 kPa unless it says otherwise).
    """

    pressure: np.ndarray
    total_force: float
    centre_of_pressure: tuple[float, float] | None
    counter: int
    timestamp: float  # receive time of the image's first segment (s)
    codes: bytes

    def grid(self) -> np.ndarray:
        """Pressure in the 9 x 10 taxel grid (rows top to bottom), corners 0."""
        return to_grid(self.pressure)


def raw_pressure(codes: bytes, pressure_lsb_pa: float = PRESSURE_LSB_PA) -> np.ndarray:
    """Pressure in Pa of 86 wire codes at ``pressure_lsb_pa`` per code, before baseline subtraction."""
    return np.frombuffer(codes, dtype=np.uint8) * float(pressure_lsb_pa)


def make_image(codes: bytes, counter: int, timestamp: float, baseline: np.ndarray | None,
               cop_min_force_n: float, pressure_lsb_pa: float = PRESSURE_LSB_PA) -> TactileImage:
    pressure = raw_pressure(codes, pressure_lsb_pa)
    if baseline is not None:
        pressure -= baseline
        np.maximum(pressure, 0.0, out=pressure)
    pressure.flags.writeable = False
    total_pa = float(pressure.sum())
    force = total_pa * TAXEL_AREA_M2
    cop = None
    if force >= cop_min_force_n and total_pa > 0.0:
        x, y = (pressure @ TAXEL_XY) / total_pa
        cop = (float(x), float(y))
    return TactileImage(pressure, force, cop, counter, timestamp, codes)
