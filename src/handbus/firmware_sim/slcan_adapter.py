"""An emulated USB-CAN adapter speaking SLCAN (Lawicel ASCII), on the device side of a pty.

The host opens python-can's ``slcan`` interface on the pty *slave*, exactly as it would a
real adapter's ``/dev/ttyACM0``; this bus sits on the pty *master* and plays the adapter,
so ``NodeHost(SlcanAdapterBus(master_fd), world, nodes, clock)`` puts the emulated nodes
on the far side of a real serial byte stream::

    master_fd, slave_path = open_pty()
    host = build_emulated_rig(spec, bus=SlcanAdapterBus(master_fd))
    # host side: open_bus(BusConfig("slcan", slave_path, options={"sleep_after_open": 0}))

Directions, as seen from the adapter:

- ``send(msg)``: a frame the adapter received from the CAN bus (an emulated node sent it);
  it is written to the host as ``tIIILDD..`` / ``TIIIIIIIILDD..`` / ``rIIIL`` /
  ``RIIIIIIIIL`` + CR, with a 4-digit millisecond timestamp when the host enabled ``Z1``.
  Only while the channel is open; otherwise the adapter is off the bus and the frame is
  not seen (``dropped_closed``).
- ``recv()``: parses what the host wrote. Frame commands become a ``can.Message`` (the
  frame the adapter puts on the CAN bus for the nodes) and are acknowledged ``z``/``Z``+CR;
  configuration commands are answered CR (ok) or BELL (0x07, refused) as a Lawicel
  CANUSB would. Nothing the host writes can raise out of ``recv``: unparseable lines
  (garbage, wrong lengths, bad hex, over-long lines) are answered BELL and counted in
  ``malformed``; well-formed commands refused in the current state (a frame while the
  channel is closed, ``S`` while open, ``O`` while open) are answered BELL and counted in
  ``rejected``.

What python-can 4.6's ``slcan`` writes on open (``can/interfaces/slcan.py``), after
``sleep_after_open`` (2 s by default: pass 0 in tests): ``C``, ``S8`` (per bit rate), an
empty line (the "no CAN FD data rate" code), ``O``, then ``O`` again from ``__init__``.
The second ``O`` finds the channel open and gets BELL, as on a real CANUSB: python-can
does not look at the replies, so one ``rejected`` after a python-can open is normal. On
shutdown it writes ``C``. Its reader splits the stream at CR or BELL and ignores
anything that is not a frame, so the ``z``/``Z`` acknowledgements are harmless.

Not modelled: the acceptance filter (``M``/``m`` are stored and acknowledged, every frame
passes), CAN FD (``d``/``D``/``b``/``B`` are refused: the rig is classic CAN), bus errors.

Where things are: the configuration commands (one method each, the command table) and the
OK/BELL replies are in slcan_commands.py with the Lawicel codes they use; the pty, the frame
traffic both ways and the lifecycle here.
"""

from __future__ import annotations

import collections
import errno
import logging
import os
import re
import select
import termios
import threading
import time
import tty

import can

log = logging.getLogger(__name__)

# The configuration commands, their replies and the Lawicel codes they use are their own
# module, mixed into SlcanAdapterBus; their names stay importable from here.
from .slcan_commands import (BELL, BITRATE_CODES, MAX_LINE, OK, STATUS_DATA_OVERRUN, VERSION_REPLY,  # noqa: F401
                             _HEX, _HEX4_RE, _HEX8_RE, _sja1000_bitrate, _SlcanCommands)

__all__ = ["SlcanAdapterBus", "open_pty", "encode_frame", "BITRATE_CODES"]

#: Bytes waiting for the host beyond what the pty buffer holds (about 20 KiB on Linux);
#: past this the host is not reading and frames are lost (status F bit 3, data overrun).
MAX_PENDING_OUT = 64 * 1024
#: How often to look for a host again while nobody has the slave open (read gives EIO).
HANGUP_POLL_S = 0.02
#: The millisecond timestamp of ``Z1`` wraps at 60 s (Lawicel: 0..0xEA5F).
TIMESTAMP_WRAP_MS = 60_000

