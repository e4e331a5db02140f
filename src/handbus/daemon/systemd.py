"""sd_notify without libsystemd: one datagram per notification to $NOTIFY_SOCKET.

READY=1 once the rig is up and the API served, WATCHDOG=1 every half of $WATCHDOG_USEC
(from the daemon's own event loop, so a hung loop stops the pings and systemd restarts
it), STOPPING=1 when shutting down. Outside systemd (no $NOTIFY_SOCKET) every call is a
no-op. A socket name starting with '@' is in the abstract namespace (leading NUL).
"""

from __future__ import annotations

import os
import socket


def notify(state: str) -> bool:
    """Send ``state`` (e.g. "READY=1") to systemd; False if not under systemd or it failed."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall(state.encode())
        return True
    except OSError:
        return False


def watchdog_interval_s() -> float | None:
    """Half the watchdog timeout systemd set for this process, or None without one."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return int(usec) / 2e6
    except ValueError:
        return None
