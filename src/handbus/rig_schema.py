"""What a rig file may contain, key by key, and the one message for a key it may not.

Every tool (hand-sim, hand-demo, hand-daemon, handctl, the experiments) reads the rig file
through handbus.rig_file.load_rig, which checks it against these sets before anything
starts: a typo is refused with the file, the table, the key and the nearest known key,
instead of surfacing later (or never) in whichever layer happens to read that key.
"""

from __future__ import annotations

import difflib
from typing import Iterable

from handbus.errors import ConfigError

TOP_KEYS = frozenset({"rig", "bus", "clock", "sim", "master", "nodes", "hand", "gripper"})
RIG_KEYS = frozenset({"name", "description", "calibration_dir"})
CLOCK_KEYS = frozenset({"mode", "period_s"})
SIM_KEYS = frozenset({"model", "physics_dt", "seed", "object_mass", "object_friction"})
MASTER_KEYS = frozenset({"node_id", "heartbeat_ms"})
NODE_KEYS = frozenset({"name", "kind", "node_id", "serial", "heartbeat_ms", "heartbeat_timeout_s", "watchdog_ms",
                       "consumer_heartbeat_ms", "rate_hz", "sync", "limits", "sim", "eds", "calibration", "role"})

#: A node's `limits` table by kind: key -> unit, and the keys a node of that kind must give.
#: The drivers (handbus.devices.cia402.limits) enforce them on the host side.
LIMIT_KEYS: dict[str, dict[str, str]] = {
    "servo_amp": {"max_velocity": "rad/s", "max_current": "A", "max_torque": "N*m", "torque_constant": "N*m/A"},
    "ball_screw_table": {"min_position": "m", "max_position": "m", "max_velocity": "m/s",
                         "max_acceleration": "m/s^2", "max_current": "A"},
    "ft_board": {},
    "tactile_array": {},
}
REQUIRED_LIMITS: dict[str, tuple[str, ...]] = {
    "servo_amp": ("max_velocity", "max_current"),
    "ball_screw_table": ("min_position", "max_position"),
    "ft_board": (),
    "tactile_array": (),
}

#: A node's `sim` table by kind (read by the emulator only, checked for every tool).
NODE_SIM_KEYS: dict[str, frozenset[str]] = {
    "servo_amp": frozenset({"joint", "torque_constant", "reduction"}),
    "ball_screw_table": frozenset({"joint"}),
    "ft_board": frozenset({"site", "noise_counts"}),
    "tactile_array": frozenset({"pad", "noise_pa", "pressure_lsb_pa"}),
}


def nearest(key: str, known: Iterable[str]) -> str | None:
    """The known key closest to ``key`` (difflib), or None if none is close."""
    known = sorted(known)
    match = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if match:
        return match[0]
    # A shortened key (`noise` for `noise_counts`) scores low with difflib but is plain to a reader.
    prefixed = [k for k in known if k.startswith(key) or key.startswith(k)]
    return prefixed[0] if len(prefixed) == 1 else None


def unknown_key_message(where: str, table: str, key: str, known: Iterable[str]) -> str:
    """``where: table: unknown key 'k' (did you mean 'x'?); known: a, b, c``."""
    known = sorted(known)
    guess = nearest(key, known)
    hint = f" (did you mean '{guess}'?)" if guess else ""
    listed = ", ".join(known) if known else "none (this table must be empty)"
    return f"{where}: {table}: unknown key '{key}'{hint}; known: {listed}"


def check_keys(table_data: dict, where: str, table: str, known: Iterable[str]) -> None:
    """Refuse the first key of ``table_data`` not in ``known`` (sorted, so the message is stable)."""
    known = set(known)
    for key in sorted(set(table_data) - known, key=str):
        raise ConfigError(unknown_key_message(where, table, str(key), known))
