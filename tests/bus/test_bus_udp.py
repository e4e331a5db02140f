"""FramePump on python-can's udp_multicast: own echoes dropped, inter-process delivery.

Every test uses its own random free UDP port: python-can binds ("", port), so buses on
one port hear each other whatever the group, and the port is what isolates tests.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import textwrap

import can

from handbus.bus import BusConfig, FramePump
from handbus.bus.config import DEFAULT_UDP_GROUP
from handbus.bus.config import free_udp_port


def udp_cfg(port: int) -> BusConfig:
    return BusConfig("udp_multicast", DEFAULT_UDP_GROUP, options={"port": port})


async def until(predicate, timeout: float = 5.0) -> None:
    async with asyncio.timeout(timeout):
        while not predicate():
            await asyncio.sleep(0.001)


def std(aid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=aid, data=data, is_extended_id=False)


async def test_two_pumps_hear_each_other_never_themselves():
    cfg = udp_cfg(free_udp_port())
    n = 50
    rx = {"a": [], "b": []}
    async with FramePump.open(cfg) as pa, FramePump.open(cfg) as pb:
        assert pa.reader_mode == "fd"  # udp_multicast has a working fileno
        assert pa.echo_tag and pa.echo_tag != pb.echo_tag
        for name, pump in (("a", pa), ("b", pb)):
            pump.subscribe(0x101, rx[name].append, node="ft0")
        for i in range(n):
            assert pa.send(std(0x101, b"A" + bytes([i])))
            assert pb.send(std(0x101, b"B" + bytes([i])))
        await until(
            lambda: len(rx["a"]) == n
            and len(rx["b"]) == n
            and pa.counters.own_echoes == n
            and pb.counters.own_echoes == n
        )
        assert {bytes(m.data[:1]) for m in rx["a"]} == {b"B"}
        assert {bytes(m.data[:1]) for m in rx["b"]} == {b"A"}
        assert sorted(m.data[1] for m in rx["a"]) == list(range(n))
        assert all(m.channel == pb.echo_tag for m in rx["a"])  # peers see the sender tag
        assert pa.counters.frames_in == n and pa.counters.frames_out == n
    # the sent Message objects were not changed by the tagging
    msg = std(0x101, b"x")
    async with FramePump.open(cfg) as pc:
        pc.send(msg)
        assert msg.channel is None


async def test_pumps_on_other_ports_are_isolated():
    cfg1, cfg2 = udp_cfg(free_udp_port()), udp_cfg(free_udp_port())
    heard = []
    async with FramePump.open(cfg1) as p1, FramePump.open(cfg2) as p2, FramePump.open(cfg1) as p3:
        p2.subscribe_all(heard.append)
        got = []
        p3.subscribe(0x123, got.append, node="n")
        p1.send(std(0x123, b"\x01"))
        await until(lambda: len(got) == 1)
        await asyncio.sleep(0.05)  # the frame had time to reach p2 too, if it could
    assert heard == []


async def test_frames_from_another_process():
    port = free_udp_port()
    n = 40
    got = []
    async with FramePump.open(udp_cfg(port)) as pump:
        pump.subscribe(0x181, got.append, node="amp1")
        code = textwrap.dedent(
            f"""
            import can
            bus = can.Bus(interface="udp_multicast", channel={DEFAULT_UDP_GROUP!r}, port={port})
            for i in range({n}):
                bus.send(can.Message(arbitration_id=0x181, data=bytes([i] * 7), is_extended_id=False))
            bus.shutdown()
            """
        )
        proc = await asyncio.create_subprocess_exec(sys.executable, "-c", code, stderr=subprocess.PIPE)
        _, err = await asyncio.wait_for(proc.communicate(), 60)
        assert proc.returncode == 0, err.decode()
        await until(lambda: len(got) == n)
    assert [m.data[0] for m in got] == list(range(n))
    assert pump.counters.own_echoes == 0
    assert pump.counters.nodes["amp1"].frames_in == n


async def test_garbage_datagrams_are_counted_as_malformed():
    port = free_udp_port()
    got = []
    async with FramePump.open(udp_cfg(port)) as pump:
        pump.subscribe(0x101, got.append, node="n")
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
            s.sendto(b"\xc1 not msgpack", (DEFAULT_UDP_GROUP, port))
        finally:
            s.close()
        await until(lambda: pump.counters.malformed == 1)
        async with FramePump.open(udp_cfg(port)) as other:
            other.send(std(0x101, b"\x01"))
            await until(lambda: len(got) == 1)  # still pumping


async def test_echo_dropping_can_be_disabled():
    cfg = udp_cfg(free_udp_port())
    got = []
    async with FramePump.open(cfg, drop_own_echoes=False) as pump:
        pump.subscribe(0x101, got.append, node="n")
        pump.send(std(0x101, b"\x01"))
        await until(lambda: len(got) == 1)  # it hears itself, as python-can delivers it
    assert pump.counters.own_echoes == 0
