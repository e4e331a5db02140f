"""handctl scan hears a host's heartbeat (the NMT master's, [master] node_id) and names it a
host instead of probing it as an unknown drive."""

from __future__ import annotations

import uuid

import can

from handbus.bus import FramePump
from handbus.devices.network import HeartbeatProducer
from handbus.handctl.tools.bus_scan import scan_bus
from handbus.rig_file import load_rig
from tools_fixtures import REFERENCE_RIG


async def test_scan_lists_a_host_heartbeat_as_the_host():
    channel = f"scan-host-{uuid.uuid4()}"
    spec = load_rig(REFERENCE_RIG)
    other = FramePump(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    mine = FramePump(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    other.start()
    mine.start()
    producer = HeartbeatProducer(other, spec.master.node_id, 0.02)
    producer.start()
    try:
        result = await scan_bus(mine, spec, listen_s=0.3, timeout_s=0.05)
    finally:
        await producer.stop()
        await other.stop()
        await mine.stop()
    (host,) = [n for n in result.nodes if n.node_id == spec.master.node_id]
    assert host.kind == "host" and host.nmt_state is not None and host.heartbeats > 0
    assert host.identity == {} and "another host" in host.notes[0]
    assert spec.master.node_id not in {n.node_id for n in result.missing}
