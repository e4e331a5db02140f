"""The in-process link (handbus.bus.in_process): what the host sends reaches the device end's
handler on the sending thread; what the device end sends waits at the host end, readable
through its fd, and the frame pump reads it as it reads a socket. With an emulated rig on the
device end (NodeHost, lock-step), a SYNC is answered before the host's send returns."""

from __future__ import annotations

import asyncio
import threading
import time

import can
import pytest

from handbus.bus import FramePump
from handbus.bus.in_process import InProcessBus, in_process_pair
from handbus.firmware_sim.assembly import build_emulated_rig, build_world
from handbus.protocol.cob_id import SYNC_ID
from handbus.rig_file import load_rig


def test_a_host_frame_reaches_the_device_handler_on_the_sending_thread_as_a_stamped_copy():
    host, device = in_process_pair()
    seen = []
    device.on_frame = lambda msg: seen.append((msg, threading.current_thread()))
    sent = can.Message(arbitration_id=0x201, data=b"\x01\x02", is_extended_id=False)
    before = time.time()
    host.send(sent)
    sent.data[0] = 0xFF                                  # the sender reuses its Message
    (msg, thread), = seen
    assert thread is threading.current_thread()
    assert msg is not sent and bytes(msg.data) == b"\x01\x02" and msg.arbitration_id == 0x201
    assert msg.timestamp >= before
    assert host.waiting == 0 and device.waiting == 0   # nothing queued: handled
    host.shutdown(), device.shutdown()


def test_device_frames_queue_at_the_host_end_in_order_and_its_fd_says_so():
    import select
    host, device = in_process_pair()
    assert select.select([host.fileno()], [], [], 0)[0] == []
    for i in range(3):
        device.send(can.Message(arbitration_id=0x180 + i, data=bytes([i]), is_extended_id=False))
    assert select.select([host.fileno()], [], [], 0)[0] == [host.fileno()]
    assert [host.recv(0).arbitration_id for _ in range(3)] == [0x180, 0x181, 0x182]
    assert host.recv(0) is None
    assert select.select([host.fileno()], [], [], 0)[0] == []     # drained: not readable
    assert host.recv(0.01) is None                                  # a timed wait returns empty
    host.shutdown(), device.shutdown()


def test_a_closed_link_refuses_to_send_saying_so():
    host, device = in_process_pair()
    device.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        host.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    host.shutdown()
    assert isinstance(host, InProcessBus)


async def test_the_frame_pump_reads_the_host_end_with_its_fd_reader():
    host, device = in_process_pair()
    pump = FramePump(host)
    got = []
    async with pump:
        assert pump.reader_mode == "fd"
        pump.subscribe(0x181, lambda msg: got.append(bytes(msg.data)), node="test")
        for i in range(5):
            device.send(can.Message(arbitration_id=0x181, data=bytes([i]), is_extended_id=False))
        for _ in range(100):
            if len(got) == 5:
                break
            await asyncio.sleep(0.01)
    assert got == [bytes([i]) for i in range(5)]
    host.shutdown(), device.shutdown()


async def test_read_queued_dispatches_what_waits_at_the_host_end_without_a_turn_of_the_loop():
    host, device = in_process_pair()
    pump = FramePump(host)
    got = []
    async with pump:
        pump.subscribe(0x181, lambda msg: got.append(bytes(msg.data)), node="test")
        for i in range(3):
            device.send(can.Message(arbitration_id=0x181, data=bytes([i]), is_extended_id=False))
        pump.read_queued()                       # no await between the sends and here
        assert got == [bytes([i]) for i in range(3)]
        assert host.waiting == 0 and pump.counters.frames_in == 3
        pump.read_queued()                       # nothing waits: nothing happens
        assert len(got) == 3
        await asyncio.sleep(0.02)                # and the loop's reader finds nothing twice
        assert len(got) == 3 and pump.counters.frames_in == 3
    host.shutdown(), device.shutdown()


async def test_a_lock_step_step_in_process_returns_with_this_syncs_answers_dispatched():
    from handbus.experiments.runner import open_rig
    emu = await open_rig()
    try:
        await emu.prepare()
        rig = emu.rig
        before = rig.sync_stats.syncs
        frames = rig.pump.counters.frames_in
        for _ in range(20):
            await rig.step()
        assert rig.sync_stats.syncs == before + 20
        assert rig.sync_stats.step_timeouts == 0 and rig.sync_stats.late_samples == 0
        assert rig.pump.counters.frames_in > frames
    finally:
        await emu.close()


def test_an_emulated_rig_answers_a_sync_inside_the_hosts_send_and_beats_while_the_host_is_quiet():
    spec = load_rig("reference")
    host_end, device_end = in_process_pair()
    world = build_world(spec)
    emulator = build_emulated_rig(spec, bus=device_end, world=world)
    emulator.start()
    try:
        # heartbeats come from the idle wall-clock ticks: nothing is sent to the rig
        deadline = time.monotonic() + 5.0
        heard = set()
        while time.monotonic() < deadline and len(heard) < len(spec.nodes):
            msg = host_end.recv(0.05)
            if msg is not None and 0x701 <= msg.arbitration_id <= 0x77F:
                heard.add(msg.arbitration_id - 0x700)
        assert heard == {n.node_id for n in spec.nodes}
        t0 = world.time
        while host_end.recv(0) is not None:
            pass
        host_end.send(can.Message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False))
        # stepped one period and answered before send returned (pre-operational nodes send
        # no PDOs, but the world moved on)
        assert world.time == pytest.approx(t0 + spec.clock.period_s)
        assert emulator.clock.stats.syncs == 1
    finally:
        emulator.stop()
        host_end.shutdown(), device_end.shutdown()
