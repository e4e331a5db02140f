"""One owner per bus on a machine: hand-daemon holds the lock while it runs, and a
`handctl --direct` tool takes it too, so a tool never fights a daemon for the bus.

The lock is an advisory `flock` on a file named after the bus (interface, channel and, for
udp_multicast, the port: what isolates buses there), in ``$HANDBUS_LOCK_DIR``, else
``$XDG_RUNTIME_DIR/handbus``, else ``/tmp/handbus-<uid>``. The kernel drops a flock when its
holder exits, however it exits, so a crashed daemon never leaves a stale lock; the file keeps
the holder's pid and description only to say who holds it.
"""

from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

from handbus.errors import HandbusError


class BusBusyError(HandbusError):
    """Another process (a running hand-daemon, or another --direct tool) owns this bus."""


def lock_dir() -> Path:
    if os.environ.get("HANDBUS_LOCK_DIR"):
        return Path(os.environ["HANDBUS_LOCK_DIR"])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "handbus"
    return Path(f"/tmp/handbus-{os.getuid()}")


def bus_key(interface: str, channel: object, options: dict | None = None) -> str:
    """A file-name-safe name of the bus: ``udp_multicast-239.74.163.2-43113``."""
    parts = [interface, str(channel)]
    if interface == "udp_multicast" and options and "port" in options:
        parts.append(str(options["port"]))
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", "-".join(parts))


class BusLock:
    """``with BusLock(key, "hand-daemon --rig reference"):`` or acquire()/release()."""

    def __init__(self, key: str, holder: str):
        self.key = key
        self.holder = holder
        self.path = lock_dir() / f"{key}.lock"
        self._fd: int | None = None

    def acquire(self) -> "BusLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                who = os.read(fd, 512).decode(errors="replace").strip() or "another process"
            finally:
                os.close(fd)
            raise BusBusyError(f"the bus {self.key} is owned by {who}; go through the daemon "
                               f"(handctl without --direct) or stop it first") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{self.holder} (pid {os.getpid()})\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "BusLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
