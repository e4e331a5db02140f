"""FramePump on virtual buses and on small fake interfaces (full queues, error frames)."""

from __future__ import annotations

import asyncio
import errno
import itertools
import queue
import socket
import threading

import can
import pytest

from handbus.bus import BusErrorKind, FramePump
from handbus.bus.frame_bits import message_bits

_channels = itertools.count()


def virtual_pair():
    name = f"test_bus_pump_{next(_channels)}"
    return can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)


def std(aid: int, data: bytes = b"\x00" * 8) -> can.Message:
    return can.Message(arbitration_id=aid, data=data, is_extended_id=False)


async def until(predicate, timeout: float = 5.0) -> None:
    """Wait until predicate() holds; the timeout is only a safety limit."""
    async with asyncio.timeout(timeout):
        while not predicate():
            await asyncio.sleep(0.001)


def pump_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("handbus-pump-rx")]


class FlakyBus(can.BusABC):
    """A bus whose transmit queue is 'full' (ENOBUFS, as socketcan says) on demand."""

    def __init__(self, fail_first: int = 0, fd: int | None = None, **kwargs) -> None:
        super().__init__(channel="flaky", **kwargs)
        self.fail_remaining = fail_first  # fail this many sends
        self.full = False  # or fail until cleared
        self.sent: list[can.Message] = []
        self.attempts = 0
        self.rx: queue.Queue = queue.Queue()
        self._fd = fd

    def send(self, msg, timeout=None):
        self.attempts += 1
        if self.full or self.fail_remaining > 0:
            self.fail_remaining = max(0, self.fail_remaining - 1)
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        try:
            item = self.rx.get(timeout=timeout)
        except queue.Empty:
            return None, False
        if isinstance(item, Exception):
            raise item
        return item, False

    def fileno(self):
        if self._fd is None:
            raise NotImplementedError
        return self._fd


def tx_accounted(pump: FramePump) -> int:
    c = pump.counters
    return c.frames_out + c.tx_dropped + c.tx_errors + c.tx_backlog


# ------------------------------------------------------------------ virtual bus


async def test_round_trip_dispatch_and_counters():
    a, b = virtual_pair()
    got_ft, got_amp = [], []
    async with FramePump(a) as pa, FramePump(b) as pb:
        assert pa.reader_mode == "thread"  # virtual has no fileno
        pa.subscribe(0x101, got_ft.append, node="ft0")
        pa.subscribe(0x181, got_amp.append, node="amp1")
        pa.subscribe(0x101, got_amp.append, node="ext", extended=True)  # a different id
        for i in range(50):
            assert pb.send(std(0x101, bytes([i] * 8)), node="host")
            assert pb.send(std(0x181, bytes([i] * 7)), node="host")
        pb.send(std(0x555, b"\x01"))
        await until(lambda: len(got_ft) == 50 and len(got_amp) == 50 and pa.counters.unhandled == 1)

        assert [m.data[0] for m in got_ft] == list(range(50))  # order kept
        c = pa.counters
        assert c.frames_in == 101
        assert c.nodes["ft0"].frames_in == 50 and c.nodes["amp1"].frames_in == 50
        assert c.nodes["ext"].frames_in == 0
        assert c.unhandled_ids == {0x555: 1}
        bits = sum(message_bits(m) for m in got_ft + got_amp) + message_bits(std(0x555, b"\x01"))
        assert c.bits_in == bits
        assert pb.counters.frames_out == 101 and pb.counters.bits_out == bits
        assert pb.counters.nodes["host"].frames_out == 100
        assert c.bus_load() > 0
    a.shutdown()
    b.shutdown()


async def test_one_owner_per_id_and_unsubscribe():
    a, b = virtual_pair()
    pump = FramePump(a)
    off = pump.subscribe(0x181, lambda m: None, node="amp1")
    with pytest.raises(ValueError, match="already owned by node 'amp1'"):
        pump.subscribe(0x181, lambda m: None, node="amp2")
    assert pump.owner(0x181) == "amp1"
    off()
    assert pump.owner(0x181) is None
    pump.subscribe(0x181, print, node="amp2")
    pump.subscribe(0x281, print, node="amp2")
    assert pump.unsubscribe(0x181) is print
    assert pump.unsubscribe_node("amp2") == 1
    with pytest.raises(ValueError, match="out of range"):
        pump.subscribe(0x800, print, node="x", extended=False)
    pump.close()
    a.shutdown()
    b.shutdown()


