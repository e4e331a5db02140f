"""Counts -> wrench with the sensor's calibration and the board's actual gain registers.

The signal chain on the host (docs/calibration.md)::

    volts  = counts * lsb - excitation_offset      (ADC counts back to amplifier output)
    gauge  = volts / gain                          (gain = register / 100, read from the board)
    wrench = matrix @ gauge - tare                 (N, N*m)

Everything but the counts is constant between configurations, so it is folded once into
``wrench = K @ counts - b`` with ``K = matrix * (lsb / gain)`` (columns scaled) and
``b = matrix @ (offset / gain) + tare``: one 6x6 matvec and one in-place subtraction per
sample, allocating only the returned array.
"""

from __future__ import annotations

import numpy as np

from handbus.ft_calibration import Calibration
from handbus.protocol.ft_board import CHANNELS, GAIN_REGISTER_SCALE


class WrenchConverter:
    __slots__ = ("calibration", "gain_registers", "tare", "_k", "_b", "_counts")

    def __init__(self, calibration: Calibration, gain_registers: tuple[int, ...]):
        if len(gain_registers) != CHANNELS:
            raise ValueError(f"need {CHANNELS} gain registers, got {len(gain_registers)}")
        self.calibration = calibration
        self.gain_registers = tuple(int(g) for g in gain_registers)
        self.tare = np.zeros(6)
        self._counts = np.zeros(6)
        self._fold()

    @property
    def gains(self) -> np.ndarray:
        return np.asarray(self.gain_registers, dtype=float) / GAIN_REGISTER_SCALE

    def with_gain(self, channel: int, register: int) -> None:
        registers = list(self.gain_registers)
        registers[channel] = int(register)
        self.gain_registers = tuple(registers)
        self._fold()

    def set_tare(self, tare: np.ndarray) -> None:
        tare = np.asarray(tare, dtype=float)
        if tare.shape != (6,) or not np.all(np.isfinite(tare)):
            raise ValueError(f"tare must be 6 finite numbers (N, N*m), got {tare!r}")
        self.tare = tare.copy()
        self._fold()

    def _fold(self) -> None:
        cal = self.calibration
        gains = self.gains
        self._k = cal.matrix * (cal.lsb_volts / gains)[np.newaxis, :]
        self._b = cal.matrix @ (cal.excitation_offset_volts / gains) + self.tare

    def wrench(self, counts) -> np.ndarray:
        """Tared wrench of six counts, a fresh read-only (6,) array."""
        buffer = self._counts
        buffer[:] = counts
        out = self._k @ buffer
        out -= self._b
        out.flags.writeable = False
        return out

    def untared(self, wrench: np.ndarray) -> np.ndarray:
        return wrench + self.tare
