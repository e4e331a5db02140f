"""Build the emulated rig from a rig file: the MuJoCo world, one firmware node per [[nodes]]
entry bound to the joint/site/pad the rig file names, and the NodeHost that runs them.

The world class follows the model (``world_class_for``: the reference rig's World, or the
three-finger hand's HandWorld). A servo amp on a world that knows its joints' drive trains
(``world.joint_drive``: the hand) is the geared motor of that joint: reduction, motor-side
inertia and back-EMF from the model, and its OD reports the motor's ratings, encoder
resolution and gear ratio; on the reference rig it is the gripper motor as before."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import can

from handbus.bus import BusConfig, open_bus
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.tactile_layout import PRESSURE_LSB_PA
from handbus.ft_calibration import find_calibration, load_calibration
from handbus.rig_file import NodeSpec, RigSpec
from handbus.rig_schema import NODE_SIM_KEYS
from handbus.firmware_sim.cia402.ball_screw_table import BallScrewTableFirmware
from handbus.firmware_sim.cia402.plant import WorldMotor, WorldTable
from handbus.firmware_sim.cia402.servo_amp import ServoAmpFirmware
from handbus.firmware_sim.clock import make_clock
from handbus.firmware_sim.faults import FaultInjector
from handbus.firmware_sim.ft_board import FtBoardFirmware
from handbus.firmware_sim.runner import NodeHost
from handbus.firmware_sim.sensor_sources import WorldPressure, WorldWrench
from handbus.firmware_sim.tactile_array import TactileArrayFirmware
from handbus.firmware_sim.world import World, world_class_for

#: N*m/A of the gripper's DC motor (a ~20 W motor with Kt^2/R matching the plant's damping,
#: see docs/rig_model.md) when the rig file does not say.
DEFAULT_TORQUE_CONSTANT = 0.023

MODELS_DIR = Path(str(resources.files("handbus.firmware_sim").joinpath("models")))

# The per-kind sim keys are checked when the rig file is read (handbus.rig_schema); checked
# again here for a spec built in code.
_SIM_KEYS = NODE_SIM_KEYS


def build_world(spec: RigSpec, **overrides) -> World:
    """The rig's world from its [sim]; ``overrides`` (None values ignored) win, and may carry
    the world's own options (the hand: object_shape, added_mass)."""
    sim = spec.sim
    kw = dict(physics_dt=sim.physics_dt, object_mass=sim.object_mass, object_friction=sim.object_friction, seed=sim.seed)
    kw.update({k: v for k, v in overrides.items() if v is not None})
    path = spec.model_path(MODELS_DIR)
    return world_class_for(path).from_file(path, **kw)


def _geared_joint_amp(node: NodeSpec, sim: dict, world) -> ServoAmpFirmware:
    """A servo amp driving one geared joint of a world that knows its drive trains."""
    joint = sim.get("joint", node.name)
    drive = world.joint_drive(joint)
    reduction = float(sim.get("reduction", drive.gear_ratio))
    motor = WorldMotor(world, joint, reduction=reduction, inertia=drive.motor_side_inertia,
                       gear_ratio=reduction, damping=drive.back_emf_damping)
    kt = float(sim.get("torque_constant", drive.torque_constant))
    # 0x6076 is whole mN*m: the starting torque rounded up, and 0x6072 (per mille of it) brings
    # the torque limit back to the starting torque (8.7 mN m = 967 per mille of 9 mN m).
    rated_mnm = max(1, math.ceil(drive.starting_torque * 1000 - 1e-9))
    overrides = {(odi.RATED_TORQUE, 0): rated_mnm,
                 (odi.MAX_TORQUE, 0): round(drive.starting_torque * 1e6 / rated_mnm),
                 (odi.RATED_CURRENT, 0): max(1, round(rated_mnm / kt)),
                 (odi.ENCODER_RESOLUTION, 1): drive.encoder_increments,
                 (odi.ENCODER_RESOLUTION, 2): 1}
    return ServoAmpFirmware(node.name, node.node_id, motor, heartbeat_ms=node.heartbeat_ms,
                            torque_constant=kt, od_overrides=overrides)


