"""The rig under test: host drivers and the emulated rig on one python-can ``virtual`` channel.

Everything an experiment measures goes through the drivers (``handbus.devices.rig.Rig``) and CAN
frames; the emulator's NodeHost runs its own threads in this process, lock-step: each
``await rig.step()`` is one SYNC, one control period of simulated time. The MuJoCo world is
exposed too, for ground truth the drivers cannot see (object slip) and for the drive-train
constants (``World.grasp_geometry()``): this package is test tooling, not a controller.
"""

from __future__ import annotations

import contextlib
import dataclasses
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import AsyncIterator

import can

from handbus.devices.rig import Rig
from handbus.firmware_sim.assembly import DEFAULT_TORQUE_CONSTANT, build_emulated_rig, build_world
from handbus.firmware_sim.runner import NodeHost
from handbus.firmware_sim.world import World
from handbus.errors import ConfigError
from handbus.protocol.cia402 import Mode
from handbus.rig_file import RigSpec, load_rig
from handbus.rig_catalog import packaged_rig

#: The reference rig file of the repository (rigs/reference.toml next to src/).
REFERENCE_RIG = packaged_rig("reference")
#: Samples averaged by each F/T board's tare (unloaded, fingers open).
TARE_SAMPLES = 100


@dataclass
class Session:
    """One brought-up rig: the host side (``rig``), the emulator (``host``) and its world."""

    spec: RigSpec
    rig: Rig
    host: NodeHost
    world: World

    @property
    def period_s(self) -> float:
        return self.rig.period_s

    @property
    def time(self) -> float:
        """Simulated time (s) of the state the drivers last reported (frozen between SYNCs)."""
        return self.world.time

    async def prepare(self, *, gripper_mode: Mode | None = Mode.CYCLIC_SYNC_VELOCITY) -> None:
        """Home the table where it stands, tare both F/T boards with the fingers open (no
        contact), baseline the tactile arrays and enable the gripper in ``gripper_mode``."""
        rig = self.rig
        async with rig.ticking():
            table = rig.table()
            await table.enable(Mode.HOMING)
            await table.home(method=35)
            await table.enable(Mode.PROFILE_POSITION)
            for node in self.spec.nodes_of("ft_board"):
                await rig.ft(node.name).tare(TARE_SAMPLES, progress=False)
            if gripper_mode is not None:
                await rig.servo().enable(gripper_mode)


def lock_step_virtual(spec: RigSpec, channel: str, period_s: float | None = None) -> RigSpec:
    """The rig file's rig on a private virtual channel, lock-step at its own period or at
    ``period_s`` (the virtual channel has no bit rate, so the bus budget behind the rig
    file's period does not bind here), with the gripper's torque constant in the host's
    limits: cyclic synchronous torque needs a torque limit, and the reference rig file gives
    the constant only in the emulator's [sim] table."""
    spec = spec.with_bus(interface="virtual", channel=channel, options={}).with_clock("lock-step", period_s)
    nodes = []
    for node in spec.nodes:
        if node.kind == "servo_amp" and "torque_constant" not in node.limits:
            kt = float(node.sim.get("torque_constant", DEFAULT_TORQUE_CONSTANT))
            node = dataclasses.replace(node, limits={**node.limits, "torque_constant": kt})
        nodes.append(node)
    return dataclasses.replace(spec, nodes=tuple(nodes))


@contextlib.asynccontextmanager
async def emulated_rig(rig_path: Path | str | None = None, *, period_s: float | None = None,
                       object_mass: float | None = None,
                       object_friction: float | None = None) -> AsyncIterator[Session]:
    """Build the emulated rig of ``rig_path`` (default: the reference rig), open the host rig on
    the same virtual channel, bring it up, yield the session, and tear both down. ``period_s``
    overrides the rig file's SYNC period; the object's mass and friction the rig file's [sim]."""
    path = Path(rig_path) if rig_path is not None else REFERENCE_RIG
    if not path.is_file():
        raise ConfigError(f"rig file not found: {path} (pass --rig with the path of a rig TOML file)")
    channel = f"rig-validation-{uuid.uuid4()}"
    spec = lock_step_virtual(load_rig(path), channel, period_s)
    world = build_world(spec, object_mass=object_mass, object_friction=object_friction)
    host = build_emulated_rig(spec, bus=can.Bus(interface="virtual", channel=channel), world=world)
    host.start()
    host_bus = None
    try:
        host_bus = can.Bus(interface="virtual", channel=channel)
        rig = await Rig.open(spec, bus=host_bus)
        try:
            await rig.bring_up(presence_timeout_s=10.0)
            yield Session(spec, rig, host, world)
        finally:
            await rig.close()
    finally:
        if host_bus is not None:
            host_bus.shutdown()
        host.stop()
        host.bus.shutdown()
