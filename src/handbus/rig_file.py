"""Rig description: one TOML file says what is on the bus, read by the host, the daemon,
the CLI tools and the emulator alike (see rigs/reference.toml for an annotated example).

This module only parses and validates; building drivers (handbus.devices.rig) or emulated nodes
(handbus.firmware_sim.runner) from it happens in the layers that own them. Every mistake gets a
ConfigError naming the file, the node and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from handbus.errors import ConfigError
from handbus.rig_gripper import GripperSpec, parse_gripper
from handbus.rig_hand import HandSpec, parse_hand
from handbus.protocol.cob_id import MAX_CANOPEN_NODE_ID, MAX_CUSTOM_NODE_ID
from handbus.rig_schema import (CLOCK_KEYS, LIMIT_KEYS, MASTER_KEYS, NODE_KEYS, NODE_SIM_KEYS, REQUIRED_LIMITS,
                                RIG_KEYS, SIM_KEYS, TOP_KEYS, check_keys)

#: Node kinds a rig may contain -> whether they are CiA 402 drives (ids 1..127) or custom (1..31).
NODE_KINDS = {
    "servo_amp": "cia402",
    "ball_screw_table": "cia402",
    "ft_board": "custom",
    "tactile_array": "custom",
}
CLOCK_MODES = ("lock-step", "free-running")

# Every key a rig file may hold, and the one message for a typo (file, table, key, the
# nearest known key): handbus.rig_schema. [bus] is checked by handbus.bus.config.
#: A drive's RPDO/SYNC watchdog 0x2000 when the rig file does not say (ms): on by default, so
#: a drive whose host stops sending SYNC and RPDOs stops by itself (0 turns it off).
DEFAULT_WATCHDOG_MS = 500
#: How many of the host's heartbeat periods a drive waits for the next one before it stops
#: (its consumer heartbeat time 0x1016, when the rig file does not say): three heartbeats
#: may be lost or late, and 4 x 20 ms stays within the 100 ms a stop on host loss may take.
CONSUMER_HEARTBEAT_PERIODS = 4


@dataclass(frozen=True)
class NodeSpec:
    name: str
    kind: str
    node_id: int
    serial: int | None = None
    heartbeat_ms: int = 50
    heartbeat_timeout_s: float = 0.5
    watchdog_ms: int = DEFAULT_WATCHDOG_MS
    #: Drives: how long (ms) the drive waits for the host's heartbeat before it reacts
    #: (0x1016 consumer time; 0x6007 says how, default quick stop). 0: it does not watch the
    #: host. The parser fills in CONSUMER_HEARTBEAT_PERIODS x [master] heartbeat_ms.
    consumer_heartbeat_ms: int = 0
    rate_hz: int = 1000
    sync: bool = True           # F/T: sample on SYNC when the host produces it (Rig.produces_sync), else stream at rate_hz
    limits: dict[str, float] = field(default_factory=dict)
    sim: dict[str, Any] = field(default_factory=dict)
    eds: str | None = None
    calibration: Path | None = None   # explicit calibration file (else found by serial)
    # What the node is to the controllers (handbus.controllers.catalog.roles: "gripper",
    # "finger_ft", ...): the catalog's controllers bind their devices by role, not by name.
    role: str | None = None

    @property
    def is_drive(self) -> bool:
        return NODE_KINDS[self.kind] == "cia402"


@dataclass(frozen=True)
class MasterSpec:
    """The host as a CANopen node: the NMT master produces a heartbeat too (0x700 + node_id),
    which every drive watches (its 0x1016), so the drives stop when the host dies."""

    node_id: int = 127
    heartbeat_ms: int = 20      # 0: the host sends no heartbeat (and the drives watch nothing)


@dataclass(frozen=True)
class ClockSpec:
    mode: str = "lock-step"
    period_s: float = 0.001


@dataclass(frozen=True)
class SimSpec:
    model: str = "reference_rig.xml"
    physics_dt: float = 0.0005
    seed: int = 0
    object_mass: float = 0.2
    object_friction: float = 0.4


@dataclass(frozen=True)
class RigSpec:
    name: str
    source: Path
    bus: dict[str, Any]
    clock: ClockSpec
    sim: SimSpec
    nodes: tuple[NodeSpec, ...]
    calibration_dir: Path
    description: str = ""
    master: MasterSpec = MasterSpec()
    hand: HandSpec | None = None          # [hand]: a multi-finger hand's geometry (rig_hand.py)
    gripper: GripperSpec | None = None    # [gripper]: a two-finger gripper's drive train (rig_gripper.py)

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise ConfigError(f"{self.source}: rig has no node named '{name}' (nodes: {', '.join(n.name for n in self.nodes)})")

    def nodes_of(self, kind: str) -> list[NodeSpec]:
        return [n for n in self.nodes if n.kind == kind]

    def model_path(self, packaged_dir: Path | None = None) -> Path:
        """The MJCF file: a path relative to the rig file, else one in ``packaged_dir``."""
        candidate = (self.source.parent / self.sim.model).resolve()
        if candidate.is_file():
            return candidate
        if packaged_dir is not None and (Path(packaged_dir) / self.sim.model).is_file():
            return Path(packaged_dir) / self.sim.model
        raise ConfigError(f"{self.source}: [sim] model '{self.sim.model}' not found (looked at {candidate}"
                          + (f" and {packaged_dir}" if packaged_dir else "") + ")")

    def with_bus(self, **overrides: Any) -> "RigSpec":
        """A copy with [bus] keys replaced (CLI flags win over the file); None values are ignored."""
        bus = dict(self.bus)
        for key, value in overrides.items():
            if value is not None:
                bus[key] = value
        return replace(self, bus=bus)

    def with_comm_timeouts(self, *, heartbeat_timeout_s: float, watchdog_ms: int,
                           consumer_heartbeat_ms: int | None = None) -> "RigSpec":
        """A copy whose heartbeat consumers and drive watchdogs allow at least these (the
        drives' consumer time for the host's heartbeat at least ``consumer_heartbeat_ms``,
        by default ``watchdog_ms``). For a host and an emulator sharing one machine (or one
        interpreter), where a scheduling stall is not a lost node; never for a rig file
        describing real hardware. A disabled watchdog or consumer (0) stays disabled."""
        consumer_min = watchdog_ms if consumer_heartbeat_ms is None else consumer_heartbeat_ms

        def at_least(value: int, minimum: int) -> int:
            return 0 if value == 0 else max(value, int(minimum))
        nodes = tuple(replace(
            n, heartbeat_timeout_s=max(n.heartbeat_timeout_s, heartbeat_timeout_s),
            watchdog_ms=at_least(n.watchdog_ms, watchdog_ms),
            consumer_heartbeat_ms=at_least(n.consumer_heartbeat_ms, consumer_min))
            for n in self.nodes)
        return replace(self, nodes=nodes)

    def with_clock(self, mode: str | None = None, period_s: float | None = None) -> "RigSpec":
        clock = ClockSpec(mode or self.clock.mode, period_s or self.clock.period_s)
        _check_clock(clock, self.source)
        return replace(self, clock=clock)


def _number(value: Any, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{where} must be > 0, got {value!r}")
    return float(value)


def _integer(value: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{where} must be an integer {lo}..{hi}, got {value!r}")
    return value


def _check_clock(clock: ClockSpec, source: Path) -> None:
    if clock.mode not in CLOCK_MODES:
        raise ConfigError(f"{source}: [clock] mode must be one of {', '.join(CLOCK_MODES)}, got '{clock.mode}'")
    _number(clock.period_s, f"{source}: [clock] period_s", positive=True)


def _node(raw: Any, i: int, source: Path, master: MasterSpec) -> NodeSpec:
    where = f"{source}: [[nodes]] #{i + 1}"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where} must be a table")
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}: 'name' is required (a non-empty string)")
    where = f"{source}: node '{name}'"
    check_keys(raw, where, "[[nodes]]", NODE_KEYS)
    kind = raw.get("kind")
    if kind not in NODE_KINDS:
        raise ConfigError(f"{where}: unknown node kind {kind!r}; known kinds: {', '.join(NODE_KINDS)}")
    limit = MAX_CANOPEN_NODE_ID if NODE_KINDS[kind] == "cia402" else MAX_CUSTOM_NODE_ID
    if "node_id" not in raw:
        raise ConfigError(f"{where}: 'node_id' is required")
    node_id = _integer(raw["node_id"], f"{where}: node_id", 1, limit)
    serial = raw.get("serial")
    if serial is not None:
        serial = _integer(serial, f"{where}: serial", 0, 2**32 - 1)
    if kind == "ft_board" and serial is None and "calibration" not in raw:
        raise ConfigError(f"{where}: an ft_board needs 'serial' (its calibration is found by serial) or 'calibration' (a file)")
    limits = _limits(raw.get("limits", {}), kind, where)
    sim = raw.get("sim", {})
    if not isinstance(sim, dict):
        raise ConfigError(f"{where}: sim must be a table")
    check_keys(sim, where, f"sim ({kind})", NODE_SIM_KEYS[kind])
    calibration = raw.get("calibration")
    if "consumer_heartbeat_ms" in raw and NODE_KINDS[kind] != "cia402":
        raise ConfigError(f"{where}: consumer_heartbeat_ms is for drives (0x1016); a {kind} does not watch the host")
    consumer_default = CONSUMER_HEARTBEAT_PERIODS * master.heartbeat_ms if NODE_KINDS[kind] == "cia402" else 0
    consumer_ms = _integer(raw.get("consumer_heartbeat_ms", min(consumer_default, 65535)),
                           f"{where}: consumer_heartbeat_ms", 0, 65535)
    if consumer_ms and not master.heartbeat_ms:
        raise ConfigError(f"{where}: consumer_heartbeat_ms = {consumer_ms} but [master] heartbeat_ms = 0 "
                          "(the host sends no heartbeat to watch): set one of them")
    if consumer_ms and consumer_ms <= master.heartbeat_ms:
        raise ConfigError(f"{where}: consumer_heartbeat_ms {consumer_ms} must be longer than [master] "
                          f"heartbeat_ms {master.heartbeat_ms} (CiA 301: else every heartbeat is late)")
    role = raw.get("role")
    if role is not None and (not isinstance(role, str) or not role.isidentifier()):
        raise ConfigError(f"{where}: role must be a name such as \"finger_ft\", got {role!r}")
    return NodeSpec(
        name=name, kind=kind, node_id=node_id, serial=serial,
        heartbeat_ms=_integer(raw.get("heartbeat_ms", 50), f"{where}: heartbeat_ms", 0, 65535),
        heartbeat_timeout_s=_number(raw.get("heartbeat_timeout_s", 0.5), f"{where}: heartbeat_timeout_s", positive=True),
        watchdog_ms=_integer(raw.get("watchdog_ms", DEFAULT_WATCHDOG_MS if NODE_KINDS[kind] == "cia402" else 0),
                             f"{where}: watchdog_ms", 0, 65535),
        consumer_heartbeat_ms=consumer_ms,
        rate_hz=_integer(raw.get("rate_hz", 1000), f"{where}: rate_hz", 1, 2000),
        sync=bool(raw.get("sync", True)), limits=limits, sim=dict(sim), eds=raw.get("eds"),
        calibration=None if calibration is None else (source.parent / str(calibration)),
        role=role,
    )


def _limits(limits: Any, kind: str, where: str) -> dict[str, float]:
    """A node's limits: only the keys its kind knows, the required ones present, finite numbers."""
    if not isinstance(limits, dict):
        raise ConfigError(f"{where}: limits must be a table")
    known = LIMIT_KEYS[kind]
    check_keys(limits, where, f"limits ({kind})", known)
    missing = [k for k in REQUIRED_LIMITS[kind] if k not in limits]
    if missing:
        need = ", ".join(f"{k} ({known[k]})" for k in missing)
        raise ConfigError(f"{where}: limits: a {kind} needs {need}")
    return {k: _number(v, f"{where}: limits.{k}", positive=k not in ("min_position", "max_position"))
            for k, v in limits.items()}


