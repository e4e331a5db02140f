"""What to type next, in the operator's CLI syntax, for the daemon's error messages.

The daemon's refusals used to say `send enable {"device": "gripper"}`: the API's JSON form,
which a newcomer at `handctl` cannot type. Every hint names the handctl command as typed
(`handctl daemon enable device=gripper`); an MQTT client maps it back through
docs/mqtt_api.md (command name, then the NAME=VALUE pairs as the JSON object's keys).
"""

from __future__ import annotations


def cli(command: str, **params) -> str:
    """``cli("enable", device="gripper")`` -> ``handctl daemon enable device=gripper``."""
    pairs = "".join(f" {key}={value}" for key, value in params.items())
    return f"handctl daemon {command}{pairs}"
