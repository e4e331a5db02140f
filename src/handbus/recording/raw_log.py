"""The raw bus log of a recording: every frame, in a python-can log format standard tools read.

The format is Vector BLF (python-can's ``BLFWriter``), chosen by measurement on this
machine (50 000 classic frames, single thread, python-can 4.6.1, writer CPU time):

    BLF, zlib level 1    ~207 000 frames/s   16 bytes/frame
    BLF, zlib default    ~168 000 frames/s   15 bytes/frame
    ASC (text)           ~128 000 frames/s   62 bytes/frame

All keep up with the reference rig's ~5 000 frames/s many times over; through the
recorder (the loop's deque, the writer thread, BLF level 1) 200 000 frames were written at
~95 000 frames/s sustained with the machine's two cores loaded to a load average of 13, and
a paced 5 000 frames/s for 4 s never queued more than 300 frames. So the choice is made on
the other counts: BLF is a quarter of the size of ASC, reads back faster
(``can.LogReader``), is what CANalyzer/CANoe, asammdf and python-can read without
conversion, and survives a kill: BLF is a sequence of compressed containers of at most
``BLFWriter.max_container_size`` (128 KiB, ~2 700 frames, half a second at the rig's rate)
and ``can.BLFReader`` reads every complete container of a file whose writer never closed
it. zlib level 1 because the size gain of higher levels is 7 % and the CPU is shared with
the control loop.
"""

from __future__ import annotations

from pathlib import Path

import can

RAW_FORMAT = "blf"
RAW_FILE = "raw.blf"
#: zlib level of the BLF containers (see the module docstring).
COMPRESSION_LEVEL = 1


def open_raw_log(path: Path) -> can.BLFWriter:
    """A BLF writer at ``path``: ``on_message_received(msg)`` per frame, ``stop()`` at the end."""
    return can.BLFWriter(str(path), compression_level=COMPRESSION_LEVEL)
