"""CiA 402 drives on the hand bus: the DC servo amplifier and the ball-screw table."""

from handbus.devices.cia402.ball_screw_table import BallScrewTable
from handbus.devices.cia402.drive import Cia402Drive, Identity
from handbus.devices.cia402.limits import DriveLimits, TableLimits
from handbus.devices.cia402.servo_amp import ServoAmp

__all__ = ["BallScrewTable", "Cia402Drive", "DriveLimits", "Identity", "ServoAmp", "TableLimits"]
