"""Driver of the 86-taxel tactile array: image reassembly from segments, pressure (Pa),
total force, centre of pressure, baseline."""

from devices.tactile.array import TactileArray, TactileStatus, request_pressure_lsb
from devices.tactile.assembly import TactileCounters
from devices.tactile.errors import CommandNotSent, CommandRejected, CommandTimeout, NodeCommandError, StreamError, TactileError
from devices.tactile.image import TactileImage

__all__ = [
    "TactileArray", "TactileImage", "TactileStatus", "TactileCounters", "request_pressure_lsb",
    "TactileError", "StreamError", "NodeCommandError", "CommandTimeout", "CommandRejected", "CommandNotSent",
]
