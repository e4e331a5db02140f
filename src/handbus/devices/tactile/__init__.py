"""Driver of the 86-taxel tactile array: image reassembly from segments, pressure (Pa),
total force, centre of pressure, baseline."""

from handbus.devices.tactile.array import TactileArray, TactileStatus, request_pressure_lsb
from handbus.devices.tactile.assembly import TactileCounters
from handbus.devices.tactile.errors import CommandNotSent, CommandRejected, CommandTimeout, NodeCommandError, StreamError, TactileError
from handbus.devices.tactile.image import TactileImage

__all__ = [
    "TactileArray", "TactileImage", "TactileStatus", "TactileCounters", "request_pressure_lsb",
    "TactileError", "StreamError", "NodeCommandError", "CommandTimeout", "CommandRejected", "CommandNotSent",
]
