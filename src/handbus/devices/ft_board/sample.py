"""What the F/T driver hands out: one wrench sample, and the board's status word."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True, slots=True, eq=False)
class FtSample:
    """One A+B sample converted to SI.

    ``wrench`` is read-only (listeners share one array): Fx Fy Fz [N], Mx My Mz [N*m], tare
    subtracted. ``valid`` is False when any gauge saturated or the board flagged a fault;
    such a sample's wrench is not the real load (a clipped gauge reads too little).
    """

    wrench: np.ndarray
    counts: tuple[int, int, int, int, int, int]
    saturated: tuple[bool, bool, bool, bool, bool, bool]
    fault: bool
    sync_mode: bool
    valid: bool
    sequence: int
    timestamp: float  # receive time of the A frame, python-can Message.timestamp (s)

    @property
    def force(self) -> np.ndarray:
        """Fx, Fy, Fz in N (a view of ``wrench``)."""
        return self.wrench[:3]

    @property
    def torque(self) -> np.ndarray:
        """Mx, My, Mz in N*m (a view of ``wrench``)."""
        return self.wrench[3:]


class FtStatus(NamedTuple):
    """READ_STATUS answer: bit 0 streaming, bit 1 sync mode."""

    streaming: bool
    sync_mode: bool

    @classmethod
    def from_value(cls, value: int) -> "FtStatus":
        return cls(bool(value & 0x01), bool(value & 0x02))
