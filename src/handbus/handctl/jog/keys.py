"""Raw key presses from a terminal, for the interactive jog.

A terminal in its normal (canonical) mode hands a program whole lines, echoed; a jog needs
each key the moment it is pressed and no echo. ``RawKeys`` switches the terminal to
cbreak mode with signals off (so Ctrl-C arrives as a key and the jog can stop the axis
before it exits), reads the bytes from the event loop as they arrive (``add_reader``), and
decodes them into key names (``decode``: arrows come as escape sequences). The terminal's
settings are restored on exit, however the jog ends.

What a terminal cannot tell: when a key is RELEASED. There are no key-up events, only the
key's autorepeat while it is held: one press, then after the repeat delay (typically
250-660 ms) a repeat every 30-40 ms. The jog's dead-man (jog_session.DeadMan) is built on
that: a hold key counts as held only while its repeats keep arriving.
"""

from __future__ import annotations

import asyncio
import os
import sys
import termios
import tty

#: Escape sequences of the keys the jog uses (both the normal and the application cursor form).
_SEQUENCES = {
    b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
    b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left",
}
_NAMED = {b" ": "space", b"\x03": "ctrl-c", b"\x04": "ctrl-d", b"\r": "enter", b"\n": "enter", b"\x1b": "escape"}


def decode(data: bytes) -> tuple[list[str], bytes]:
    """Key names in ``data``, and an unfinished escape sequence left for the next read."""
    keys: list[str] = []
    i = 0
    while i < len(data):
        if data[i:i + 1] == b"\x1b":
            chunk = data[i:i + 3]
            if chunk in _SEQUENCES:
                keys.append(_SEQUENCES[chunk])
                i += 3
                continue
            if len(chunk) < 3 and chunk in (b"\x1b", b"\x1b[", b"\x1bO") and i + len(chunk) == len(data):
                return keys, data[i:]          # the rest of the sequence is still on its way
            if chunk[1:2] in (b"[", b"O") and len(chunk) == 3:
                keys.append("unknown")
                i += 3
                continue
            keys.append("escape")
            i += 1
            continue
        byte = data[i:i + 1]
        keys.append(_NAMED.get(byte) or byte.decode("latin-1"))
        i += 1
    return keys, b""


class RawKeys:
    """``with RawKeys() as keys: key = await keys.get(timeout_s)`` (inside a running event loop)."""

    def __init__(self, fd: int | None = None):
        self.fd = sys.stdin.fileno() if fd is None else fd
        self._saved = None
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._pending = b""
        self._loop: asyncio.AbstractEventLoop | None = None
        self.closed = False

    def __enter__(self) -> "RawKeys":
        if not os.isatty(self.fd):
            raise OSError(f"file descriptor {self.fd} is not a terminal: the interactive jog reads keys from one")
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd, termios.TCSANOW)
        mode = termios.tcgetattr(self.fd)
        mode[3] &= ~termios.ISIG           # Ctrl-C as a key: the jog stops the axis, then exits
        termios.tcsetattr(self.fd, termios.TCSANOW, mode)
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.fd, self._readable)
        return self

    def __exit__(self, *exc) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self.fd)
            self._loop = None
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 256)
        except OSError:
            data = b""
        if not data:                       # the terminal went away: behave as if q was pressed
            self.closed = True
            self._queue.put_nowait("ctrl-d")
            if self._loop is not None:
                self._loop.remove_reader(self.fd)
            return
        keys, self._pending = decode(self._pending + data)
        for key in keys:
            self._queue.put_nowait(key)

    async def get(self, timeout_s: float) -> str | None:
        """The next key, or None if none arrives within ``timeout_s``."""
        try:
            return await asyncio.wait_for(self._queue.get(), timeout_s)
        except asyncio.TimeoutError:
            return None

    def get_nowait(self) -> str | None:
        try:
            return self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None
