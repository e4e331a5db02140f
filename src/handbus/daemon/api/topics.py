"""The MQTT topic layout of hand-daemon's API, version 1 (docs/mqtt_api.md describes it).

One prefix per rig, so two daemons with different rig ids on one broker never see each
other's commands; the broker's ACL grants by the same prefix (config/mosquitto/):

    handbus/v1/<rig>/status               retained; the last will sets it to offline
    handbus/v1/<rig>/telemetry/<device>   decimated samples, each with seq and sample time
    handbus/v1/<rig>/events/<kind>        fault, emcy, bus_error, overrun, state, recorder, refused
    handbus/v1/<rig>/cmd/<command>        requests (MQTT v5: response topic + correlation data)
    handbus/v1/<rig>/reply/<user>/<client> where a client asks its responses to go; the
                                          broker lets only that user and client id read it

Both the daemon and the clients (handctl, tests) build topics here and nowhere else.
"""

from __future__ import annotations

import re

API_VERSION = 1
ROOT = f"handbus/v{API_VERSION}"

#: The commands the daemon answers, in the order docs/mqtt_api.md lists them.
COMMANDS = (
    "info", "arm", "disarm", "enable", "disable", "select_controller", "grasp", "release",
    "set_params", "tare", "jog", "record_start", "record_stop", "estop", "reset",
    "tactile_capture", "ft_info", "ft_capture", "ft_gains", "ft_calibration", "sim_load", "controllers",
    "sim_arm", "press", "sim_wall",
)
#: Commands that can move an axis: refused unless the rig is armed, and only accepted from
#: accounts the broker's ACL lets publish them (the viewer account cannot).
MOTION_COMMANDS = frozenset({"enable", "grasp", "release", "jog", "sim_arm", "press", "sim_wall"})

EVENT_KINDS = ("fault", "emcy", "bus_error", "overrun", "state", "recorder", "refused")
#: Commands answered when the work is done, not when it starts (a grasp settles on the
#: object, an enable walks the drive's power states...): one at a time per daemon, and a
#: client waits up to LONG_COMMAND_TIMEOUT_S for their answer, not the few seconds that show
#: whether a daemon is there at all. A table jog (to/by) is long too.
LONG_COMMANDS = frozenset({"enable", "disable", "grasp", "tare", "ft_gains", "record_start", "record_stop",
                           "sim_arm", "press", "sim_wall"})
LONG_COMMAND_TIMEOUT_S = 60.0

_RIG_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_rig_id(rig: str) -> str:
    """A rig id is one topic level: letters, digits, '_', '.', '-' (no '/', '+', '#')."""
    if not _RIG_ID.match(rig):
        raise ValueError(f"rig id '{rig}' cannot be an MQTT topic level: use letters, digits, "
                         f"'_', '.', '-' (at most 64, starting with a letter or digit)")
    return rig


def rig_root(rig: str) -> str:
    return f"{ROOT}/{check_rig_id(rig)}"


def status(rig: str) -> str:
    return f"{rig_root(rig)}/status"


def telemetry(rig: str, device: str = "+") -> str:
    return f"{rig_root(rig)}/telemetry/{device}"


def event(rig: str, kind: str = "+") -> str:
    return f"{rig_root(rig)}/events/{kind}"


def command(rig: str, name: str = "+") -> str:
    return f"{rig_root(rig)}/cmd/{name}"


def reply(rig: str, *levels: str) -> str:
    """``reply(rig, user, client_id)``: the reply topic the ACL's ``reply/%u/%c`` pattern
    lets only that client read (docs/security.md)."""
    for level in levels:
        if not level or any(c in level for c in "/+#"):
            raise ValueError(f"reply topic level {level!r} must be non-empty without '/', '+', '#'")
    return "/".join((f"{rig_root(rig)}/reply", *levels))


def is_reply_topic(rig: str, topic: object) -> bool:
    """Whether the daemon may publish a reply on ``topic`` (a request's Response Topic): a
    topic name (no wildcards, no NUL, at most 65535 bytes) under ``rig``'s ``reply/``, so a
    request can never make the daemon write its status, events, telemetry or a command."""
    prefix = f"{rig_root(rig)}/reply/"
    if not isinstance(topic, str) or not topic.startswith(prefix) or len(topic) == len(prefix):
        return False
    if "+" in topic or "#" in topic or "\0" in topic:
        return False
    try:
        return len(topic.encode("utf-8")) <= 65535
    except UnicodeEncodeError:
        return False


def command_name(rig: str, topic: str) -> str | None:
    """The command a request topic names (None if ``topic`` is not one of ``rig``'s)."""
    prefix = f"{rig_root(rig)}/cmd/"
    if not topic.startswith(prefix):
        return None
    name = topic[len(prefix):]
    return name if name and "/" not in name else None
