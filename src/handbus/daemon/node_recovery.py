"""Nodes that rebooted: configured again and started on ``reset``.

A node that reboots (a brown-out, a watchdog reset of its firmware, an emulator that was
restarted) comes back PRE-OPERATIONAL with its power-on object dictionary: no producer
heartbeat, no watchdog, no gains, no stream. Its boot-up heartbeat (CiA 301) says so: the
drive drivers latch a fault on it, and the daemon faults the rig for a sensor's too
(daemon.py). ``reset`` then calls ``reconfigure_rebooted``: every node whose boot-up was
seen since it was last configured, and whose heartbeat is back, is configured again (the
same ``configure()`` as at bring-up), NMT-started, and its stream restarted. A node still
silent is left for the next ``reset`` (which names it).
"""

from __future__ import annotations

import logging

from handbus.devices.cia402.ball_screw_table import BallScrewTable
from handbus.devices.cia402.servo_amp import ServoAmp
from handbus.devices.ft_board import FtBoard
from handbus.devices.tactile import TactileArray
from handbus.protocol.nmt import NmtState

log = logging.getLogger(__name__)


class RebootTracker:
    """The boot-ups each node had when it was last configured."""

    def __init__(self, rig):
        self.rig = rig
        self._configured_at: dict[str, int] = {}

    def mark_configured(self, name: str | None = None) -> None:
        for node in self.rig.spec.nodes if name is None else [self.rig.spec.node(name)]:
            self._configured_at[node.name] = self.rig.presence[node.name].boot_ups

    def rebooted(self) -> list[str]:
        """Nodes with a boot-up heartbeat since they were configured."""
        return [n.name for n in self.rig.spec.nodes
                if self.rig.presence[n.name].boot_ups > self._configured_at.get(n.name, 0)]

    async def reconfigure_rebooted(self, *, state_timeout_s: float = 2.0) -> tuple[list[str], list[str]]:
        """Configure, start and stream again every rebooted node that is back; returns
        (nodes redone, nodes that could not be: "name: why")."""
        redone, failed = [], []
        for name in self.rebooted():
            hb = self.rig.presence[name]
            if not hb.alive:
                failed.append(f"{name}: rebooted and not heard from since (heartbeat lost)")
                continue
            try:
                await self._redo(name, state_timeout_s)
            except Exception as exc:          # report it: reset refuses, and says which node
                log.warning("%s: reconfiguring after its reboot failed: %s", name, exc)
                failed.append(f"{name}: configuring it again after its reboot failed: {exc}")
                continue
            self.mark_configured(name)
            redone.append(name)
            log.info("%s: rebooted node configured again and started", name)
        return redone, failed

    async def _redo(self, name: str, state_timeout_s: float) -> None:
        rig, node = self.rig, self.rig.spec.node(name)
        drv, hb = rig.drivers[name], rig.presence[name]
        if isinstance(drv, (ServoAmp, BallScrewTable, FtBoard, TactileArray)):
            await drv.configure()       # an F/T board's also reads whether it streams (it does not)
        rig.nmt.start(node.node_id)
        await hb.wait_for_state(NmtState.OPERATIONAL, state_timeout_s)
        if isinstance(drv, FtBoard):
            await rig.start_ft_stream(node)
        elif isinstance(drv, TactileArray):
            await drv.start()