def _sim(node: NodeSpec, spec: RigSpec) -> dict:
    unknown = set(node.sim) - _SIM_KEYS[node.kind]
    if unknown:
        raise ConfigError(f"{spec.source}: node '{node.name}': unknown sim key(s) {', '.join(sorted(unknown))} "
                          f"(a {node.kind} knows {', '.join(sorted(_SIM_KEYS[node.kind]))})")
    return node.sim


def build_node(node: NodeSpec, spec: RigSpec, world: World, index: int):
    sim = _sim(node, spec)
    seed = spec.sim.seed * 1000 + index  # distinct, reproducible noise per node
    if node.kind == "servo_amp" and callable(getattr(world, "joint_drive", None)):
        return _geared_joint_amp(node, sim, world)
    if node.kind == "servo_amp":
        motor = WorldMotor(world, sim.get("joint", "motor"), reduction=float(sim.get("reduction", 1.0)))
        # The motor's ratings come from the model (rated torque gives the rated grasp force),
        # so the drive reports what the simulated motor is, not the EDS's generic defaults.
        kt = float(sim.get("torque_constant", DEFAULT_TORQUE_CONSTANT))
        rated_torque = world.grasp_geometry().rated_torque
        overrides = {(odi.RATED_TORQUE, 0): max(1, round(rated_torque * 1000)),
                     (odi.RATED_CURRENT, 0): max(1, round(rated_torque / kt * 1000))}
        return ServoAmpFirmware(node.name, node.node_id, motor, heartbeat_ms=node.heartbeat_ms,
                                torque_constant=kt, od_overrides=overrides)
    if node.kind == "ball_screw_table":
        return BallScrewTableFirmware(node.name, node.node_id, WorldTable(world), heartbeat_ms=node.heartbeat_ms)
    if node.kind == "ft_board":
        cal = load_calibration(node.calibration) if node.calibration else find_calibration(spec.calibration_dir, node.serial)
        serial = node.serial if node.serial is not None else cal.serial
        return FtBoardFirmware(node.name, node.node_id, serial, cal, WorldWrench(world, sim.get("site", node.name)),
                               noise_counts=float(sim.get("noise_counts", 0.3)), seed=seed,
                               rate_hz=node.rate_hz, heartbeat_ms=node.heartbeat_ms)
    if node.kind == "tactile_array":
        try:  # the firmware checks the LSB fits READ_SCALE; the rig file is what to fix
            return TactileArrayFirmware(node.name, node.node_id, node.serial or 0, WorldPressure(world, sim.get("pad", node.name)),
                                        noise_pa=float(sim.get("noise_pa", 0.0)),
                                        pressure_lsb_pa=sim.get("pressure_lsb_pa", PRESSURE_LSB_PA),
                                        seed=seed, heartbeat_ms=node.heartbeat_ms)
        except ValueError as exc:
            raise ConfigError(f"{spec.source}: node '{node.name}' [sim]: {exc}") from None
    raise ConfigError(f"{spec.source}: node '{node.name}': no emulator for kind '{node.kind}'")  # pragma: no cover


def build_emulated_rig(spec: RigSpec, *, bus: can.BusABC | None = None, world: World | None = None,
                       faults: FaultInjector | None = None, bus_config: BusConfig | None = None) -> NodeHost:
    """Everything `hand-sim` runs. ``bus`` defaults to the rig's [bus]; the caller owns it either way
    through ``host.bus`` (shut it down after ``host.stop()``)."""
    world = world or build_world(spec)
    nodes = [build_node(n, spec, world, i) for i, n in enumerate(spec.nodes)]
    if bus is None:
        bus = open_bus(bus_config or BusConfig.resolve(spec.bus, source=str(spec.source)))
    clock = make_clock(spec.clock.mode, spec.clock.period_s, world.physics_dt)
    return NodeHost(bus, world, nodes, clock, faults=faults if faults is not None else FaultInjector(seed=spec.sim.seed))