def _table(data: dict[str, Any], name: str, known: set[str], source: Path) -> dict[str, Any]:
    """A copy of the optional table ``[name]``, refusing keys it does not know."""
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{name}] must be a table, got {table!r}")
    check_keys(table, str(source), f"[{name}]", known)
    return dict(table)


def parse_rig(data: dict[str, Any], source: Path) -> RigSpec:
    check_keys(data, str(source), "top level", TOP_KEYS)
    rig = _table(data, "rig", RIG_KEYS, source)
    bus = data.get("bus")
    if not isinstance(bus, dict):
        raise ConfigError(f"{source}: a [bus] table is required (interface, channel, bitrate)")
    clock_raw = _table(data, "clock", CLOCK_KEYS, source)
    clock = ClockSpec(mode=clock_raw.get("mode", "lock-step"), period_s=clock_raw.get("period_s", 0.001))
    _check_clock(clock, source)
    sim_raw = _table(data, "sim", SIM_KEYS, source)
    sim = SimSpec(
        model=str(sim_raw.pop("model", "reference_rig.xml")),
        physics_dt=_number(sim_raw.pop("physics_dt", 0.0005), f"{source}: [sim] physics_dt", positive=True),
        seed=_integer(sim_raw.pop("seed", 0), f"{source}: [sim] seed", 0, 2**63 - 1),
        object_mass=_number(sim_raw.pop("object_mass", 0.2), f"{source}: [sim] object_mass", positive=True),
        object_friction=_number(sim_raw.pop("object_friction", 0.4), f"{source}: [sim] object_friction", positive=True),
    )
    steps = clock.period_s / sim.physics_dt
    if round(steps) < 1 or abs(steps - round(steps)) > 1e-6:
        raise ConfigError(f"{source}: [clock] period_s {clock.period_s} s is not a whole number of "
                          f"[sim] physics_dt {sim.physics_dt} s steps (the lock-step world advances whole steps)")
    master_raw = _table(data, "master", MASTER_KEYS, source)
    master = MasterSpec(
        node_id=_integer(master_raw.get("node_id", MasterSpec.node_id), f"{source}: [master] node_id",
                         1, MAX_CANOPEN_NODE_ID),
        heartbeat_ms=_integer(master_raw.get("heartbeat_ms", MasterSpec.heartbeat_ms),
                              f"{source}: [master] heartbeat_ms", 0, 65535))
    nodes_raw = data.get("nodes")
    if not isinstance(nodes_raw, list) or not nodes_raw:
        raise ConfigError(f"{source}: the rig has no [[nodes]]")
    nodes = tuple(_node(raw, i, source, master) for i, raw in enumerate(nodes_raw))
    seen_ids: dict[int, str] = {master.node_id: "[master]"}
    seen_names: set[str] = set()
    for n in nodes:
        if n.name in seen_names:
            raise ConfigError(f"{source}: duplicate node name '{n.name}'")
        seen_names.add(n.name)
        # Heartbeats (0x700 + id) are shared by all kinds, so ids are unique across kinds.
        if n.node_id == master.node_id:
            raise ConfigError(f"{source}: node '{n.name}' has node id {n.node_id}, the host's own ([master] node_id, "
                              "its heartbeat 0x700 + id): give one of them another id")
        if n.node_id in seen_ids:
            raise ConfigError(f"{source}: duplicate node id {n.node_id}: '{seen_ids[n.node_id]}' and '{n.name}'")
        seen_ids[n.node_id] = n.name
    hand = parse_hand(data.get("hand"), source, {n.name for n in nodes if n.kind == "servo_amp"})
    return RigSpec(
        name=str(rig.get("name", source.stem)), source=source, bus=dict(bus), clock=clock, sim=sim, nodes=nodes,
        calibration_dir=(source.parent / str(rig.get("calibration_dir", "calibration"))).resolve(),
        description=str(rig.get("description", "")), master=master, hand=hand,
        gripper=parse_gripper(data.get("gripper"), source),
    )


def load_rig(path: str | Path | None = None) -> RigSpec:
    """Load a rig file, or a packaged rig by name (``"reference"``; ``None``: the default rig)."""
    from handbus.rig_catalog import packaged_rigs, resolve_rig   # rig_catalog imports errors only
    path = resolve_rig(path).resolve()
    if not path.is_file():
        raise ConfigError(f"rig file not found: {path} (packaged rigs by name: "
                          f"{', '.join(packaged_rigs())}, e.g. --rig reference)")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return parse_rig(data, path)
