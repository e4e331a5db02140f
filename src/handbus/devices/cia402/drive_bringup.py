"""A CiA 402 drive's bring-up over SDO (drive.py): identity and device type, supported modes,
the factor objects behind the SI scaling, heartbeat, watchdog and the host watch (0x1016),
the current limit, and the check of the default PDO mapping.

Cia402Drive takes these methods from ``_DriveBringUp``; subclasses (servo_amp.py,
ball_screw_table.py) supply ``_make_scaling`` and may extend ``_configure_more``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

from handbus.devices.cia402.units import DriveScaling
from handbus.devices.network.errors import PdoMappingError
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import modes_from_mask
from handbus.protocol.pdo import MAPPING

# the drive's logger, as before these methods had a module of their own
log = logging.getLogger("handbus.devices.cia402.drive")

#: PDO -> its mapping parameter object (CiA 301 0x1600.. RPDO, 0x1A00.. TPDO)
MAPPING_OBJECT = {"rpdo1": 0x1600, "rpdo2": 0x1601, "tpdo1": 0x1A00, "tpdo2": 0x1A01}
CIA402_PROFILE = 402


@dataclass(frozen=True)
class Identity:
    """0x1018 identity object."""

    vendor_id: int
    product_code: int
    revision: int
    serial: int

class _DriveBringUp:
    """Cia402Drive's bring-up (see the module docstring)."""

    # -- bring-up ------------------------------------------------------------------------
    async def configure(self) -> None:
        """Read identity, modes and factor objects; write heartbeat, watchdog, the consumer
        heartbeat of the host (0x1016), max current; verify the PDO mapping. Call in
        PRE_OPERATIONAL (or OPERATIONAL), before ``enable``, with the host's heartbeat running."""
        read = self.sdo.read
        device_type = await read(odi.DEVICE_TYPE)
        if device_type & 0xFFFF != CIA402_PROFILE:
            raise ConfigError(
                f"{self.name}: node {self.node_id} device type 0x{device_type:08X} is not a "
                f"CiA 402 drive: check the node id in the rig file")
        self.identity = Identity(*[await read(odi.IDENTITY, sub) for sub in (1, 2, 3, 4)])
        self._check_identity(self.identity)
        mask = await read(odi.SUPPORTED_DRIVE_MODES)
        self.supported_modes = frozenset(modes_from_mask(mask))

        f = self.factors
        f["encoder_increments"] = await read(odi.ENCODER_RESOLUTION, 1)
        f["encoder_motor_revolutions"] = await read(odi.ENCODER_RESOLUTION, 2)
        f["gear_motor_revolutions"] = await read(odi.GEAR_RATIO, 1)
        f["gear_shaft_revolutions"] = await read(odi.GEAR_RATIO, 2)
        if self.od.get(odi.FEED_CONSTANT, 1) is not None:
            f["feed_um"] = await read(odi.FEED_CONSTANT, 1)
            f["feed_shaft_revolutions"] = await read(odi.FEED_CONSTANT, 2)
        f["rated_current_ma"] = await read(odi.RATED_CURRENT)
        f["rated_torque_mnm"] = await read(odi.RATED_TORQUE)
        self.scaling = self._make_scaling(f)

        await self._check_pdo_mapping()
        # Producer heartbeat at a third of our timeout: two lost heartbeats are tolerated.
        await self.sdo.write(odi.PRODUCER_HEARTBEAT, 0, max(1, int(self.heartbeat_timeout_s * 1000 / 3)))
        await self.sdo.write(odi.WATCHDOG_MS, 0, round(self.watchdog_s * 1000))
        await self._configure_host_watch()
        await self.sdo.write(odi.MAX_CURRENT, 0, self._max_current_per_mille())
        await self._configure_more()
        self.heartbeat.start_monitoring()
        self.configured = True
        log.info("%s: configured node %d, serial %d, modes %s", self.name, self.node_id,
                 self.identity.serial, sorted(m.name for m in self.supported_modes))

    def host_watch_entry(self) -> int:
        """The 0x1016:1 value that makes the drive watch the host: producer node id in bits
        16-23, consumer time (ms) in bits 0-15 (CiA 301); 0 when it should watch nothing."""
        time_ms = round(self.consumer_heartbeat_s * 1000)
        if not self.master_node_id or time_ms <= 0:
            return 0
        if time_ms > 0xFFFF:
            raise ConfigError(f"{self.name}: consumer heartbeat time {time_ms} ms does not fit 0x1016 (at most 65535 ms)")
        return (self.master_node_id & 0xFF) << 16 | time_ms

    async def _configure_host_watch(self) -> None:
        entry = self.host_watch_entry()
        if self.od.get(odi.CONSUMER_HEARTBEAT, 1) is None:
            if entry:
                raise ConfigError(
                    f"{self.name}: {Path(self.od.source).name} has no consumer heartbeat 0x1016, so this "
                    f"drive cannot stop on its own when the host dies; set consumer_heartbeat_ms = 0 "
                    f"for node '{self.name}' in the rig file only if something else stops it")
            return
        # Written even when 0: an entry a previous host left (another node id) must not
        # stop this drive while this host is alive.
        await self.sdo.write(odi.CONSUMER_HEARTBEAT, 1, entry)

    async def release_host_watch(self) -> None:
        """Clean shutdown: the drive stops watching the host (0x1016:1 = 0) before the host's
        heartbeat ends, so a host that leaves on purpose is not reported as lost (EMCY 0x8130
        to the next host on the bus). The drives are stopped before this (Rig.close)."""
        if self.configured and self.host_watch_entry() and self.od.get(odi.CONSUMER_HEARTBEAT, 1) is not None:
            await self.sdo.write(odi.CONSUMER_HEARTBEAT, 1, 0)

    def _check_identity(self, identity: Identity) -> None:
        expected = {sub: self.od.get(odi.IDENTITY, sub) for sub in (1, 2)}
        got = {1: identity.vendor_id, 2: identity.product_code}
        for sub, entry in expected.items():
            if entry is not None and entry.default != got[sub]:
                raise ConfigError(
                    f"{self.name}: node {self.node_id} reports {entry.name} 0x{got[sub]:08X}, "
                    f"but {Path(self.od.source).name} describes 0x{entry.default:08X}: wrong node "
                    f"id or wrong EDS for this node in the rig file")

    def _make_scaling(self, factors: dict[str, int]) -> DriveScaling:
        raise NotImplementedError

    async def _configure_more(self) -> None:
        """Subclass hook, runs at the end of ``configure``."""

    def _max_current_per_mille(self) -> int:
        rated_a = self.factors["rated_current_ma"] / 1000.0
        # round down: the drive's limit must never exceed the rig's
        return math.floor(self.limits.max_current / rated_a * 1000.0 + 1e-9)

    async def _check_pdo_mapping(self) -> None:
        for pdo, expected in MAPPING.items():
            index = MAPPING_OBJECT[pdo]
            count = await self.sdo.read(index, 0)
            actual = [await self.sdo.read(index, sub) for sub in range(1, count + 1)]
            wanted = [(i << 16) | (s << 8) | bits for i, s, bits in expected]
            if actual != wanted:
                show = lambda words: ", ".join(f"0x{w:08X}" for w in words) or "nothing"  # noqa: E731
                raise PdoMappingError(
                    f"{self.name}: node {self.node_id} {pdo.upper()} mapping 0x{index:04X} is "
                    f"[{show(actual)}], handbus needs the default [{show(wanted)}] "
                    f"(docs/protocol.md): restore the drive's default PDO mapping")
