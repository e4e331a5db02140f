"""The emulated slcan adapter's configuration commands and replies (slcan_adapter.py): the
Lawicel codes it answers (``S``/``s`` bit rate, ``O``/``L``/``C`` open and close, ``V``/``N``
version and serial, ``F`` status, ``Z`` timestamps, ``M``/``m`` acceptance), one method each
with the table ``_handle`` looks them up in, and the OK/BELL replies.

SlcanAdapterBus takes these from ``_SlcanCommands``; they use the adapter's state and its
``_write``.
"""

from __future__ import annotations

import logging
import re

# the adapter's logger, as before these methods had a module of their own
log = logging.getLogger("handbus.firmware_sim.slcan_adapter")

OK = b"\r"
BELL = b"\a"

#: S<n> codes of the Lawicel protocol, n -> bit/s. (python-can sends S7 for 750 kbit/s;
#: Lawicel's S7 is 800 kbit/s, and that is what the adapter reports.)
BITRATE_CODES = {0: 10_000, 1: 20_000, 2: 50_000, 3: 100_000, 4: 125_000,
                 5: 250_000, 6: 500_000, 7: 800_000, 8: 1_000_000}

#: Longest legal classic command is ``T`` + 8 id + 1 dlc + 16 data = 26 characters; a
#: line longer than this is garbage (or a lost CR), and is dropped up to the next CR.
MAX_LINE = 32

VERSION_REPLY = b"V1013"        # hardware 1.0, software 1.3 (python-can reads (10, 13))
STATUS_DATA_OVERRUN = 0x08      # F flags bit 3

_HEX = rb"[0-9A-Fa-f]"
_HEX8_RE = re.compile(_HEX + rb"{8}")
_HEX4_RE = re.compile(_HEX + rb"{4}")


def _sja1000_bitrate(btr0: int, btr1: int) -> int:
    """Bit rate of SJA1000 BTR0/BTR1 on a Lawicel adapter (16 MHz crystal, i.e. the 8 MHz
    CAN clock python-can's ``BitTiming`` asks for): s031C is 125 kbit/s."""
    brp = (btr0 & 0x3F) + 1
    tseg1 = (btr1 & 0x0F) + 1
    tseg2 = ((btr1 >> 4) & 0x07) + 1
    return round(8_000_000 / (brp * (1 + tseg1 + tseg2)))

class _SlcanCommands:
    """SlcanAdapterBus's configuration commands (see the module docstring)."""

    # -- configuration commands (one method each; table below) -----------------------------
    def _cmd_bitrate(self, line: bytes) -> None:
        if len(line) != 2 or not line[1:].isdigit() or int(line[1:]) not in BITRATE_CODES:
            self._refuse_malformed(line)
        elif self.is_open:
            self._refuse(line, "bit rate can only change while the channel is closed")
        else:
            self.bitrate = BITRATE_CODES[int(line[1:])]
            self._reply(line, OK)

    def _cmd_btr(self, line: bytes) -> None:
        if not _HEX4_RE.fullmatch(line[1:]):
            self._refuse_malformed(line)
        elif self.is_open:
            self._refuse(line, "bit timing can only change while the channel is closed")
        else:
            self.bitrate = _sja1000_bitrate(int(line[1:3], 16), int(line[3:5], 16))
            self._reply(line, OK)

    def _cmd_open(self, line: bytes) -> None:
        if len(line) != 1:
            self._refuse_malformed(line)
        elif self.is_open:
            self._refuse(line, "channel already open")
        elif self.bitrate is None:
            self._refuse(line, "no bit rate set (send S0..S8 or sxxyy first)")
        else:
            self.is_open = True
            self.listen_only = line == b"L"
            self._status = 0
            self._reply(line, OK)

    def _cmd_close(self, line: bytes) -> None:
        if len(line) != 1:
            self._refuse_malformed(line)
        else:
            self.is_open = False  # closing a closed channel is fine (most adapters agree)
            self.listen_only = False
            self._reply(line, OK)

    def _cmd_version(self, line: bytes) -> None:
        self._query(line, VERSION_REPLY)

    def _cmd_serial(self, line: bytes) -> None:
        self._query(line, b"N" + self._serial)

    def _query(self, line: bytes, answer: bytes) -> None:
        if len(line) != 1:
            self._refuse_malformed(line)
        else:
            self._reply(line, answer + OK)

    def _cmd_status(self, line: bytes) -> None:
        if len(line) != 1:
            self._refuse_malformed(line)
        elif not self.is_open:
            self._refuse(line, "status flags can only be read while the channel is open")
        else:
            flags, self._status = self._status, 0  # reading clears them (Lawicel)
            self._reply(line, b"F%02X\r" % flags)

    def _cmd_timestamps(self, line: bytes) -> None:
        if line not in (b"Z0", b"Z1"):
            self._refuse_malformed(line)
        elif self.is_open:
            self._refuse(line, "timestamps can only change while the channel is closed")
        else:
            self.timestamps = line == b"Z1"
            self._reply(line, OK)

    def _cmd_acceptance(self, line: bytes) -> None:
        if not _HEX8_RE.fullmatch(line[1:]):
            self._refuse_malformed(line)
        elif self.is_open:
            self._refuse(line, "acceptance filter can only change while the channel is closed")
        else:
            value = int(line[1:], 16)
            if line[0] == ord("M"):
                self.acceptance_code = value
            else:
                self.acceptance_mask = value
            self._reply(line, OK)

    _COMMANDS = {
        ord("S"): _cmd_bitrate,
        ord("s"): _cmd_btr,
        ord("O"): _cmd_open,
        ord("L"): _cmd_open,
        ord("C"): _cmd_close,
        ord("V"): _cmd_version,
        ord("N"): _cmd_serial,
        ord("F"): _cmd_status,
        ord("Z"): _cmd_timestamps,
        ord("M"): _cmd_acceptance,
        ord("m"): _cmd_acceptance,
    }

    # -- replies ---------------------------------------------------------------------------
    def _reply(self, line: bytes, answer: bytes) -> None:
        self.commands.append((line, answer))
        if not self._write(answer):
            self._status |= STATUS_DATA_OVERRUN

    def _refuse(self, line: bytes, why: str) -> None:
        self.rejected += 1
        log.debug("slcan adapter: refused %r: %s", line, why)
        self._reply(line, BELL)

    def _refuse_malformed(self, line: bytes) -> None:
        self.malformed += 1
        log.debug("slcan adapter: malformed command %r", line[:MAX_LINE])
        self._reply(line[:MAX_LINE], BELL)
