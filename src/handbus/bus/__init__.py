"""The bus layer: opening python-can channels and the asyncio frame pump.

- ``BusConfig`` / ``open_bus``: which channel (CLI > rig file > python-can config) and
  opening it with errors that say what to fix.
- ``FramePump``: one per bus; readiness-driven receive, O(1) dispatch by arbitration id,
  non-blocking send with a bounded backlog.
- ``BusCounters``: frames/bits per node, errors by kind, drops, bus load.
- ``BusError``: a decoded SocketCAN error frame (a value, not an exception).
- ``frame_bits``: exact on-wire frame lengths (``handbus.bus.frame_bits``; not re-exported
  so the name keeps meaning the module).
"""

from .bus_errors import BusError, BusErrorKind, decode_error_frame
from .config import BusConfig, open_bus
from .counters import BusCounters, NodeCounters
from .pump import FramePump

__all__ = [
    "BusConfig",
    "open_bus",
    "FramePump",
    "BusCounters",
    "NodeCounters",
    "BusError",
    "BusErrorKind",
    "decode_error_frame",
]
