"""Running an experiment of `handctl run`: the emulated rig it runs on, and the run itself.

`open_rig` builds the emulated reference rig (rigs/reference.toml: its nodes, model and
calibration) in this process, on an in-process link of its own (``handbus.bus.in_process``:
python-can bus ends, no threads or syscalls per frame), lock-step at the rig period: the
emulator's NodeHost answers each SYNC inside the host's send, the host
`handbus.devices.rig.Rig` holds the other end and brings every node up through the drivers. Each ``await
rig.step()`` is then one SYNC and one control period of simulated time, so a run gives the
same numbers however loaded the machine is. Everything a controller sees still crosses the
wire as CAN frames; the MuJoCo world is handed to the experiment as well, for ground truth no
driver can see (how far the object slipped, whether it is still between the fingers).

`run_experiment` checks the parameters (before anything is built or moves), runs the
experiment with a progress callback, and writes ``metrics.json`` next to its figure.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import can

from handbus.bus.in_process import in_process_pair
from handbus.controllers.runtime import BusBudget
from handbus.rig_budget import rig_bus_budget
from handbus.devices.rig import Rig
from handbus.firmware_sim.assembly import build_emulated_rig, build_world
from handbus.firmware_sim.runner import NodeHost
from handbus.firmware_sim.world import World
from handbus.protocol.cia402 import Mode
from handbus.errors import ConfigError
from handbus.rig_file import RigSpec, load_rig
from handbus.experiments.base import Experiment, ExperimentContext, ExperimentResult
from handbus.rig_catalog import packaged_rig

#: The packaged reference rig (handbus/rigs/reference.toml).
REFERENCE_RIG = packaged_rig("reference")
#: The experiments' control period: the reference rig's SYNC period (500 Hz; what its bus
#: carries, see the rig file's [clock]).
RIG_PERIOD_S = 0.002
#: The only clock an in-process run offers: free-running would pace physics to wall time,
#: which two shared cores cannot promise for a 2 ms loop.
CLOCKS = ("lock-step",)
#: How open_rig's host and emulator talk (see open_rig).
LINKS = ("in-process", "virtual")
#: Samples averaged by each F/T board's tare (fingers open, nothing touching).
TARE_SAMPLES = 100
#: Images averaged for each tactile array's baseline.
BASELINE_IMAGES = 5


@dataclass
class EmulatedRig:
    """A brought-up host rig (`rig`) on the emulated rig (`host`, `world`) in this process.

    Attribute access falls through to the Rig (``emu.step()``, ``emu.servo()``,
    ``emu.period_s``), so code written for a Rig runs on it; `close()` closes the host rig
    and then the emulator (also as ``async with``)."""

    spec: RigSpec
    rig: Rig
    host: NodeHost
    world: World
    _host_bus: can.BusABC | None = None
    _closed: bool = False

    def __getattr__(self, name: str):
        # Only reached for names EmulatedRig does not have itself: those are the Rig's.
        if name.startswith("_") or name in ("rig", "spec", "host", "world"):
            raise AttributeError(name)
        return getattr(self.rig, name)

    @property
    def time(self) -> float:
        """Simulated time (s) of the state the drivers last reported."""
        return self.world.time

    async def prepare(self, *, gripper_mode: Mode | None = Mode.CYCLIC_SYNC_VELOCITY,
                      servo_modes: dict[str, Mode] | None = None) -> None:
        """Home the table where it stands and enable it in profile position, tare the F/T
        boards with the fingers open, baseline the tactile arrays, and enable the gripper in
        ``gripper_mode`` (None: leave it disabled). A rig without a table (the three-finger
        hand) skips the table; ``gripper_mode`` applies to a rig with one servo amp, and
        ``servo_modes`` ({servo name: mode}) enables the named servos of any rig."""
        rig = self.rig
        async with rig.ticking():
            if self.spec.nodes_of("ball_screw_table"):
                table = rig.table()
                await table.enable(Mode.HOMING)
                await table.home(method=35)
                await table.enable(Mode.PROFILE_POSITION)
            # All at once: each averages its own stream, and one after the other would cost
            # 0.2 s of simulated time per board and 0.13 s per array.
            await asyncio.gather(
                *(rig.ft(n.name).tare(TARE_SAMPLES, progress=False) for n in self.spec.nodes_of("ft_board")),
                *(rig.tactile(n.name).capture_baseline(BASELINE_IMAGES, progress=False)
                  for n in self.spec.nodes_of("tactile_array")))
            if gripper_mode is not None and len(self.spec.nodes_of("servo_amp")) == 1:
                await rig.servo().enable(gripper_mode)
            for name, mode in (servo_modes or {}).items():
                await rig.servo(name).enable(mode)

    def bus_budget(self) -> BusBudget:
        return rig_bus_budget(self.spec)

    async def close(self) -> None:
        """Close the host rig (quick stop, streams off), then stop the emulator."""
        if self._closed:
            return
        try:
            await self.rig.close()
        finally:
            self.close_emulator()

    def close_emulator(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._host_bus is not None:
            self._host_bus.shutdown()
        self.host.stop()
        self.host.bus.shutdown()

    async def __aenter__(self) -> "EmulatedRig":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()


#: Communication timers of an in-process lock-step run, at least (heartbeat consumer s,
#: drive watchdog ms). They run on wall time (docs/design-decisions.md), and here the
#: emulator and the host share one interpreter: on a loaded machine one of them can stall
#: the other for more than a real rig's 0.5 s (seen at load averages of 13-16 on 2 cores),
#: which would fault a drive in the middle of an experiment about grasping, not timers.
IN_PROCESS_HEARTBEAT_TIMEOUT_S = 3.0
IN_PROCESS_WATCHDOG_MS = 3000


def lock_step_virtual(spec: RigSpec, channel: str, period_s: float, *, comms_timeout_s: float | None = None) -> RigSpec:
    """The rig file's rig lock-step at ``period_s`` (its [bus] says ``virtual`` on a private
    channel: what the in-process link stands in for, no frame leaves the process), with its
    communication timers relaxed for one process. The [bus] bit rate stays: the bus budget
    is checked against the real bus this rig would have. ``comms_timeout_s``: relax the
    heartbeats and drive watchdogs to at least this (s) instead (a long run of many nodes)."""
    heartbeat_s = max(IN_PROCESS_HEARTBEAT_TIMEOUT_S, comms_timeout_s or 0.0)
    watchdog_ms = max(IN_PROCESS_WATCHDOG_MS, round(1000 * (comms_timeout_s or 0.0)))
    spec = spec.with_comm_timeouts(heartbeat_timeout_s=heartbeat_s, watchdog_ms=watchdog_ms)
    return spec.with_bus(interface="virtual", channel=channel, options={}).with_clock("lock-step", period_s)


async def open_rig(*, object_mass: float | None = None, object_friction: float | None = None,
                   rig_path: Path | str | None = None, period_s: float | None = RIG_PERIOD_S,
                   presence_timeout_s: float = 10.0, world_options: dict | None = None,
                   comms_timeout_s: float | None = None, link: str = "in-process") -> EmulatedRig:
    """The emulated reference rig (or ``rig_path``'s) with the object's mass (kg) and Coulomb
    friction overriding the rig file's [sim], brought up through the drivers. Close it with
    ``await emu.close()``. ``period_s`` None: the rig file's [clock] period (the three-finger
    rig's is 9 ms, what its bus carries). ``world_options``: the world's own construction
    options (three-finger hand: ``object_shape`` "cylinder"/"cube", ``added_mass`` kg).
    ``comms_timeout_s``: heartbeats and drive watchdogs at least this (s; see lock_step_virtual).
    ``link``: "in-process" (handbus.bus.in_process: no threads, the fastest), or "virtual"
    (python-can's virtual channel ``emu.spec.bus["channel"]``, which other buses in this
    process can listen to: a monitor, a recorder on a bus of its own)."""
    if link not in LINKS:
        raise ConfigError(f"open_rig: link {link!r} is not one of {', '.join(LINKS)}")
    channel = f"handctl-{uuid.uuid4()}"     # private: parallel runs never hear each other
    loaded = load_rig(rig_path if rig_path is not None else REFERENCE_RIG)   # a path or a packaged rig's name
    spec = lock_step_virtual(loaded, channel, loaded.clock.period_s if period_s is None else period_s,
                             comms_timeout_s=comms_timeout_s)
    world = build_world(spec, object_mass=object_mass, object_friction=object_friction, **(world_options or {}))
    if link == "in-process":
        host_bus, device_bus = in_process_pair(channel)
    else:
        host_bus, device_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    host = build_emulated_rig(spec, bus=device_bus, world=world)
    host.start()
    try:
        rig = await Rig.open(spec, bus=host_bus)
    except BaseException:
        host_bus.shutdown()
        host.stop()
        host.bus.shutdown()
        raise
    emu = EmulatedRig(spec, rig, host, world, host_bus)
    try:
        await rig.bring_up(presence_timeout_s=presence_timeout_s)
    except BaseException:
        await emu.close()
        raise
    return emu


# -- the run ---------------------------------------------------------------------------------
@dataclass
class RunOutcome:
    experiment: Experiment
    params: dict[str, float | None]
    result: ExperimentResult
    wall_s: float
    metrics_path: Path


def resolve_params(experiment: Experiment, given: dict[str, str], clock: str = "lock-step") -> dict[str, float | None]:
    """The parameters of a run, or ValueError naming what is wrong (before anything moves)."""
    if clock not in CLOCKS:
        raise ValueError(f"--clock {clock}: experiments run in-process only in {', '.join(CLOCKS)}")
    return experiment.resolve(given)


def _jsonable(value):
    """metrics.json holds numbers, strings, lists and dicts; NaN/inf become null (valid JSON)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item") and callable(value.item):      # numpy scalars
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_metrics(path: Path, experiment: Experiment, params: dict, result: ExperimentResult, wall_s: float) -> None:
    document = {
        "experiment": experiment.name,
        "paper": experiment.paper,
        "params": params,
        "passed": result.passed,
        "checks": [{"name": c.name, "passed": c.passed, "measured": c.measured, "expected": c.expected}
                   for c in result.checks],
        "metrics": result.metrics,
        "figure": result.figure.name if result.figure is not None else None,
        "simulated_s": result.simulated_s,
        "wall_s": wall_s,
        "clock": "lock-step",
    }
    path.write_text(json.dumps(_jsonable(document), indent=1) + "\n")


async def run_experiment_async(experiment: Experiment, params: dict[str, float | None], out_dir: Path, *,
                               progress: Callable[[str, float], None] | None = None) -> RunOutcome:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ctx = ExperimentContext(out_dir=out_dir, progress=progress or (lambda phase, fraction: None), open_rig=open_rig)
    started = time.perf_counter()
    result = await experiment.run(ctx, params)
    wall_s = time.perf_counter() - started
    metrics_path = out_dir / "metrics.json"
    write_metrics(metrics_path, experiment, params, result, wall_s)
    return RunOutcome(experiment, params, result, wall_s, metrics_path)


def run_experiment(experiment: Experiment, given: dict[str, str], out_dir: Path | str, *,
                   clock: str = "lock-step", progress: Callable[[str, float], None] | None = None) -> RunOutcome:
    """Check ``given`` (--param NAME VALUE as text), run, write metrics.json and the figure."""
    params = resolve_params(experiment, given, clock)
    return asyncio.run(run_experiment_async(experiment, params, Path(out_dir), progress=progress))
