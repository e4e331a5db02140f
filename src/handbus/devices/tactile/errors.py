"""Errors of the tactile array driver. Command errors are shared with the F/T board, whose
command/response layout the array uses (docs/protocol.md)."""

from __future__ import annotations

from handbus.devices.ft_board.errors import CommandNotSent, CommandRejected, CommandTimeout, NodeCommandError
from handbus.errors import HandbusError

__all__ = ["TactileError", "StreamError", "NodeCommandError", "CommandTimeout", "CommandRejected", "CommandNotSent"]


class TactileError(HandbusError):
    """The tactile driver cannot do what was asked."""


class StreamError(TactileError):
    """An operation needs streaming images (baseline) and the stream is off or went quiet."""
