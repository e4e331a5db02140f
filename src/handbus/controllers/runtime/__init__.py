"""The control-loop runtime: runs controllers over devices at a fixed rate.

- `controller`: what a controller declares (reads, writes) and its hooks.
- `ownership`: one owner per command channel; bumpless hand-over only by `switch`.
- `loop`: `ControlLoop`: read all inputs, update, write all commands, tick; faults, overruns.
- `ticker`: `PacedTicker` (free-running, precise) and `StepTicker` (lock-step SYNC).
- `pacing`: `measure_pacing`, the benchmark of the free-running pacing.
- `bus_budget`: refuses a loop rate whose frames do not fit the bus.

Imports nothing but `handbus.devices.interfaces`, `handbus.errors`, numpy and the standard library.
"""

from handbus.controllers.runtime.bus_budget import (BudgetReport, BusBudget, FrameBits, FrameStream, NodeTraffic,
                                            drive_traffic, ft_board_traffic, minimum_frame_bits,
                                            sync_traffic, tactile_traffic, worst_case_frame_bits)
from handbus.controllers.runtime.controller import Commands, Controller, Declaration, Inputs, declaration_of
from handbus.controllers.runtime.errors import (BusBudgetError, ControlLoopError, DeclarationError, OwnershipError,
                                        StabilityError)
from handbus.controllers.runtime.loop import ControlLoop
from handbus.controllers.runtime.loop_stats import LoopEvent, LoopStats
from handbus.controllers.runtime.ownership import CommandOwnership
from handbus.controllers.runtime.ticker import PacedTicker, PacingStats, StepTicker, Ticker

__all__ = [
    "BudgetReport", "BusBudget", "BusBudgetError", "Commands", "CommandOwnership", "ControlLoop",
    "ControlLoopError", "Controller", "Declaration", "DeclarationError", "FrameBits", "FrameStream",
    "Inputs", "LoopEvent", "LoopStats", "NodeTraffic", "OwnershipError", "PacedTicker", "PacingStats",
    "StabilityError", "StepTicker", "Ticker", "declaration_of", "drive_traffic", "ft_board_traffic",
    "measure_pacing", "minimum_frame_bits", "sync_traffic", "tactile_traffic", "worst_case_frame_bits",
]


def __getattr__(name: str):
    # Imported on use, so `python -m handbus.controllers.runtime.pacing` does not import itself twice.
    if name == "measure_pacing":
        from handbus.controllers.runtime.pacing import measure_pacing
        return measure_pacing
    raise AttributeError(f"module 'handbus.controllers.runtime' has no attribute {name!r}")