_FRAME_RE = {
    ord("t"): re.compile(rb"t(" + _HEX + rb"{3})([0-8])(" + _HEX + rb"*)"),
    ord("T"): re.compile(rb"T(" + _HEX + rb"{8})([0-8])(" + _HEX + rb"*)"),
    ord("r"): re.compile(rb"r(" + _HEX + rb"{3})([0-8])"),
    ord("R"): re.compile(rb"R(" + _HEX + rb"{8})([0-8])"),
}


def open_pty() -> tuple[int, str]:
    """A fresh pty: (master fd for ``SlcanAdapterBus``, slave path for the host's channel).

    The slave is put in raw mode so no line discipline rewrites the stream (CR to LF,
    echo, ^C); the kernel keeps that setting while the master is open. The slave fd is
    closed here: the host opens the path itself, as it would a real adapter's tty.
    """
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        path = os.ttyname(slave)
    except BaseException:
        os.close(master)
        raise
    finally:
        os.close(slave)
    return master, path


def encode_frame(msg: can.Message, timestamp_ms: int | None = None) -> bytes:
    """One received frame as the adapter reports it to the host, CR included."""
    if msg.is_fd:
        raise can.CanOperationError(
            f"slcan adapter: frame 0x{msg.arbitration_id:X} is CAN FD; the emulated adapter "
            "is classic CAN only")
    if msg.is_extended_id:
        if not 0 <= msg.arbitration_id <= 0x1FFFFFFF:
            raise can.CanOperationError(f"slcan adapter: extended id 0x{msg.arbitration_id:X} is over 29 bits")
        head = b"%s%08X" % (b"R" if msg.is_remote_frame else b"T", msg.arbitration_id)
    else:
        if not 0 <= msg.arbitration_id <= 0x7FF:
            raise can.CanOperationError(
                f"slcan adapter: standard id 0x{msg.arbitration_id:X} is over 11 bits "
                "(set is_extended_id=True for a 29-bit id)")
        head = b"%s%03X" % (b"r" if msg.is_remote_frame else b"t", msg.arbitration_id)
    if not 0 <= msg.dlc <= 8:
        raise can.CanOperationError(f"slcan adapter: frame 0x{msg.arbitration_id:X} has dlc {msg.dlc}, classic CAN allows 0..8")
    line = head + b"%d" % msg.dlc
    if not msg.is_remote_frame:
        line += bytes(msg.data[: msg.dlc]).hex().upper().encode()
    if timestamp_ms is not None:
        line += b"%04X" % (timestamp_ms % TIMESTAMP_WRAP_MS)
    return line + OK
