"""Emulated CiA 402 drive firmware (the device side of the wire).

- ``object_dictionary``: the runtime object dictionary built from the shipped EDS, with
  read/write hooks so live objects (statusword, actual values) read live and writes act.
- ``sdo_server``: expedited SDO server with the CiA 301 abort codes.
- ``pdo_map``: PDO layouts from the mapping objects 0x16xx/0x1Axx.
- ``power_state``: the slave-side CiA 402 power state machine and statusword.
- ``error_status``: error register 0x1001, error code 0x603F and the EMCY frames.
- ``motion_profiles``: velocity ramp and trapezoidal position profile generators.
- ``drive_node``: ``Cia402Node``, the communication side shared by both drive kinds.
- ``velocity_loop``: the servo amplifier's PI velocity loop (second paper, eq. 7).
- ``servo_amp``: ``ServoAmpFirmware``, DC servo amplifier (pv, csv, cst) with its
  inner velocity loop.
- ``ball_screw_table``: ``BallScrewTableFirmware``, table drive (pp, pv, homing).
- ``plant``: the bindings to the physics (MuJoCo world adapters and numpy test plants).
- ``harness``: drive one node directly (frames in, captured frames out) for tests/benchmarks.
"""

from handbus.firmware_sim.cia402.ball_screw_table import BallScrewTableFirmware
from handbus.firmware_sim.cia402.drive_node import Cia402Node
from handbus.firmware_sim.cia402.plant import (
    MotorPlant,
    NumpyMotorPlant,
    NumpyTablePlant,
    TablePlant,
    WorldMotor,
    WorldTable,
)
from handbus.firmware_sim.cia402.servo_amp import ServoAmpFirmware

__all__ = [
    "BallScrewTableFirmware",
    "Cia402Node",
    "MotorPlant",
    "NumpyMotorPlant",
    "NumpyTablePlant",
    "ServoAmpFirmware",
    "TablePlant",
    "WorldMotor",
    "WorldTable",
]
