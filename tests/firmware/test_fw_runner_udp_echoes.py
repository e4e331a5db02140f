"""NodeHost on udp_multicast: its own frames come back and are dropped by their datagram,
frames from anyone else get through, and the pre_step/on_sim_step wiring skips no-op hooks."""

from __future__ import annotations


import can

from handbus.firmware_sim.node import EmulatedNode
from handbus.firmware_sim.runner import NodeHost
from handbus.bus.config import DEFAULT_UDP_GROUP
from handbus.bus.config import free_udp_port


class _Node(EmulatedNode):
    def rx_ids(self):
        return (0x205,)


def test_own_frames_are_dropped_others_delivered():
    port = free_udp_port()
    sim_bus = can.Bus(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port)
    peer = can.Bus(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port)
    try:
        node = _Node("n", 5, heartbeat_ms=0)
        host = NodeHost(sim_bus, None, [node], clock=None)
        assert host._udp is not None  # the datagram path is the one under test
        node.transmit(0x185, b"\x01\x02")
        node.transmit(0x185, b"\x01\x02")  # the same frame twice: two echoes to drop
        peer.send(can.Message(arbitration_id=0x205, data=b"\x07", is_extended_id=False))
        msg = None
        for _ in range(100):  # a read may find only our echoes (dropped) and return None
            msg = host.next_frame(0.05)
            if msg is not None:
                break
        assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x205, b"\x07")
        assert host.next_frame(0.0) is None
        assert host.echoes.dropped == 2 and host.frames_out == 2
        # the peer saw ours as sent
        seen = []
        while len(seen) < 2:
            msg = peer.recv(2.0)
            assert msg is not None
            seen.append((msg.arbitration_id, bytes(msg.data)))
        assert seen == [(0x185, b"\x01\x02")] * 2
    finally:
        sim_bus.shutdown()
        peer.shutdown()


class _World:
    """Just enough world for NodeHost's wiring."""

    def __init__(self):
        self.hooks = []
        self.time = 0.0

    def add_pre_step(self, hook):
        self.hooks.append(hook)

    def step(self, n):
        for hook in self.hooks:
            hook(self, 0.001)
        self.time += 0.001


class _Stepping(EmulatedNode):
    def __init__(self, name):
        super().__init__(name, 7)
        self.calls = []

    def pre_step(self, world, dt):
        self.calls.append("pre")

    def on_sim_step(self, sim_time):
        self.calls.append("sim")


def test_only_nodes_with_their_own_hooks_are_called_each_substep():
    bus = can.Bus(interface="virtual", channel="test_fw_runner_hooks")
    try:
        plain, stepping = EmulatedNode("plain", 6), _Stepping("stepping")
        patched = EmulatedNode("patched", 8)
        patched_calls = []
        patched.pre_step = lambda world, dt: patched_calls.append(dt)  # an instance override counts
        world = _World()
        host = NodeHost(bus, world, [plain, stepping, patched], clock=None)
        assert world.hooks == [stepping.pre_step, patched.pre_step]
        host.substep()
        host.substep()
        assert stepping.calls == ["pre", "sim", "pre", "sim"] and patched_calls == [0.001, 0.001]
    finally:
        bus.shutdown()