async def test_raising_callback_does_not_kill_the_pump(caplog):
    a, b = virtual_pair()
    good = []

    def bad(msg):
        raise RuntimeError("driver bug")

    async with FramePump(a) as pa, FramePump(b) as pb:
        pa.subscribe(0x101, bad, node="broken")
        pa.subscribe(0x102, good.append, node="fine")
        for _ in range(20):
            pb.send(std(0x101))
            pb.send(std(0x102))
        await until(lambda: len(good) == 20 and pa.counters.callback_errors == 20)
        assert pa.counters.nodes["broken"].callback_errors == 20
        assert pa.counters.nodes["broken"].frames_in == 20
    assert "driver bug" in caplog.text
    # logged on the first failure and at 10, not 20 times
    assert caplog.text.count("callback of node 'broken'") == 2
    a.shutdown()
    b.shutdown()


async def test_malformed_frames_reach_their_owner():
    a, b = virtual_pair()
    got = []
    async with FramePump(a) as pa, FramePump(b) as pb:
        pa.subscribe(0x701, got.append, node="n")
        pb.send(can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False))
        pb.send(can.Message(arbitration_id=0x701, dlc=8, data=b"\x05", is_extended_id=False, check=False))
        pb.send(can.Message(arbitration_id=0x701, data=b"", is_extended_id=False))
        pb.send(can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True))
        await until(lambda: len(got) == 3 and pa.counters.unhandled == 1)
    assert got[0].is_remote_frame and got[1].dlc == 8 and got[2].dlc == 0
    assert pa.counters.unhandled_ids == {0x1ABCDEF | 0x80000000: 1}
    a.shutdown()
    b.shutdown()


async def test_error_frames_go_to_error_subscribers():
    a, b = virtual_pair()
    errors, frames, taps = [], [], []
    async with FramePump(a) as pa, FramePump(b) as pb:
        pa.subscribe_errors(errors.append)
        pa.subscribe_unhandled(frames.append)
        pa.subscribe_all(taps.append)
        bus_off = can.Message(arbitration_id=0x040 | 0x004, is_error_frame=True, data=bytes([0, 0x20, 0, 0, 0, 0, 255, 0]))
        b.send(bus_off)  # as SocketCAN would deliver it
        pa.dispatch(can.Message(arbitration_id=0x020, is_error_frame=True, data=bytes(8)))
        await until(lambda: len(errors) == 2)
    kinds = set().union(*(e.kinds for e in errors))
    assert {BusErrorKind.BUS_OFF, BusErrorKind.ERROR_PASSIVE, BusErrorKind.NO_ACK} <= kinds
    assert pa.counters.error_frames == 2 and pa.counters.errors[BusErrorKind.NO_ACK] == 1
    assert pa.counters.frames_in == 0 and pa.counters.bits_in == 0  # not wire frames
    assert frames == [] and taps == []
    a.shutdown()
    b.shutdown()


async def test_clean_shutdown_leaves_no_threads():
    a, b = virtual_pair()
    pump = FramePump(a, owns_bus=True)
    pump.start()
    pump.start()  # idempotent
    assert len(pump_threads()) == 1
    await pump.stop()
    await pump.stop()  # idempotent
    pump.close()
    assert pump_threads() == []
    assert a._is_shutdown
    with pytest.raises(RuntimeError, match="make a new one"):
        pump.start()
    assert pump.send(std(0x101)) is False
    assert pump.counters.tx_dropped == 1
    b.shutdown()


def test_start_needs_a_running_loop():
    a, b = virtual_pair()
    with pytest.raises(RuntimeError, match="running asyncio loop"):
        FramePump(a).start()
    a.shutdown()
    b.shutdown()


async def test_echo_dropping_fallback_on_virtual_with_own_messages():
    name = f"test_bus_pump_{next(_channels)}"
    a = can.Bus(interface="virtual", channel=name, receive_own_messages=True)
    b = can.Bus(interface="virtual", channel=name)
    got = []
    async with FramePump(a, drop_own_echoes=True) as pa, FramePump(b) as pb:
        assert pa.echo_tag is None  # not udp_multicast: fingerprints
        pa.subscribe(0x101, got.append, node="n")
        pa.send(std(0x101, b"\x01"))
        pb.send(std(0x101, b"\x02"))
        await until(lambda: len(got) == 1 and pa.counters.own_echoes == 1)
    assert bytes(got[0].data) == b"\x02"
    a.shutdown()
    b.shutdown()


# ------------------------------------------------------------ full transmit queue


async def test_enobufs_backlog_is_retried_and_nothing_is_lost():
    bus = FlakyBus(fail_first=5)
    async with FramePump(bus, tx_backlog=64) as pump:
        results = [pump.send(std(0x201, bytes([i]))) for i in range(20)]
        assert results == [False] * 20  # the first one met a full queue, the rest queued behind
        assert pump.counters.tx_backlog == 20
        await until(lambda: len(bus.sent) == 20)
        assert [m.data[0] for m in bus.sent] == list(range(20))  # in order
        c = pump.counters
        assert c.tx_queue_full == 20 and c.tx_dropped == 0 and c.frames_out == 20
        assert c.tx_backlog == 0 and c.tx_backlog_max == 20
        assert pump.send(std(0x201)) is True  # queue free again: straight through
        assert tx_accounted(pump) == 21
    bus.shutdown()