class SlcanAdapterBus(_SlcanCommands, can.BusABC):
    """The adapter end of a pty; see the module docstring.

    ``master_fd`` is the pty master (``open_pty()[0]``); the bus owns it from now on and
    closes it on ``shutdown``. It is switched to non-blocking so a host that stops reading
    can never stall the emulator: frames it does not collect are dropped
    (``dropped_overrun``). ``bitrate`` is the bit rate the adapter powers up with; None
    (the default, like a Lawicel CANUSB) means the host must send ``S``/``s`` before ``O``.

    Counters: ``frames_from_host``, ``frames_to_host``, ``malformed``, ``rejected``,
    ``dropped_closed``, ``dropped_overrun``. ``commands`` keeps the last 64 non-frame
    commands with their replies, e.g. ``(b"S8", b"\\r")``, for diagnosis.
    """

    def __init__(self, master_fd: int, *, bitrate: int | None = None, serial_number: str = "HB01",
                 **kwargs) -> None:
        if not isinstance(master_fd, int) or master_fd < 0:
            raise ValueError(f"SlcanAdapterBus needs the pty master file descriptor (an int >= 0), got {master_fd!r}")
        if not re.fullmatch(r"[0-9A-Za-z]{4}", serial_number):
            raise ValueError(f"slcan serial number must be 4 letters or digits, got {serial_number!r}")
        try:
            os.set_blocking(master_fd, False)
        except OSError as exc:
            raise can.CanInitializationError(f"slcan adapter: fd {master_fd} is not usable: {exc}") from exc
        self._fd = master_fd
        self._serial = serial_number.encode()
        self._wake_r, self._wake_w = os.pipe()  # lets shutdown() interrupt a waiting recv()
        self._read_lock = threading.Lock()      # held by recv() while it uses the fd
        self._write_lock = threading.Lock()     # send() (simulation thread) vs replies (rx thread)
        self._closed = False
        self._in = bytearray()
        self._discarding = False   # inside an over-long line: drop bytes up to the next CR
        self._out = bytearray()    # what the pty would not take yet
        self._host_present = True  # False while nobody has the slave open (read -> EIO)
        self._status = 0

        # adapter state the host configures
        self.bitrate: int | None = bitrate
        self.is_open = False
        self.listen_only = False
        self.timestamps = False
        self.acceptance_code = 0x00000000
        self.acceptance_mask = 0xFFFFFFFF

        self.frames_from_host = 0
        self.frames_to_host = 0
        self.malformed = 0
        self.rejected = 0
        self.dropped_closed = 0
        self.dropped_overrun = 0
        self.commands: collections.deque[tuple[bytes, bytes]] = collections.deque(maxlen=64)

        self.channel_info = f"emulated slcan adapter on pty master fd {master_fd}"
        self._can_protocol = can.CanProtocol.CAN_20
        super().__init__(channel=self.channel_info, **kwargs)

    # -- CAN bus -> host -------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Report ``msg`` (a frame seen on the CAN bus) to the host. Never blocks."""
        if self._closed:
            raise can.CanOperationError("slcan adapter is shut down")
        if msg.is_error_frame:
            return  # adapters report bus errors through F status, not as frames
        if not self.is_open:
            self.dropped_closed += 1  # channel closed: the adapter is not on the bus
            return
        stamp = None
        if self.timestamps:
            stamp = int((msg.timestamp or time.time()) * 1000)
        line = encode_frame(msg, stamp)
        if self._write(line):
            self.frames_to_host += 1
        else:
            self.dropped_overrun += 1
            self._status |= STATUS_DATA_OVERRUN

    def _write(self, data: bytes) -> bool:
        """Queue ``data`` for the host; False if the host is so far behind it was dropped."""
        with self._write_lock:
            if self._closed:
                return False
            self._flush_locked()
            if self._out:
                if len(self._out) + len(data) > MAX_PENDING_OUT:
                    return False
                self._out += data
                return True
            try:
                n = os.write(self._fd, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                log.debug("slcan adapter: write to the pty failed: %s", exc)
                return False
            if n < len(data):
                self._out += data[n:]  # keep the rest so a line is never cut in two
            return True

    def _flush_locked(self) -> None:
        while self._out:
            try:
                n = os.write(self._fd, self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._out.clear()
                return
            del self._out[:n]

    # -- host -> adapter -------------------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        with self._read_lock:
            waited = False
            while True:
                if self._closed:
                    raise can.CanOperationError("slcan adapter is shut down")
                msg = self._next_frame()
                if msg is not None:
                    return msg, False
                remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
                if waited and remaining == 0.0:
                    return None, False
                waited = True
                self._wait_and_read(remaining)

    def _wait_and_read(self, wait: float | None) -> None:
        """Wait up to ``wait`` s for the host (or shutdown), then read what it wrote."""
        if not self._host_present:
            # No slave open: select() says readable but read() gives EIO. Poll slowly.
            wait = HANGUP_POLL_S if wait is None else min(wait, HANGUP_POLL_S)
            select.select([self._wake_r], [], [], wait)
            self._read_available()
            return
        wlist = [self._fd] if self._out else []
        try:
            readable, writable, _ = select.select([self._fd, self._wake_r], wlist, [], wait)
        except (OSError, ValueError):
            return  # fd closed under us: the next loop sees _closed
        if writable:
            with self._write_lock:
                if not self._closed:
                    self._flush_locked()
        if self._fd in readable:
            self._read_available()

    def _read_available(self) -> None:
        try:
            chunk = os.read(self._fd, 4096)
        except BlockingIOError:
            self._host_present = True  # a slave is open (no EIO), it just has not written
            return
        except OSError as exc:
            if exc.errno == errno.EIO:
                self._host_gone()
            return
        if not chunk:
            self._host_gone()
            return
        if not self._host_present:
            log.debug("slcan adapter: host opened the pty")
        self._host_present = True
        self._in += chunk

    def _host_gone(self) -> None:
        if not self._host_present:
            return
        log.debug("slcan adapter: host closed the pty")
        self._host_present = False
        # A host that went away without C left the channel open; the next host starts from
        # a closed channel (and sends its own C/S/O), without frames piled up for it.
        self.is_open = False
        self._in.clear()
        self._discarding = False
        with self._write_lock:
            self._out.clear()
            try:  # and what the kernel still holds for the slave
                termios.tcflush(self._fd, termios.TCOFLUSH)
            except (OSError, termios.error):
                pass

    def _next_frame(self) -> can.Message | None:
        """Handle buffered command lines up to the first frame; None if no frame is complete."""
        while True:
            cr = self._in.find(b"\r")
            if cr < 0:
                if len(self._in) > MAX_LINE:
                    if not self._discarding:
                        self._refuse_malformed(b"<over-long line>")
                    self._discarding = True
                    self._in.clear()
                return None
            line = bytes(self._in[:cr])
            del self._in[: cr + 1]
            if self._discarding:  # the tail of an over-long line, already answered
                self._discarding = False
                continue
            # LF is not part of the protocol; tolerate CRLF from terminals and scripts
            line = line.replace(b"\n", b"")
            if len(line) > MAX_LINE:
                self._refuse_malformed(b"<over-long line>")
                continue
            msg = self._handle(line)
            if msg is not None:
                return msg

    def _handle(self, line: bytes) -> can.Message | None:
        if not line:
            self._reply(line, OK)  # a bare CR is the traditional "clear the command buffer"
            return None
        cmd = line[0]
        if cmd in _FRAME_RE:
            return self._host_frame(line)
        if cmd in b"dDbB":
            self._refuse(line, "CAN FD frames are not supported (classic CAN adapter)")
            return None
        handler = self._COMMANDS.get(cmd)
        if handler is None:
            self._refuse_malformed(line)
            return None
        handler(self, line)
        return None

    def _host_frame(self, line: bytes) -> can.Message | None:
        match = _FRAME_RE[line[0]].fullmatch(line)
        extended = line[0] in b"TR"
        remote = line[0] in b"rR"
        if match is None:
            self._refuse_malformed(line)
            return None
        arb_id = int(match.group(1), 16)
        dlc = int(match.group(2))
        data = b"" if remote else bytes.fromhex(match.group(3).decode())
        if arb_id > (0x1FFFFFFF if extended else 0x7FF) or (not remote and len(data) != dlc):
            self._refuse_malformed(line)
            return None
        if not self.is_open or self.listen_only:
            self._refuse(line, "channel closed" if not self.is_open else "listen-only mode")
            return None
        self.frames_from_host += 1
        self._write(b"Z\r" if extended else b"z\r")
        return can.Message(timestamp=time.time(), arbitration_id=arb_id, is_extended_id=extended,
                           is_remote_frame=remote, dlc=dlc, data=data)
    # -- lifecycle -------------------------------------------------------------------------
    def fileno(self) -> int:
        return self._fd

    def shutdown(self) -> None:
        """Close the pty master (the host then sees a hang-up). Idempotent."""
        if self._closed:
            return
        self._closed = True
        os.write(self._wake_w, b"x")       # wake a recv() waiting in select()
        with self._read_lock, self._write_lock:  # ...and let it leave before the fd goes
            for fd in (self._fd, self._wake_r, self._wake_w):
                try:
                    os.close(fd)
                except OSError:
                    pass
        super().shutdown()
