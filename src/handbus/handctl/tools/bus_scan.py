"""Who is on the bus: heartbeats heard, then each node asked who it is.

``scan_bus(pump, spec)`` listens for heartbeats (0x700 + id: every node of the hand bus
sends one, CANopen or custom) for ``listen_s``, then asks each node heard, and each node the
rig file expects even if silent (its heartbeat may be off), for its identity:

- CiA 402 drives: SDO reads of the identity object 0x1018 (vendor, product, revision,
  serial) and of the device name 0x1008 where the node has it (expedited SDO carries 4
  bytes, so a longer name is not read; an abort means the node has no such object);
- F/T boards and tactile arrays: READ_SERIAL and READ_STATUS on their command channel; a
  tactile array also READ_SCALE (its pressure LSB in Pa).

A heartbeat from the rig file's ``[master] node_id`` is a host (the NMT master sends one
too, which the drives watch): it is listed as kind "host" and not probed. A node not in
the rig file is probed as a drive first, then as an F/T board, then as a
tactile array, and gets the kind that answered. A rig-file node that neither sent a
heartbeat nor answered is *missing*. A node id that answers one request twice is two nodes
(a second hand-sim on the bus): ``answered_twice``, with the note saying what to do, and no
identity (the second answers garble it). Identity reads go to all nodes at once (one SDO or
command in flight per node, as the protocol requires).
"""

from __future__ import annotations

import asyncio
from dataclasses import asdict, dataclass, field

from handbus.devices.ft_board.command_channel import CommandChannel
from handbus.devices.network.errors import DuplicateNodeId
from handbus.devices.network.sdo_client import SdoClient
from handbus.devices.tactile import request_pressure_lsb
from handbus.errors import HandbusError
from handbus.protocol.cob_id import FUNCTION_OF, Function, MAX_CUSTOM_NODE_ID, cob_id
from handbus.protocol.eds import packaged_eds
from handbus.protocol.ft_board import FtCommand
from handbus.protocol.od_index import IDENTITY
from handbus.handctl.tools.bus_dictionary import nmt_state_name

__all__ = ["ScannedNode", "ScanResult", "scan_bus"]

DEVICE_NAME = 0x1008
#: 0x1018 product codes of the hand bus's drives (servo_amp.eds, ball_screw_table.eds).
PRODUCT_KINDS = {0x402: "servo_amp", 0x403: "ball_screw_table"}
_EDS = {"servo_amp": "servo_amp.eds", "ball_screw_table": "ball_screw_table.eds"}
_COMMAND_IDS = {"ft_board": (Function.FT_COMMAND, Function.FT_RESPONSE),
                "tactile_array": (Function.TACTILE_COMMAND, Function.TACTILE_RESPONSE)}


@dataclass
class ScannedNode:
    node_id: int
    name: str | None             # from the rig file (None: a node the rig file does not list)
    kind: str | None             # from the rig file, else what answered the probes
    nmt_state: str | None        # the last heartbeat's state, None if none was heard
    heartbeats: int = 0
    identity: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    in_rig: bool = True
    answered_twice: bool = False   # two nodes with this id (DuplicateNodeId): its identity is not trusted

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class ScanResult:
    nodes: list[ScannedNode]
    missing: list[ScannedNode]
    listen_s: float

    def as_dict(self) -> dict:
        return {"nodes": [n.as_dict() for n in self.nodes], "missing": [n.as_dict() for n in self.missing],
                "listen_s": self.listen_s}


async def _drive_identity(pump, node_id: int, kind: str | None, timeout_s: float, label: str) -> dict:
    od = packaged_eds(_EDS.get(kind or "", "servo_amp.eds"), node_id)
    sdo = SdoClient(pump, node_id, od=od, timeout_s=timeout_s, name=label)
    try:
        vendor, product, revision, serial = [await sdo.read(IDENTITY, sub) for sub in (1, 2, 3, 4)]
        identity = {"vendor_id": vendor, "product_code": product, "revision": revision, "serial": serial}
        try:
            raw = await sdo.read_raw(DEVICE_NAME, 0)
            identity["device_name"] = raw.rstrip(b"\x00").decode("latin-1")
        except DuplicateNodeId:
            raise
        except HandbusError:
            pass          # an abort: the node has no such object
        await asyncio.sleep(0.02)              # a second node's answer to the last read comes now
        if sdo.answered_twice:
            raise DuplicateNodeId(label, node_id, "its identity reads")
        return identity
    finally:
        sdo.close()


