"""hand-daemon's embedded broker process: ``python -m handbus.daemon.broker_child``.

The set-up of embedded_setup.py (the local operator credential, the default rules, or the
given password/ACL files, plus the daemon's own fixed account), served by
handbus.mqtt_broker.serve in a process of its own (broker_process.py says why a process).
The daemon's password for this run comes on stdin, one line, so that it is in no argv or
environment another process could read; it is made afresh by the daemon at every start.

Prints ``ready <port>`` once it listens; exit 2 for bad files or a credential that cannot
be made, 1 when it cannot listen; the message on stderr says why.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

from handbus.daemon import credentials as cr
from handbus.daemon.embedded_setup import make_embedded_broker
from handbus.mqtt_broker import AclFileError, PasswordFileError
from handbus.mqtt_broker.serve import die_with_parent, serve

log = logging.getLogger(__name__)


async def _run(args, daemon: cr.Credential) -> int:
    try:
        broker, summary = make_embedded_broker(args.port, args.password_file, args.acl_file, daemon)
    except (RuntimeError, AclFileError, PasswordFileError, OSError, ValueError) as exc:
        print(f"hand-daemon broker: {exc}", file=sys.stderr, flush=True)
        return 2
    log.info("embedded broker set-up: %s", summary)
    return await serve(broker)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m handbus.daemon.broker_child", description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=1883, help="TCP port on 127.0.0.1 (0: any free port, printed)")
    p.add_argument("--password-file", type=Path, help="mosquitto_passwd file (else the local operator credential)")
    p.add_argument("--acl-file", type=Path, help="Mosquitto acl file (else the default rules)")
    p.add_argument("--parent-pid", type=int, help="end with this process (set by hand-daemon)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="hand-daemon broker %(levelname)s %(name)s: %(message)s")
    die_with_parent(args.parent_pid)
    password = sys.stdin.readline().strip()
    if not password:
        print("hand-daemon broker: no daemon password on stdin (this process is started by hand-daemon)",
              file=sys.stderr, flush=True)
        return 2
    return asyncio.run(_run(args, cr.Credential(cr.DAEMON_USER, password)))


if __name__ == "__main__":
    sys.exit(main())
