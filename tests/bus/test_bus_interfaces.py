"""FramePump on slcan (over a pty, like a USB-CAN adapter) and SocketCAN (vcan0 if present)."""

from __future__ import annotations

import asyncio
import errno
import os
import socket

import can
import pytest

from handbus.bus import BusConfig, FramePump, open_bus
from handbus.bus.pump import _busy_error


async def until(predicate, timeout: float = 5.0) -> None:
    async with asyncio.timeout(timeout):
        while not predicate():
            await asyncio.sleep(0.001)


def test_busy_error_classification():
    class SerialTimeoutException(OSError):  # stands in for pyserial's, matched by name
        pass

    assert _busy_error(can.CanOperationError("Failed to transmit", errno.ENOBUFS))
    assert _busy_error(can.CanOperationError("Transmit buffer full"))
    assert _busy_error(can.CanTimeoutError())
    assert _busy_error(OSError(errno.EAGAIN, "again"))
    wrapped = can.CanOperationError("Could not write to serial device")
    wrapped.__cause__ = SerialTimeoutException("Write timeout")
    assert _busy_error(wrapped)
    assert not _busy_error(can.CanOperationError("Failed to transmit", errno.ENETDOWN))
    assert not _busy_error(can.CanOperationError("Cannot operate on a closed bus"))


async def test_slcan_over_a_pty():
    master, slave = os.openpty()
    try:
        cfg = BusConfig("slcan", os.ttyname(slave), options={"sleep_after_open": 0})
        bus = open_bus(cfg)
        os.read(master, 1024)  # the adapter set-up commands python-can wrote (C, S8, O)
        got = []
        async with FramePump(bus, bitrate=cfg.bitrate, owns_bus=True) as pump:
            assert pump.reader_mode == "thread"  # see the pump docstring on slcan
            pump.subscribe(0x101, got.append, node="ft0")
            os.write(master, b"t1018" + bytes(range(8)).hex().upper().encode() + b"\r")
            os.write(master, b"r7011\r")  # a remote frame on an id nobody owns
            await until(lambda: len(got) == 1 and pump.counters.unhandled == 1)
            assert bytes(got[0].data) == bytes(range(8))
            assert pump.send(can.Message(arbitration_id=0x201, data=b"\xab\x01", is_extended_id=False))
            # python-can's set-up commands may still be arriving (the read above can come
            # before its last "O"): skip them, the frame is the first 't' line.
            line = b""
            async with asyncio.timeout(5):
                while b"t" not in line or not line.endswith(b"\r"):
                    await asyncio.sleep(0.001)
                    try:
                        line += os.read(master, 64)
                    except BlockingIOError:
                        pass
            frames = [cmd for cmd in line.split(b"\r") if cmd and cmd not in (b"O", b"C", b"S8")]
            assert frames == [b"t2012AB01"]
    finally:
        os.close(master)
        try:
            os.close(slave)
        except OSError:
            pass


def _have_vcan0() -> bool:
    try:
        socket.if_nametoindex("vcan0")
    except (OSError, AttributeError):
        return False
    return True


@pytest.mark.socketcan
@pytest.mark.skipif(not _have_vcan0(), reason="needs a SocketCAN vcan0 interface")
async def test_socketcan_round_trip_with_fd_reader():
    cfg = BusConfig("socketcan", "vcan0")
    got = []
    async with FramePump.open(cfg) as pa, FramePump.open(cfg) as pb:
        assert pa.reader_mode == "fd"
        assert pa.echo_tag is None  # socketcan does not loop our own frames back
        pa.subscribe(0x181, got.append, node="amp1")
        for i in range(100):
            pb.send(can.Message(arbitration_id=0x181, data=bytes([i] * 7), is_extended_id=False))
        await until(lambda: len(got) == 100)  # backlog (if vcan ever refuses) is retried
        assert [m.data[0] for m in got] == list(range(100))
        assert pa.counters.own_echoes == 0
