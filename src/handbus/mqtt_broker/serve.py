"""The embedded broker as a process of its own: ``python -m handbus.mqtt_broker.serve``.

hand-daemon starts it this way (service/broker_process.py) so that MQTT traffic, however
much of it, is parsed and routed on another core and under another GIL than the control
loop: a publish flood through the broker then costs the daemon only the messages that are
addressed to it (measured: python -m handbus.daemon.flood_bench).

    python -m handbus.mqtt_broker.serve --port 1883 [--password-file F] [--acl-file F]

Prints ``ready <port>`` on stdout once it listens (``--port 0``: a free port, the one
printed), logs on stderr, stops on SIGTERM/SIGINT (exit 0). Exit 2 for a bad password or
ACL file, 1 when it cannot listen; the message says why. ``--parent-pid`` makes it end
when that process is gone (the daemon killed with -9 leaves no broker behind).
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import logging
import os
import signal
import sys
from pathlib import Path

from .acl import AclFileError
from .auth import PasswordFileError
from .broker import EmbeddedBroker

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None) -> None:
    """End this process (SIGTERM) when ``parent_pid``, its parent, is gone."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:
        pass
    if parent_pid is not None and os.getppid() != parent_pid:   # it died before prctl took hold
        os.kill(os.getpid(), signal.SIGTERM)


async def _serve(args) -> int:
    try:
        broker = EmbeddedBroker(args.host, args.port, password_file=args.password_file, acl_file=args.acl_file)
    except (AclFileError, PasswordFileError, OSError, ValueError) as exc:
        print(f"hand-daemon broker: {exc}", file=sys.stderr, flush=True)
        return 2
    return await serve(broker)


async def serve(broker: EmbeddedBroker) -> int:
    """Start ``broker``, print ``ready <port>``, serve until SIGTERM/SIGINT. Exit status: 0, or
    1 when it cannot listen (the reason on stderr)."""
    try:
        await broker.start()
    except OSError as exc:
        print(f"hand-daemon broker: {exc}", file=sys.stderr, flush=True)
        return 1
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    print(f"ready {broker.port}", flush=True)
    try:
        await stop.wait()
    finally:
        await broker.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m handbus.mqtt_broker.serve", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=1883, help="TCP port (0: any free port, printed)")
    p.add_argument("--password-file", type=Path, help="mosquitto_passwd file")
    p.add_argument("--acl-file", type=Path, help="Mosquitto acl file")
    p.add_argument("--parent-pid", type=int, help="end with this process (set by hand-daemon)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, stream=sys.stderr,
                        format="hand-daemon broker %(levelname)s %(name)s: %(message)s")
    die_with_parent(args.parent_pid)
    return asyncio.run(_serve(args))


if __name__ == "__main__":
    sys.exit(main())