async def _command_identity(pump, node_id: int, kind: str, timeout_s: float, label: str) -> dict:
    cmd_fn, rsp_fn = _COMMAND_IDS[kind]
    channel = CommandChannel(pump, node=label, command_id=cob_id(cmd_fn, node_id),
                             response_id=cob_id(rsp_fn, node_id), timeout_s=timeout_s)
    try:
        identity = {"serial": await channel.request(FtCommand.READ_SERIAL)}
        status = await channel.request(FtCommand.READ_STATUS)
        identity["status"] = status
        identity["streaming"] = bool(status & 1)
        if kind == "tactile_array":
            identity["pressure_lsb_pa"] = await request_pressure_lsb(channel, label)
        await asyncio.sleep(0.02)              # a second node's answer to the last command comes now
        if channel.answered_twice:
            raise DuplicateNodeId(label, node_id, "its identity commands")
        return identity
    finally:
        channel.close()


async def _identify(pump, node: ScannedNode, timeout_s: float) -> None:
    label = f"scan:{node.name or node.node_id}"
    kinds = [node.kind] if node.kind else (
        ["servo_amp", "ft_board", "tactile_array"] if node.node_id <= MAX_CUSTOM_NODE_ID else ["servo_amp"])
    for kind in kinds:
        try:
            if kind in _COMMAND_IDS:
                node.identity = await _command_identity(pump, node.node_id, kind, timeout_s, label)
                node.kind = kind
            else:
                node.identity = await _drive_identity(pump, node.node_id, kind, timeout_s, label)
                if node.kind is None:
                    node.kind = PRODUCT_KINDS.get(node.identity["product_code"], "cia402")
            return
        except DuplicateNodeId as exc:
            node.answered_twice, node.identity = True, {}
            node.notes.append(str(exc))
            return
        except (HandbusError, asyncio.TimeoutError) as exc:
            if node.kind is not None:
                node.notes.append(f"identity: {exc}")
    if node.kind is None:
        node.notes.append("answered no identity request (neither SDO 0x1018 nor READ_SERIAL)")


async def scan_bus(pump, spec=None, *, listen_s: float = 1.0, timeout_s: float = 0.3) -> ScanResult:
    """Listen ``listen_s`` for heartbeats, then read every node's identity (see module docstring)."""
    states: dict[int, int] = {}
    counts: dict[int, int] = {}

    def on_frame(msg) -> None:
        entry = FUNCTION_OF.get(msg.arbitration_id)
        if entry is not None and entry[0] is Function.HEARTBEAT and len(msg.data) >= 1 and not msg.is_extended_id:
            states[entry[1]] = msg.data[0]
            counts[entry[1]] = counts.get(entry[1], 0) + 1

    untap = pump.subscribe_all(on_frame)
    try:
        await asyncio.sleep(listen_s)
    finally:
        untap()
    expected = {n.node_id: n for n in spec.nodes} if spec is not None else {}
    host_id = spec.master.node_id if spec is not None else None
    nodes: dict[int, ScannedNode] = {}
    hosts: list[ScannedNode] = []
    for node_id in sorted(set(states) | set(expected)):
        if node_id == host_id:
            hosts.append(ScannedNode(node_id=node_id, name="host", kind="host", nmt_state=nmt_state_name(states[node_id]),
                                     heartbeats=counts.get(node_id, 0), in_rig=True,
                                     notes=["a host's heartbeat ([master] node_id): another host drives this bus"]))
            continue
        spec_node = expected.get(node_id)
        nodes[node_id] = ScannedNode(
            node_id=node_id, name=spec_node.name if spec_node else None,
            kind=spec_node.kind if spec_node else None,
            nmt_state=nmt_state_name(states[node_id]) if node_id in states else None,
            heartbeats=counts.get(node_id, 0), in_rig=spec_node is not None)
    await asyncio.gather(*(_identify(pump, n, timeout_s) for n in nodes.values()))
    present, missing = list(hosts), []
    for node_id, node in nodes.items():
        spec_node = expected.get(node_id)
        if node.nmt_state is None and not node.identity:
            missing.append(node)
            continue
        if spec_node is not None and spec_node.serial is not None and "serial" in node.identity \
                and node.identity["serial"] != spec_node.serial:
            node.notes.append(f"serial {node.identity['serial']} but the rig file says {spec_node.serial}")
        if spec_node is not None and node.identity.get("product_code") is not None:
            answered = PRODUCT_KINDS.get(node.identity["product_code"])
            if answered is not None and answered != spec_node.kind:
                node.notes.append(f"answers as a {answered} but the rig file says {spec_node.kind}")
        if node.nmt_state is None:
            node.notes.append("no heartbeat heard (heartbeat off?)")
        present.append(node)
    return ScanResult(present, missing, listen_s)
