"""What the bus-watching handctl commands share: the flags that pick a daemon or a bus, and
running their async body.

Each such command works through a running hand-daemon (MQTT, the default) or, with
``--direct``, on the bus itself (taking the bus lock, so never against a daemon).
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from handbus.handctl.tools.daemon_client import DaemonClient, add_daemon_arguments
from handbus.handctl.tools.direct_bus import add_bus_arguments, load_rig_file


def add_target_arguments(parser) -> None:
    """--rig, --direct, the bus flags, and --mqtt/--rig-id/--timeout for the daemon path."""
    add_bus_arguments(parser)
    daemon = parser.add_argument_group("through a daemon (without --direct)")
    add_daemon_arguments(daemon)


def daemon_client(args) -> DaemonClient:
    """A DaemonClient for the daemon the flags name (rig id: --rig-id, else the rig file's name)."""
    rig_id = getattr(args, "rig_id", None)
    if rig_id is None and getattr(args, "rig", None) is not None:
        rig_id = load_rig_file(args.rig).name
    return DaemonClient(getattr(args, "mqtt", None), rig=rig_id, timeout_s=getattr(args, "timeout", 5.0))


def run_async(coro) -> int:
    """asyncio.run for a command body; Ctrl-C is handctl's (exit 130)."""
    return asyncio.run(coro)


def check_output_path(path: Path, flag: str) -> Path:
    from handbus.cli_common import BadInput

    parent = path.parent if path.parent != Path("") else Path(".")
    if not parent.is_dir():
        raise BadInput(f"{flag} {path}: the directory {parent} does not exist")
    return path
