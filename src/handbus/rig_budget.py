"""A rig file's frames per control period against its bus: what the control loop's bus budget
checks. It reads the rig file (node kinds, heartbeats, the bus bit rate) and builds the
controllers' ``BusBudget``; it sits above both so that the daemon and the experiments share it
(``controllers`` may not read a rig file: that file names frames and node ids)."""

from __future__ import annotations

from handbus.controllers.runtime import BusBudget, drive_traffic, ft_board_traffic, sync_traffic, tactile_traffic
from handbus.rig_file import RigSpec


def rig_bus_budget(spec: RigSpec, *, torque_commands: bool = False) -> BusBudget:
    """The frames of ``spec``'s rig per control period against its [bus] bit rate: SYNC, each
    drive's TPDO1 + TPDO2 and RPDO1 (every commanded axis), the F/T boards' two sample
    frames per SYNC, the tactile arrays' images, every heartbeat. ``torque_commands``: the
    servo amps are commanded in cyclic synchronous torque, one RPDO2 each instead of the
    RPDO1 (the three-finger rig)."""
    nodes = [sync_traffic()]
    for node in spec.nodes:
        heartbeat_s = node.heartbeat_ms / 1000.0 if node.heartbeat_ms else None
        if node.kind == "servo_amp" and torque_commands:
            nodes.append(drive_traffic(node.name, commanded=False, torque_commands=True, heartbeat_s=heartbeat_s))
        elif node.kind in ("servo_amp", "ball_screw_table"):
            nodes.append(drive_traffic(node.name, heartbeat_s=heartbeat_s))
        elif node.kind == "ft_board":
            nodes.append(ft_board_traffic(node.name, sync=node.sync, rate_hz=node.rate_hz, heartbeat_s=heartbeat_s))
        elif node.kind == "tactile_array":
            nodes.append(tactile_traffic(node.name, heartbeat_s=heartbeat_s))
    return BusBudget(nodes, float(spec.bus.get("bitrate", 1_000_000)))
