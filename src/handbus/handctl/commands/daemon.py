"""handctl daemon: send one command to a running hand-daemon and print its answer.

    handctl daemon status                       # the retained status (state, controller, ...)
    handctl daemon arm                          # ready -> armed: motion commands are accepted
    handctl daemon grasp force=2.0              # close on the object and hold 2 N
    handctl daemon release
    handctl daemon set_params kp=0.05 ki=2.0
    handctl daemon estop                        # always accepted; `reset` to leave it
    handctl daemon reset
    handctl daemon info --json                  # the whole answer as JSON

Parameters are NAME=VALUE (numbers, true/false, or text); the commands and their
parameters are in docs/mqtt_api.md. The answer is printed; a refusal prints the daemon's
error (what is wrong and what to do) and exits 1. No daemon answering exits 1 with what to
check (--mqtt, HANDBUS_MQTT_URL, --rig-id).
"""

from __future__ import annotations

import argparse
import json

from handbus.daemon.api import topics
from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput

NAME = "daemon"
HELP = "send a command to a running hand-daemon (arm, grasp, estop, reset, ...) and print the answer"
ORDER = 25


def add_arguments(p: argparse.ArgumentParser) -> None:
    from handbus.handctl.tools.daemon_client import add_daemon_arguments

    p.add_argument("command", metavar="COMMAND", help=f"status, or one of: {', '.join(topics.COMMANDS)}")
    p.add_argument("params", nargs="*", metavar="NAME=VALUE", help="the command's parameters")
    p.add_argument("--json", action="store_true", help="print the answer as JSON")
    add_daemon_arguments(p)


def _value(text: str):
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_params(pairs: list[str]) -> dict:
    params: dict = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise BadInput(f"parameter '{pair}': write NAME=VALUE (e.g. force=2.0)")
        if name in params:
            raise BadInput(f"parameter '{name}' given twice")
        params[name] = _value(value)
    return params


def run(args) -> int:
    from handbus.handctl.tools.cli_support import run_async
    from handbus.handctl.tools.daemon_client import DaemonClient

    if args.command != "status" and args.command not in topics.COMMANDS:
        raise BadInput(f"unknown command '{args.command}'; known: status, {', '.join(topics.COMMANDS)}")
    params = parse_params(args.params)
    if args.command == "status" and params:
        raise BadInput("status takes no parameters")

    async def talk() -> dict:
        async with DaemonClient(args.mqtt, rig=args.rig_id, timeout_s=args.timeout) as daemon:
            if args.command == "status":
                return await daemon.status()
            return await daemon.request(args.command, params)

    result = run_async(talk())
    if args.json:
        print(json.dumps(result, indent=1))
    elif isinstance(result, dict):
        for key, value in result.items():
            shown = json.dumps(value) if isinstance(value, (dict, list)) else value
            print(f"{key}: {shown}")
    else:
        print(result)
    return EXIT_PASSED if result is not None else EXIT_FAILED
