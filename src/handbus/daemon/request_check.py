"""The checks of a request that need no rig: its payload (api/payload.py), its command name,
its schema. The daemon's main thread runs them (CommandHandlers.parse), and so does the
MQTT link's process (link_child.py), which answers a request that fails them itself: a
flood of malformed requests then never reaches the daemon's process at all.
"""

from __future__ import annotations

from handbus.daemon.api import schema
from handbus.daemon.api.payload import PayloadError
from handbus.daemon.api.topics import COMMANDS
from handbus.daemon.command_replies import _shown, error, parse_payload


def check_request(name: str, payload: bytes) -> tuple[dict | None, dict | None]:
    """``(params, None)``, or ``(None, the error reply)``."""
    try:
        params = parse_payload(payload)
    except PayloadError as exc:
        return None, error("bad_json", f"the payload of {_shown(name)} is refused: {exc}; send a JSON object "
                           f"such as {{}} or {{\"axis\": \"gripper\", \"velocity\": 2.0}}; nothing done")
    if name not in COMMANDS:
        return None, error("unknown_command", f"no command '{_shown(name)}'; the commands are: "
                           f"{', '.join(COMMANDS)}")
    try:
        schema.check_params(name, params)
    except schema.SchemaError as exc:
        return None, error("bad_params", f"{name}: {exc}; nothing done")
    return params, None