async def test_backlog_overflow_drops_the_oldest():
    bus = FlakyBus()
    bus.full = True
    async with FramePump(bus, tx_backlog=4) as pump:
        for i in range(10):
            pump.send(std(0x201, bytes([i])))
        c = pump.counters
        assert c.tx_dropped == 6 and c.tx_backlog == 4
        bus.full = False
        await until(lambda: len(bus.sent) == 4)
        assert [m.data[0] for m in bus.sent] == [6, 7, 8, 9]
        assert tx_accounted(pump) == 10
    bus.shutdown()


async def test_backlog_with_a_writable_fd_falls_back_to_the_timer():
    # a socketpair end is always writable, like a socketcan socket whose qdisc is full
    s1, s2 = socket.socketpair()
    bus = FlakyBus(fail_first=3, fd=s1.fileno())
    try:
        async with FramePump(bus, reader="thread") as pump:
            pump.send(std(0x201, b"\x01"))
            pump.send(std(0x201, b"\x02"))
            await until(lambda: len(bus.sent) == 2)
            assert [m.data[0] for m in bus.sent] == [1, 2]
            assert not pump._writer_on
    finally:
        bus.shutdown()
        s1.close()
        s2.close()


async def test_send_wait_resolves_when_the_backlog_drains():
    bus = FlakyBus(fail_first=2)
    async with FramePump(bus) as pump:
        ok = await asyncio.wait_for(pump.send_wait(std(0x201, b"\x07"), node="amp1"), 5)
        assert ok and bus.sent[0].data[0] == 7
        assert pump.counters.nodes["amp1"].frames_out == 1
    bus.shutdown()


async def test_stop_counts_what_is_left_in_the_backlog():
    bus = FlakyBus()
    bus.full = True
    pump = FramePump(bus)
    pump.start()
    for i in range(3):
        pump.send(std(0x201, bytes([i])))
    waiter = asyncio.ensure_future(pump.send_wait(std(0x201, b"\x09")))
    await asyncio.sleep(0)
    await pump.stop(drain_timeout=0.01)
    assert await waiter is False
    assert pump.counters.tx_dropped == 4 and pump.counters.tx_backlog == 0
    assert tx_accounted(pump) == 4
    bus.shutdown()


async def test_other_send_failures_are_counted_not_retried():
    class Broken(FlakyBus):
        def send(self, msg, timeout=None):
            self.attempts += 1
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)

    bus = Broken()
    async with FramePump(bus) as pump:
        assert pump.send(std(0x201)) is False
        assert pump.counters.tx_errors == 1 and pump.counters.tx_backlog == 0
        assert await pump.send_wait(std(0x201)) is False
        await asyncio.sleep(0.01)
        assert bus.attempts == 2
    bus.shutdown()


async def test_receive_failures_and_junk_are_counted():
    bus = FlakyBus()
    got = []
    async with FramePump(bus, poll_interval=0.01) as pump:
        pump.subscribe(0x101, got.append, node="n")
        bus.rx.put(can.CanOperationError("could not unpack received message"))
        bus.rx.put(std(0x101))
        await until(lambda: len(got) == 1 and pump.counters.malformed == 1)
        pump.dispatch(object())  # not even a Message
        pump.dispatch(can.Message(arbitration_id=None, check=False))
        assert pump.counters.malformed == 3
        bus.rx.put(std(0x101))
        await until(lambda: len(got) == 2)
    bus.shutdown()


def test_a_batch_with_junk_in_it_still_dispatches_every_frame():
    # the batch path counts bits for the whole batch at once; one unusable object must not
    # cost the frames around it (the pump falls back to frame-by-frame for that batch)
    bus, _other = virtual_pair()
    try:
        pump = FramePump(bus)
        got = []
        pump.subscribe(0x101, got.append, node="n")
        good = [std(0x101, bytes(range(8))), std(0x101, b"\x01"), std(0x101, b"\xff" * 8)]
        odd_stamp = std(0x101)
        odd_stamp.timestamp = "not a time"  # a Message python-can let through unchecked
        pump._dispatch_batch([good[0], object(), good[1], odd_stamp, good[2]])
        assert got == good
        c = pump.counters
        assert c.malformed == 2
        assert c.nodes["n"].frames_in == 3
        # the odd-stamped frame had been counted before its timestamp failed, as frame by frame
        assert c.bits_in == sum(message_bits(m) for m in good) + message_bits(odd_stamp)
        pump._dispatch_batch(good)  # and a clean batch after it takes the batch path
        assert got == good + good and c.nodes["n"].bits_in == 2 * sum(message_bits(m) for m in good)
        pump.close()
    finally:
        bus.shutdown()
        _other.shutdown()
