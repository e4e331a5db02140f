"""The emulated SLCAN USB-CAN adapter (handbus.firmware_sim.slcan_adapter) against python-can's slcan host.

Host side: python-can's ``slcan`` interface (or raw bytes) on the pty slave. Adapter side:
``SlcanAdapterBus`` on the master, as NodeHost uses it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import os
import select
import threading
import time
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handbus.firmware_sim.slcan_adapter import BELL, OK, SlcanAdapterBus, encode_frame, open_pty

REFERENCE_RIG = Path(__file__).resolve().parents[2] / "rigs" / "reference.toml"
SAFETY_S = 5.0  # upper bound on any single wait; never an assertion on timing


def pump_adapter_until(adapter: SlcanAdapterBus, predicate) -> list[can.Message]:
    """Let the adapter handle host commands until ``predicate()``; returns frames it got."""
    frames = []
    deadline = time.monotonic() + SAFETY_S
    while not predicate():
        assert time.monotonic() < deadline, "adapter never reached the expected state"
        msg = adapter.recv(0.01)
        if msg is not None:
            frames.append(msg)
    return frames


def adapter_recv(adapter: SlcanAdapterBus) -> can.Message:
    msg = adapter.recv(SAFETY_S)
    assert msg is not None, "the adapter received no frame"
    return msg


@contextlib.contextmanager
def adapter_and_host(**host_kwargs):
    master, slave = open_pty()
    adapter = SlcanAdapterBus(master)
    host = can.Bus(interface="slcan", channel=slave, bitrate=1_000_000, sleep_after_open=0, **host_kwargs)
    try:
        pump_adapter_until(adapter, lambda: adapter.is_open)
        yield adapter, host
    finally:
        host.shutdown()
        adapter.shutdown()


@contextlib.contextmanager
def adapter_and_raw_slave():
    """The adapter plus the slave as a raw fd, for byte-exact host input and replies."""
    master, slave_path = open_pty()
    adapter = SlcanAdapterBus(master)
    slave = os.open(slave_path, os.O_RDWR | os.O_NOCTTY)
    try:
        yield adapter, slave
    finally:
        os.close(slave)
        adapter.shutdown()


def read_replies(adapter: SlcanAdapterBus, slave: int, count: int) -> list[bytes]:
    """The next ``count`` replies (each ending in CR or BELL) the adapter wrote to the host."""
    buf = b""
    replies: list[bytes] = []
    deadline = time.monotonic() + SAFETY_S
    while len(replies) < count:
        assert time.monotonic() < deadline, f"only {replies!r} of {count} replies arrived"
        adapter.recv(0)  # the adapter answers while it reads
        if select.select([slave], [], [], 0.01)[0]:
            buf += os.read(slave, 4096)
        while True:
            ends = [i for i in (buf.find(OK), buf.find(BELL)) if i >= 0]
            if not ends or len(replies) == count:
                break
            end = min(ends) + 1
            replies.append(buf[:end])
            buf = buf[end:]
    return replies


def open_raw(adapter: SlcanAdapterBus, slave: int) -> None:
    os.write(slave, b"S8\rO\r")
    assert read_replies(adapter, slave, 2) == [OK, OK]
    assert adapter.is_open and adapter.bitrate == 1_000_000


# -- python-can host <-> adapter ---------------------------------------------------------------

def test_python_can_open_sets_bitrate_and_opens_the_channel():
    with adapter_and_host() as (adapter, host):
        assert adapter.bitrate == 1_000_000
        sent = [line for line, _ in adapter.commands]
        assert b"S8" in sent and b"O" in sent
        assert (b"S8", OK) in adapter.commands and (b"O", OK) in adapter.commands
        assert adapter.malformed == 0
        with concurrent.futures.ThreadPoolExecutor(1) as pool:  # the host waits for the answers
            version = pool.submit(host.get_version, SAFETY_S)
            pump_adapter_until(adapter, version.done)
            serial = pool.submit(host.get_serial_number, SAFETY_S)
            pump_adapter_until(adapter, serial.done)
        assert version.result() == (10, 13) and serial.result() == "HB01"
        host.close()  # python-can's "C", also sent by its shutdown()
        pump_adapter_until(adapter, lambda: not adapter.is_open)


@st.composite
def classic_frames(draw) -> can.Message:
    extended = draw(st.booleans())
    arb_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    if draw(st.booleans()):
        return can.Message(arbitration_id=arb_id, is_extended_id=extended, is_remote_frame=True,
                           dlc=draw(st.integers(0, 8)))
    data = draw(st.binary(min_size=0, max_size=8))
    return can.Message(arbitration_id=arb_id, is_extended_id=extended, data=data)


def same_frame(a: can.Message, b: can.Message) -> bool:
    return ((a.arbitration_id, a.is_extended_id, a.is_remote_frame, a.dlc, bytes(a.data))
            == (b.arbitration_id, b.is_extended_id, b.is_remote_frame, b.dlc, bytes(b.data)))


@pytest.fixture(scope="module")
def linked():
    with adapter_and_host() as pair:
        yield pair


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frame=classic_frames())
def test_host_frames_reach_the_adapter_unchanged(linked, frame):
    adapter, host = linked
    host.send(frame)
    got = adapter_recv(adapter)
    assert same_frame(got, frame), (got, frame)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frame=classic_frames())
def test_adapter_frames_reach_the_host_unchanged(linked, frame):
    adapter, host = linked
    adapter.send(frame)
    got = host.recv(SAFETY_S)
    assert got is not None and same_frame(got, frame), (got, frame)


def test_a_burst_of_frames_arrives_complete_and_in_order(linked):
    adapter, host = linked
    frames = [can.Message(arbitration_id=0x100 + i % 0x80, data=bytes([i & 0xFF] * (i % 9)),
                          is_extended_id=False) for i in range(300)]
    for frame in frames:
        host.send(frame)  # many lines per read on the adapter side
    got = [adapter_recv(adapter) for _ in frames]
    assert all(same_frame(g, f) for g, f in zip(got, frames))
    for frame in frames:
        adapter.send(frame)
    back = [host.recv(SAFETY_S) for _ in frames]
    assert all(b is not None and same_frame(b, f) for b, f in zip(back, frames))


# -- bad host input ----------------------------------------------------------------------------

MALFORMED = [
    b"hello",                  # unknown command
    b"t12",                    # too short
    b"t1232AB",                # dlc 2, one data byte
    b"t1231ABCD",              # dlc 1, two data bytes
    b"t12G1AB",                # bad hex in the id
    b"t1231AG",                # bad hex in the data
    b"t 121AB",                # python's int() would accept the space; the adapter must not
    b"t8001AB",                # 0x800 is not an 11-bit id
    b"t1239" + b"00" * 9,      # dlc 9
    b"T1234567",               # extended id cut short
    b"T200000000",             # over 29 bits
    b"r1239",                  # remote with dlc 9
    b"r12311",                 # remote with data
    b"\xff\xfe\x00",           # binary noise
    b"S9",                     # no such bit rate code
    b"Z2",
    b"M1234",
    b"t123" + b"A" * 100,      # over-long line: one BELL, not one per read
]


def test_malformed_lines_get_bell_and_later_frames_still_work():
    with adapter_and_raw_slave() as (adapter, slave):
        open_raw(adapter, slave)
        for line in MALFORMED:
            os.write(slave, line + b"\r")
        assert read_replies(adapter, slave, len(MALFORMED)) == [BELL] * len(MALFORMED)
        assert adapter.malformed == len(MALFORMED)
        # a frame split across writes, and one right after it in the same write
        os.write(slave, b"t12")
        adapter.recv(0)
        os.write(slave, b"32ABCD\rT1ABCDEF00\r")
        first, second = adapter_recv(adapter), adapter_recv(adapter)
        assert (first.arbitration_id, bytes(first.data), first.is_extended_id) == (0x123, b"\xab\xcd", False)
        assert (second.arbitration_id, second.dlc, second.is_extended_id) == (0x1ABCDEF0, 0, True)
        assert read_replies(adapter, slave, 2) == [b"z\r", b"Z\r"]
        assert adapter.malformed == len(MALFORMED) and adapter.frames_from_host == 2


def test_configuration_commands_answer_like_a_lawicel_adapter():
    with adapter_and_raw_slave() as (adapter, slave):
        os.write(slave, b"O\r")  # no bit rate yet
        assert read_replies(adapter, slave, 1) == [BELL]
        os.write(slave, b"t1230\r")  # channel closed: refused, not delivered
        assert read_replies(adapter, slave, 1) == [BELL]
        adapter.send(can.Message(arbitration_id=0x701, data=b"\x7f", is_extended_id=False))
        assert adapter.dropped_closed == 1 and adapter.frames_to_host == 0
        os.write(slave, b"V\rN\rF\rs031C\rZ1\rM00000000\rmFFFFFFFF\rO\r")
        assert read_replies(adapter, slave, 8) == [b"V1013\r", b"NHB01\r", BELL, OK, OK, OK, OK, OK]
        assert adapter.bitrate == 125_000 and adapter.timestamps  # BTR 03 1C is 125 kbit/s
        os.write(slave, b"S8\rZ0\rO\rF\r")  # all but F need a closed channel
        assert read_replies(adapter, slave, 4) == [BELL, BELL, BELL, b"F00\r"]
        adapter.send(can.Message(arbitration_id=0x701, data=b"\x7f", is_extended_id=False))
        line = read_replies(adapter, slave, 1)[0]
        assert line.startswith(b"t70117F") and len(line) == len(b"t70117F") + 4 + 1  # + ms stamp
        assert adapter.rejected == 6 and adapter.malformed == 0
        os.write(slave, b"C\rL\rt1230\r")  # listen only: the host may not transmit
        assert read_replies(adapter, slave, 3) == [OK, OK, BELL]
        assert adapter.is_open and adapter.listen_only and adapter.frames_from_host == 0


def test_a_host_that_stops_reading_never_blocks_the_adapter():
    with adapter_and_raw_slave() as (adapter, slave):
        open_raw(adapter, slave)
        frame = can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False)
        for _ in range(5000):  # ~110 kB: more than the pty plus the adapter's buffer
            adapter.send(frame)
        assert adapter.dropped_overrun > 0
        assert adapter.frames_to_host + adapter.dropped_overrun == 5000
        expected = adapter.frames_to_host * encode_frame(frame)
        got = b""
        deadline = time.monotonic() + SAFETY_S
        while len(got) < len(expected):  # every accepted line arrives whole
            assert time.monotonic() < deadline
            adapter.recv(0)
            if select.select([slave], [], [], 0.01)[0]:
                got += os.read(slave, 65536)
        assert got == expected
        os.write(slave, b"F\r")
        assert read_replies(adapter, slave, 1) == [b"F08\r"]  # data overrun flag


def test_host_hang_up_closes_the_channel_and_a_new_host_can_open_it():
    master, slave_path = open_pty()
    adapter = SlcanAdapterBus(master)
    try:
        first = os.open(slave_path, os.O_RDWR | os.O_NOCTTY)
        open_raw(adapter, first)
        os.close(first)  # gone without "C", like an unplugged cable
        pump_adapter_until(adapter, lambda: not adapter.is_open)
        host = can.Bus(interface="slcan", channel=slave_path, bitrate=500_000, sleep_after_open=0)
        try:
            pump_adapter_until(adapter, lambda: adapter.is_open)
            assert adapter.bitrate == 500_000
            adapter.send(can.Message(arbitration_id=0x1FF, data=b"\x01", is_extended_id=False))
            got = host.recv(SAFETY_S)
            assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x1FF, b"\x01")
        finally:
            host.shutdown()
    finally:
        adapter.shutdown()


def test_shutdown_wakes_a_waiting_recv_and_is_idempotent():
    master, _ = open_pty()
    adapter = SlcanAdapterBus(master)
    outcome = []

    def wait_forever():
        try:
            outcome.append(adapter.recv(None))
        except can.CanOperationError as exc:
            outcome.append(exc)

    waiter = threading.Thread(target=wait_forever, daemon=True)
    waiter.start()
    time.sleep(0.05)  # let it reach select(); the test holds without this too
    adapter.shutdown()
    adapter.shutdown()
    waiter.join(SAFETY_S)
    assert not waiter.is_alive()
    assert len(outcome) == 1 and isinstance(outcome[0], can.CanOperationError)
    with pytest.raises(OSError):
        os.fstat(master)  # the adapter closed the master it owned
    with pytest.raises(can.CanOperationError):
        adapter.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))


def test_encode_frame_refuses_what_classic_slcan_cannot_carry():
    with pytest.raises(can.CanOperationError, match="11 bits"):
        encode_frame(can.Message(arbitration_id=0x800, is_extended_id=False))
    with pytest.raises(can.CanOperationError, match="FD"):
        encode_frame(can.Message(arbitration_id=0x10, is_fd=True, data=bytes(12), is_extended_id=False))
    assert encode_frame(can.Message(arbitration_id=0x1F, dlc=2, is_remote_frame=True, is_extended_id=True)) == b"R0000001F2\r"


# -- end to end: reference rig behind the emulated adapter ---------------------------------------

async def test_reference_rig_over_slcan_answers_sdo_and_sends_heartbeats():
    from handbus.devices.network.sdo_client import SdoClient
    from handbus.firmware_sim.assembly import build_emulated_rig
    from handbus.bus import BusConfig, FramePump, open_bus
    from handbus.protocol.eds import packaged_eds
    from handbus.rig_file import load_rig

    master, slave = open_pty()
    spec = load_rig(REFERENCE_RIG).with_bus(interface="slcan", channel=slave, options={})
    rig = build_emulated_rig(spec, bus=SlcanAdapterBus(master))
    rig.start()
    try:
        cfg = BusConfig(interface="slcan", channel=slave, bitrate=1_000_000, options={"sleep_after_open": 0})
        heartbeats = []
        async with FramePump(open_bus(cfg), bitrate=cfg.bitrate, owns_bus=True) as pump:
            pump.subscribe(0x701, heartbeats.append, node="gripper")
            sdo = SdoClient(pump, 1, od=packaged_eds("servo_amp.eds", 1), timeout_s=2.0)
            assert await sdo.read(0x1000) == 0x00020192  # device type of the servo amp
            async with asyncio.timeout(SAFETY_S):
                while not heartbeats:
                    await asyncio.sleep(0.005)
            assert bytes(heartbeats[-1].data) in (b"\x7f", b"\x00")  # pre-operational (or boot-up)
            sdo.close()
        assert rig.frames_in >= 1 and rig.bus.frames_from_host >= 1
        assert rig.bus.malformed == 0
    finally:
        rig.stop()
        rig.bus.shutdown()
