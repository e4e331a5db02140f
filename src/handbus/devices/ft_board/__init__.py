"""Driver of the NITTA-style 6-axis F/T amplifier board: commands, sample pairing, counts ->
wrench with the per-serial calibration file (docs/calibration.md), tare."""

from handbus.devices.ft_board.assembly import FtCounters
from handbus.devices.ft_board.board import FtBoard
from handbus.devices.ft_board.errors import (
    CalibrationMismatch, CommandNotSent, CommandRejected, CommandTimeout, FtBoardError, InvalidArgument,
    NodeCommandError, NotConfigured, StreamError,
)
from handbus.devices.ft_board.sample import FtSample, FtStatus

__all__ = [
    "FtBoard", "FtSample", "FtStatus", "FtCounters",
    "NodeCommandError", "CommandTimeout", "CommandRejected", "CommandNotSent", "InvalidArgument",
    "FtBoardError", "NotConfigured", "CalibrationMismatch", "StreamError",
]
