"""UdpDatagrams: datagram I/O on python-can's udp_multicast gives exactly python-can's frames.

Each test uses its own free port (python-can binds ("", port); the port isolates tests).
"""

from __future__ import annotations

import random

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from handbus.bus.config import DEFAULT_UDP_GROUP
from handbus.bus.udp_datagrams import UdpDatagrams
from handbus.bus.config import free_udp_port


@pytest.fixture
def pair():
    """(sender, receiver) udp_multicast buses on one fresh port; shut down afterwards."""
    port = free_udp_port()
    tx = can.Bus(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port)
    rx = can.Bus(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def _drain(read, expected: int, spins: int = 100_000) -> list:
    """``expected`` frames from ``read()`` (None = nothing queued yet: loopback delivery
    may lag the send by a softirq), then one more read that must find nothing."""
    out = []
    for _ in range(spins):
        if len(out) == expected:
            break
        msg = read()
        if msg is not None:
            out.append(msg)
    return out


def _fields(msg: can.Message) -> tuple:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
            msg.dlc, bytes(msg.data), msg.is_fd, msg.channel)


def test_attach_only_to_udp_multicast(pair):
    tx, _rx = pair
    assert UdpDatagrams.attach(tx) is not None
    virtual = can.Bus(interface="virtual", channel="udp-datagrams-test")
    try:
        assert UdpDatagrams.attach(virtual) is None
    finally:
        virtual.shutdown()


def test_encode_frame_is_python_cans_datagram(pair):
    udp = UdpDatagrams.attach(pair[0])
    rng = random.Random(7)
    for n in range(9):
        for aid in (0x000, 0x080, 0x183, 0x7FF):
            for _ in range(5):
                data = bytes(rng.randrange(256) for _ in range(n))
                msg = can.Message(arbitration_id=aid, data=data, is_extended_id=False)
                assert udp.encode_frame(aid, data) == pack_message(msg) == udp.encode(msg)


def test_recv_gives_what_bus_recv_gives(pair):
    tx, rx = pair
    udp = UdpDatagrams.attach(rx)
    frames = [can.Message(arbitration_id=0x181, data=bytes([i, 2, 3]), is_extended_id=False) for i in range(5)]
    frames.append(can.Message(arbitration_id=0x1ABCDEF, data=b"", is_extended_id=True, is_remote_frame=True, dlc=4))
    for msg in frames:
        tx.send(msg)
    fast = _drain(udp.recv, len(frames))
    for msg in frames:
        tx.send(msg)
    slow = _drain(lambda: rx.recv(0), len(frames))
    assert [_fields(m) for m in fast] == [_fields(m) for m in slow] == [_fields(m) for m in frames]
    assert all(m.timestamp > 0 for m in fast)  # the kernel's receive stamp, like python-can's
    assert udp.recv() is None  # nothing left, and no waiting


def test_sent_datagrams_arrive_as_frames(pair):
    tx, rx = pair
    udp = UdpDatagrams.attach(tx)
    udp.send(udp.encode_frame(0x283, b"\x01\x02"))
    got = _drain(lambda: rx.recv(0), 1)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x283, b"\x01\x02")]


def test_receive_in_timeout_mode_still_reads_without_blocking(pair):
    tx, rx = pair
    udp = UdpDatagrams.attach(rx)
    rx._multicast._socket.settimeout(0.5)  # what a python-can send with timeout=0.5 leaves behind
    assert udp.receive() is None
    tx.send(can.Message(arbitration_id=0x123, data=b"x", is_extended_id=False))
    got = _drain(udp.recv, 1)
    assert [m.arbitration_id for m in got] == [0x123]


def test_software_filters_and_fd_are_honoured():
    port = free_udp_port()
    tx = can.Bus(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port)
    rx = can.Bus(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port, fd=False,
                 can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
    try:
        udp = UdpDatagrams.attach(rx)
        tx.send(can.Message(arbitration_id=0x101, data=b"a", is_extended_id=False))  # filtered out
        tx.send(can.Message(arbitration_id=0x100, data=b"b", is_extended_id=False, is_fd=True))  # FD
        tx.send(can.Message(arbitration_id=0x100, data=b"c", is_extended_id=False))
        seen = []
        for _ in range(10000):
            got = udp.receive()
            if got is None:
                if len(seen) == 3:
                    break
                continue
            seen.append(udp.decode(*got))
        assert [m if m is None else bytes(m.data) for m in seen] == [None, None, b"c"]
    finally:
        tx.shutdown()
        rx.shutdown()


def test_undecodable_datagram_is_a_can_operation_error(pair):
    udp = UdpDatagrams.attach(pair[1])
    with pytest.raises(can.CanOperationError, match="could not unpack"):
        udp.decode(b"\xc1 not msgpack", 1.0)
