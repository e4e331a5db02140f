"""Rig: the host side of a whole rig, built from a rig file.

Opens the bus and its frame pump, creates one driver per node, brings the nodes up in
order (presence by heartbeat, configuration by SDO/commands, NMT start, streams on), owns
the SYNC producer and the host's own heartbeat ([master] in the rig file, which every drive
watches through its 0x1016, so the drives stop when the host dies), and exposes the typed
drivers. Nothing above the rig sees a frame.

Lock-step: ``await rig.step()`` sends one SYNC and returns when every drive's TPDO2 for
it arrived (the emulator answers tactile, F/T, TPDO1, TPDO2 in that order, so all inputs
of the cycle are in). While something waits on the drives (enabling, homing, a table
move), ``async with rig.ticking():`` keeps stepping in the background.
Free-running: ``rig.start_sync()`` sends SYNC every period from a paced task.
The SYNC half (step, ticking, the free-running producer, the cycle's answers) is
handbus.devices.rig_cycle.RigCycle, which Rig inherits.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time

import can

from handbus.bus import BusConfig, FramePump, open_bus
from handbus.errors import ConfigError, HandbusError
from handbus.protocol.nmt import NmtState
from handbus.rig_file import NodeSpec, RigSpec
from handbus.devices.cia402.ball_screw_table import BallScrewTable
from handbus.devices.cia402.limits import DriveLimits, TableLimits
from handbus.devices.cia402.servo_amp import ServoAmp
from handbus.devices.ft_board import FtBoard
from handbus.devices.network.errors import DuplicateNodeId
from handbus.devices.network.heartbeat import HeartbeatConsumer
from handbus.devices.network.heartbeat_producer import HeartbeatProducer
from handbus.devices.network.nmt import NmtMaster
from handbus.devices.rig_cycle import RigCycle, RigError, SyncStats
from handbus.devices.tactile import TactileArray

__all__ = ["Rig", "RigError", "SyncStats"]

log = logging.getLogger(__name__)

#: After configuration, how long a second node with the same id is given to repeat the last
#: answer (an emulator answers within 1-2 ms; a loaded machine is slower).
DOUBLE_ANSWER_GRACE_S = 0.05


def _describe(node: NodeSpec) -> str:
    return f"{node.name} ({node.kind}, node {node.node_id})"


def _drive_limits(node: NodeSpec) -> DriveLimits:
    lim = dict(node.limits)
    try:
        return DriveLimits(max_velocity=lim.pop("max_velocity"), max_current=lim.pop("max_current"),
                           max_torque=lim.pop("max_torque", None), torque_constant=lim.pop("torque_constant", None))
    except KeyError as exc:
        raise ConfigError(f"node '{node.name}': limits need {exc.args[0]} (servo_amp: max_velocity rad/s, max_current A)") from None
    finally:
        if lim:
            raise ConfigError(f"node '{node.name}': unknown limit(s) {', '.join(lim)}")


def _table_limits(node: NodeSpec) -> TableLimits:
    lim = dict(node.limits)
    known = {"min_position": None, "max_position": None, "max_velocity": 1.0, "max_acceleration": 5.0, "max_current": 4.0}
    unknown = set(lim) - set(known)
    if unknown:
        raise ConfigError(f"node '{node.name}': unknown limit(s) {', '.join(sorted(unknown))}")
    for key in ("min_position", "max_position"):
        if key not in lim:
            raise ConfigError(f"node '{node.name}': limits need {key} (m)")
    return TableLimits(**{k: lim.get(k, default) for k, default in known.items()})


class Rig(RigCycle):
    def __init__(self, spec: RigSpec, pump: FramePump, *, owns_pump: bool = True):
        self.spec = spec
        self.pump = pump
        self._owns_pump = owns_pump
        self.lock_step = spec.clock.mode == "lock-step"
        #: Whoever holds this rig sends a SYNC every period: always in lock-step (step() is
        #: the tick); free-running when the holder says so before bring_up (hand-daemon's
        #: loop, handctl's direct rig, recording). Then a board with `sync = true` samples on
        #: SYNC (ft_samples_on_sync) instead of streaming at its own rate_hz: one sample per
        #: cycle, as the bus budget (rig_budget) counts it.
        self.produces_sync = self.lock_step
        self.period_s = spec.clock.period_s
        self.nmt = NmtMaster(pump)
        master = spec.master
        self.host_heartbeat = (HeartbeatProducer(pump, master.node_id, master.heartbeat_ms / 1000.0)
                          if master.heartbeat_ms else None)
        self.drivers: dict[str, object] = {}
        self.presence: dict[str, HeartbeatConsumer] = {}
        self._init_cycle()
        for node in spec.nodes:
            self._add(node)

    # -- construction --------------------------------------------------------------------
    @classmethod
    async def open(cls, spec: RigSpec, *, bus: can.BusABC | None = None, bus_config: BusConfig | None = None) -> "Rig":
        """Open the rig's bus (or use ``bus``), start the pump, create the drivers (no traffic yet)."""
        # The rig file's [bus], completed from python-can's own config (CAN_INTERFACE,
        # CAN_CHANNEL, ~/.canrc) for whatever the file leaves out.
        cfg = bus_config or BusConfig.resolve(spec.bus, source=str(spec.source))
        owns_bus = bus is None
        bus = bus or open_bus(cfg)
        pump = FramePump(bus, bitrate=cfg.bitrate, owns_bus=owns_bus)
        pump.start()
        try:
            return cls(spec, pump)
        except Exception:
            await pump.stop()
            raise

    def _add(self, node: NodeSpec) -> None:
        pump = self.pump
        # the drives watch the host's heartbeat (0x1016) when it sends one
        host_watch = {"master_node_id": self.spec.master.node_id,
                      "consumer_heartbeat_s": node.consumer_heartbeat_ms / 1000.0 if self.host_heartbeat else 0.0}
        if node.kind == "servo_amp":
            drv = ServoAmp(pump, node.node_id, name=node.name, limits=_drive_limits(node),
                           heartbeat_timeout_s=node.heartbeat_timeout_s, watchdog_s=node.watchdog_ms / 1000.0,
                           **host_watch, **({"eds": node.eds} if node.eds else {}))
            drv.add_feedback_listener(lambda *_a, n=node.name: self._on_cycle(n))
            self.presence[node.name] = drv.heartbeat
        elif node.kind == "ball_screw_table":
            drv = BallScrewTable(pump, node.node_id, name=node.name, limits=_table_limits(node),
                                 heartbeat_timeout_s=node.heartbeat_timeout_s, watchdog_s=node.watchdog_ms / 1000.0,
                                 **host_watch, **({"eds": node.eds} if node.eds else {}))
            drv.add_feedback_listener(lambda *_a, n=node.name: self._on_cycle(n))
            self.presence[node.name] = drv.heartbeat
        elif node.kind == "ft_board":
            cal = None
            if node.calibration is not None:
                from handbus.ft_calibration import load_calibration
                cal = load_calibration(node.calibration)
            drv = FtBoard(pump, node.node_id, name=node.name, calibration=cal, calibration_dir=self.spec.calibration_dir)
            drv.add_listener(lambda _sample, n=node.name: self._on_sample(n), valid_only=False)
            self.presence[node.name] = HeartbeatConsumer(pump, node.node_id, name=node.name, timeout_s=node.heartbeat_timeout_s)
        elif node.kind == "tactile_array":
            drv = TactileArray(pump, node.node_id, name=node.name)
            self.presence[node.name] = HeartbeatConsumer(pump, node.node_id, name=node.name, timeout_s=node.heartbeat_timeout_s)
        else:  # the rig file parser already refused unknown kinds
            raise ConfigError(f"node '{node.name}': no driver for kind '{node.kind}'")
        self.drivers[node.name] = drv

    # -- typed access --------------------------------------------------------------------
    def _one(self, kind: str, name: str | None, cls):
        if name is not None:
            drv = self.drivers.get(name)
            if not isinstance(drv, cls):
                raise RigError(f"rig '{self.spec.name}' has no {kind} named '{name}' "
                               f"({kind}s: {', '.join(n.name for n in self.spec.nodes_of(kind)) or 'none'})")
            return drv
        nodes = self.spec.nodes_of(kind)
        if len(nodes) != 1:
            raise RigError(f"rig '{self.spec.name}' has {len(nodes)} {kind} nodes: name the one you mean")
        return self.drivers[nodes[0].name]

    def servo(self, name: str | None = None) -> ServoAmp:
        return self._one("servo_amp", name, ServoAmp)

    def table(self, name: str | None = None) -> BallScrewTable:
        return self._one("ball_screw_table", name, BallScrewTable)

    def ft(self, name: str) -> FtBoard:
        return self._one("ft_board", name, FtBoard)

    def tactile(self, name: str) -> TactileArray:
        return self._one("tactile_array", name, TactileArray)

    @property
    def ft_boards(self) -> list:
        return [d for d in self.drivers.values() if isinstance(d, FtBoard)]

    @property
    def drives(self) -> list:
        return [d for d in self.drivers.values() if isinstance(d, (ServoAmp, BallScrewTable))]

    # -- bring-up ------------------------------------------------------------------------
    async def wait_for_nodes(self, timeout_s: float = 3.0) -> None:
        """Wait until every node of the rig file has sent a heartbeat; name the missing ones."""
        for hb in self.presence.values():
            hb.start_monitoring()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(hb.state is not None for hb in self.presence.values()):
                return
            await asyncio.sleep(0.01)
        missing = [_describe(n) for n in self.spec.nodes if self.presence[n.name].state is None]
        heard = [n.name for n in self.spec.nodes if self.presence[n.name].state is not None]
        raise RigError(f"rig '{self.spec.name}': no heartbeat within {timeout_s:g} s from "
                       f"{', '.join(missing)}" + (f" (present: {', '.join(heard)})" if heard else
                                                  " (no node answered: is the emulator running on the same bus and port?)"))

    def missing_nodes(self) -> list[str]:
        return [n.name for n in self.spec.nodes if not self.presence[n.name].alive]

    def start_heartbeat(self) -> None:
        """The host's heartbeat on (bring_up does it first): the drives configured to watch
        it (0x1016) start monitoring at its first beat."""
        if self.host_heartbeat is not None:
            self.host_heartbeat.start()

    async def bring_up(self, *, presence_timeout_s: float = 3.0, state_timeout_s: float = 2.0,
                       start_streams: bool = True) -> None:
        """Host heartbeat on -> presence -> configure every node (drives first) -> NMT start
        -> streams on."""
        self.start_heartbeat()
        await self.wait_for_nodes(presence_timeout_s)
        self.nmt.enter_pre_operational(0)
        for node in self.spec.nodes:
            drv = self.drivers[node.name]
            try:
                if isinstance(drv, (ServoAmp, BallScrewTable, FtBoard, TactileArray)):
                    await drv.configure()  # a tactile array: serial and its pressure LSB (READ_SCALE)
            except HandbusError as exc:
                raise RigError(f"bringing up {_describe(node)}: {exc}") from exc
        await self._refuse_doubled_nodes()
        self.nmt.start(0)
        for node in self.spec.nodes:
            await self.presence[node.name].wait_for_state(NmtState.OPERATIONAL, state_timeout_s)
        if start_streams:
            await self.start_streams()

    async def _refuse_doubled_nodes(self) -> None:
        """A node id that answered a request twice during configuration is two nodes (a
        second hand-sim on this bus): refuse now, before NMT start, with what to do (the
        SDO/command clients count the repeats; the last answer is given a moment to repeat)."""
        await asyncio.sleep(DOUBLE_ANSWER_GRACE_S)
        for node in self.spec.nodes:
            drv = self.drivers[node.name]
            channel = getattr(drv, "sdo", None) or getattr(drv, "_commands", None)
            if getattr(channel, "answered_twice", 0):
                raise RigError(f"bringing up {_describe(node)}: "
                               f"{DuplicateNodeId(node.name, node.node_id, 'its configuration requests')}")

    def ft_samples_on_sync(self, node: NodeSpec) -> bool:
        """Whether the F/T board ``node`` samples on SYNC (else it streams at its rate_hz)."""
        return self.produces_sync and node.sync

    async def start_ft_stream(self, node: NodeSpec) -> None:
        drv = self.drivers[node.name]
        sync = self.ft_samples_on_sync(node)
        if not sync:
            await drv.set_rate(node.rate_hz)
        await drv.start(sync=sync)

    async def start_streams(self) -> None:
        for node in self.spec.nodes:
            drv = self.drivers[node.name]
            if isinstance(drv, FtBoard):
                await self.start_ft_stream(node)
            elif isinstance(drv, TactileArray):
                await drv.start()

    async def stop_streams(self) -> None:
        for drv in self.drivers.values():
            if isinstance(drv, (FtBoard, TactileArray)) and drv.streaming:
                with contextlib.suppress(HandbusError, asyncio.TimeoutError):
                    await drv.stop()

    # -- drives --------------------------------------------------------------------------
    async def enable(self, drive, mode, *, timeout_s: float = 2.0) -> None:
        async with self.ticking():
            await drive.enable(mode, timeout_s=timeout_s)

    # -- shutdown ------------------------------------------------------------------------
    async def close(self) -> None:
        """Quick-stop the drives, stop the streams and SYNC, leave the nodes pre-operational."""
        if self._sync_task is not None:
            self._sync_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sync_task
            self._sync_task = None
        for drv in self.drives:
            with contextlib.suppress(Exception):
                drv.quick_stop()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.stop_streams(), 2.0)
        self.nmt.enter_pre_operational(0)
        await asyncio.sleep(0.01)
        await self._release_host_watch()
        if self.host_heartbeat is not None:
            await self.host_heartbeat.stop()
        for drv in self.drivers.values():
            with contextlib.suppress(Exception):
                drv.close()
        for hb in self.presence.values():
            with contextlib.suppress(Exception):
                hb.close()
        if self._owns_pump:
            await self.pump.stop()

    async def _release_host_watch(self, timeout_s: float = 1.0) -> None:
        """Tell the drives (stopped by now) to stop watching the host before its heartbeat
        ends, so leaving on purpose is not a heartbeat loss. A drive that does not answer
        (gone, faulted bus) is not waited for longer than ``timeout_s``: it will see the loss
        and stop, which is what it should do anyway."""
        if self.host_heartbeat is None or not self.host_heartbeat.running:
            return
        releases = [drv.release_host_watch() for drv in self.drives if drv.heartbeat.alive]
        if releases:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.gather(*releases, return_exceptions=True), timeout_s)

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        await self.close()

    def cycle_load(self) -> dict:
        """Bits on the wire per control period, as a fraction of what the bit rate carries in
        one period. In lock-step this is the load the same traffic would put on a real bus at
        this period (wall-time bus load means little when the world waits for SYNC)."""
        c = self.pump.counters
        syncs = max(1, self.sync_stats.syncs)
        bits = (c.bits_in + c.bits_out) / syncs
        capacity = c.bitrate * self.period_s
        return {"bits_per_cycle": round(bits, 1), "capacity_bits_per_cycle": round(capacity, 1),
                "load_at_period": round(bits / capacity, 3), "period_s": self.period_s}

    def counters(self) -> dict:
        out = {"bus": self.pump.counters.snapshot(), "cycle_load": self.cycle_load(), "sync": {"syncs": self.sync_stats.syncs,
               "step_timeouts": self.sync_stats.step_timeouts, "late_syncs": self.sync_stats.late_syncs}}
        for name, drv in self.drivers.items():
            c = getattr(drv, "counters", None)
            if c is not None:
                out[name] = dict(vars(c)) if hasattr(c, "__dict__") else str(c)
        return out
