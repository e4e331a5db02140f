"""Errors of the control-loop runtime. Each message names the controller, device or number at
fault and says what to do about it; all are HandbusErrors so a CLI catches ours only."""

from __future__ import annotations

from handbus.errors import ConfigError, HandbusError


class ControlLoopError(HandbusError):
    """The loop cannot do what was asked (bad wiring, a faulted device, a second run)."""


class DeclarationError(ControlLoopError):
    """A controller's `reads`/`writes` do not match the devices the loop was given."""


class OwnershipError(ControlLoopError):
    """A command channel is already owned by another controller."""


class StabilityError(ControlLoopError):
    """A controller's own stability check refuses the loop period."""


class BusBudgetError(ConfigError):
    """The loop rate puts more frames on the bus than its bit rate carries."""
