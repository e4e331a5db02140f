"""Errors of the custom-node drivers (F/T amp board; the tactile array shares the command ones).

All derive from :class:`handbus.errors.HandbusError`, and each message names the node and
the command or file at fault and says what to do about it.
"""

from __future__ import annotations

from handbus.errors import ConfigError, HandbusError


class NodeCommandError(HandbusError):
    """A command to a custom node (F/T board, tactile array) did not succeed."""

    def __init__(self, message: str, *, node: str, command: str):
        super().__init__(message)
        self.node = node
        self.command = command


class CommandTimeout(NodeCommandError):
    """The node did not answer a command within the response timeout."""


class CommandRejected(NodeCommandError):
    """The node answered a command with a result other than OK."""

    def __init__(self, message: str, *, node: str, command: str, result: int, result_text: str):
        super().__init__(message, node=node, command=command)
        self.result = result
        self.result_text = result_text


class CommandNotSent(NodeCommandError):
    """The command frame could not be queued on the bus (transmit queue full or bus down)."""


class InvalidArgument(HandbusError, ValueError):
    """A command argument is outside what the protocol allows; nothing was sent."""


class FtBoardError(HandbusError):
    """The F/T board driver cannot do what was asked (not configured, no stream...)."""


class NotConfigured(FtBoardError):
    """Samples cannot be converted before ``configure()`` read the serial and the gains."""


class CalibrationMismatch(FtBoardError, ConfigError):
    """The calibration does not belong to the board on the bus (serial or ADC differ)."""


class StreamError(FtBoardError):
    """An operation needs streaming samples (tare) and the stream is off or went quiet."""
