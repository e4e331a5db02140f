"""The frame pump on a real SocketCAN socket (QEMU guest only): readiness-driven reading
and clean shutdown on vcan0."""

from __future__ import annotations

import asyncio
import os

import can
import pytest

from handbus.bus import BusConfig, FramePump, open_bus

pytestmark = pytest.mark.socketcan
CHANNEL = os.environ.get("HANDBUS_VCAN", "vcan0")


async def test_pump_uses_the_socket_fd_and_dispatches():
    bus = open_bus(BusConfig(interface="socketcan", channel=CHANNEL))
    peer = can.Bus(interface="socketcan", channel=CHANNEL)
    got = []
    pump = FramePump(bus, bitrate=1_000_000, owns_bus=True)
    pump.start()
    try:
        assert pump.reader_mode == "fd"
        pump.subscribe(0x123, got.append, node="test")
        for i in range(100):
            peer.send(can.Message(arbitration_id=0x123, data=bytes([i]), is_extended_id=False))
        for _ in range(200):
            if len(got) == 100:
                break
            await asyncio.sleep(0.01)
        assert [m.data[0] for m in got] == list(range(100))
        assert pump.send(can.Message(arbitration_id=0x321, data=b"\x01", is_extended_id=False))
        echo = peer.recv(2.0)
        assert echo is not None and echo.arbitration_id == 0x321
    finally:
        await pump.stop()
        peer.shutdown()
