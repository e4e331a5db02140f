"""TactileArray against a scripted peer array on a python-can virtual bus (docs/protocol.md).

The peer answers START/STOP/READ_SERIAL/READ_STATUS/READ_SCALE per the protocol (or, as
older firmware, READ_SCALE with UNKNOWN_COMMAND) and sends the image segments the tests build
with handbus.protocol.tactile; the host side is the real FramePump.
"""

from __future__ import annotations

import asyncio
import random
import struct
import uuid
from types import SimpleNamespace

import can
import numpy as np

from handbus.protocol.tactile_layout import PRESSURE_LSB_PA
import pytest

from handbus.devices.tactile import CommandRejected, CommandTimeout, StreamError, TactileArray, TactileError
from handbus.devices.interfaces import PressureImage, TactileSensor
from handbus.bus import FramePump
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import FtCommand, FtResult, decode_command, encode_response
from handbus.protocol.tactile import TACTILE_COMMANDS, split_image
from handbus.protocol.tactile_layout import TAXEL_COUNT, TAXEL_ROW_COL

NODE = 9
SAFETY_S = 5.0  # safety limit only; nothing asserts on how long anything took
PITCH = 0.003


class PeerArray:
    """A scripted tactile array: answers its four commands, sends the segments it is told.

    Its Notifier set-up and close() are test_dev_ft_board.PeerBoard's; each test module keeps
    its own peer, since the two boards' commands and streams are nothing alike."""

    def __init__(self, bus: can.BusABC, node_id: int, *, serial: int, loop):
        self.bus = bus
        self.serial = serial
        self.streaming = False
        self.silent = False
        self.forced_result: int | None = None  # answer the next command with this result
        self.scale: int | None = 500           # READ_SCALE's answer (Pa); None: older firmware
        self.commands: list = []
        self.counter = 0
        self._command_id = cob_id(Function.TACTILE_COMMAND, node_id)
        self._response_id = cob_id(Function.TACTILE_RESPONSE, node_id)
        self.segment_id = cob_id(Function.TACTILE_SEGMENT, node_id)
        self._notifier = can.Notifier(bus, [self._on_message], timeout=0.05, loop=loop)

    def close(self) -> None:
        self._notifier.stop(timeout=1.0)

    def _on_message(self, msg: can.Message) -> None:
        if msg.arbitration_id != self._command_id:
            return
        cmd, arg, _value = command = decode_command(bytes(msg.data))
        self.commands.append(command)
        if self.silent:
            return
        result, value = FtResult.OK, 0
        if cmd not in TACTILE_COMMANDS:
            result = FtResult.UNKNOWN_COMMAND
        elif cmd == FtCommand.START_STREAM:
            self.streaming = True
        elif cmd == FtCommand.STOP_STREAM:
            self.streaming = False
        elif cmd == FtCommand.READ_SERIAL:
            value = self.serial
        elif cmd == FtCommand.READ_STATUS:
            value = int(self.streaming)
        elif cmd == FtCommand.READ_SCALE:
            if self.scale is None:
                result = FtResult.UNKNOWN_COMMAND
            else:
                value = self.scale
        if self.forced_result is not None:
            result, value, self.forced_result = self.forced_result, 0, None
        self.send_raw(self._response_id, encode_response(cmd, result, arg, value))

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def send_image(self, codes: bytes, *, counter: int | None = None, segments=None) -> int:
        counter = self.counter if counter is None else counter
        payloads = split_image(counter, bytes(codes))
        for index in (range(len(payloads)) if segments is None else segments):
            self.send_raw(self.segment_id, payloads[index])
        self.counter = (counter + 1) & 0xFF
        return counter


async def until(condition) -> None:
    async with asyncio.timeout(SAFETY_S):
        while not condition():
            await asyncio.sleep(0.002)


@pytest.fixture
async def rig():
    channel = f"test-tactile-{uuid.uuid4()}"
    host_bus = can.Bus(interface="virtual", channel=channel)
    peer_bus = can.Bus(interface="virtual", channel=channel)
    peer = PeerArray(peer_bus, NODE, serial=77001, loop=asyncio.get_running_loop())
    try:
        async with FramePump(host_bus) as pump:
            array = TactileArray(pump, NODE, name="tactile_left")
            yield SimpleNamespace(pump=pump, peer=peer, array=array)
            array.close()
    finally:
        peer.close()
        host_bus.shutdown()
        peer_bus.shutdown()


@pytest.fixture
async def streaming(rig):
    await rig.array.start()
    return rig


def single_taxel(index: int, code: int) -> bytes:
    codes = bytearray(TAXEL_COUNT)
    codes[index] = code
    return bytes(codes)


def taxel_at(row: int, col: int) -> int:
    """Index of the taxel at (row, col): row-major over the 10 x 9 grid minus its corners."""
    index = 0
    for r in range(9):
        for c in range(10):
            if (r, c) in {(0, 0), (0, 9), (8, 0), (8, 9)}:
                continue
            if (r, c) == (row, col):
                return index
            index += 1
    raise AssertionError("no such taxel")


async def test_commands_round_trip(rig):
    array, peer = rig.array, rig.peer
    assert await array.read_serial() == 77001
    assert tuple(await array.read_status()) == (False, False)
    await array.start()
    assert peer.streaming and array.streaming
    assert (await array.read_status()).streaming
    await array.stop()
    assert not peer.streaming and not array.streaming
    assert [(c.command, c.argument) for c in peer.commands] == [
        (0x06, 0), (0x07, 0), (0x01, 0), (0x07, 0), (0x02, 0)]


async def test_command_errors(rig):
    rig.peer.silent = True
    with pytest.raises(CommandTimeout, match="tactile_left: no response to START_STREAM"):
        await rig.array.start()
    assert not rig.array.streaming
    rig.peer.silent = False
    # a late answer arriving with nothing in flight is ignored, not kept for later
    rig.peer.send_raw(cob_id(Function.TACTILE_RESPONSE, NODE), encode_response(0x06, 0, 0, 1234))
    await until(lambda: rig.array.stray_responses == 1)
    rig.peer.forced_result = FtResult.UNKNOWN_COMMAND
    with pytest.raises(CommandRejected, match="READ_SERIAL failed: unknown command") as info:
        await rig.array.read_serial()
    assert info.value.result == FtResult.UNKNOWN_COMMAND
    assert await rig.array.read_serial() == 77001


async def test_whole_images_are_assembled_in_any_segment_order(streaming):
    array, peer = streaming.array, streaming.peer
    received = []
    array.add_listener(received.append)
    rng = random.Random(3)
    codes = bytes(rng.randrange(256) for _ in range(TAXEL_COUNT))
    order = list(range(15))
    rng.shuffle(order)
    peer.send_image(codes, counter=200, segments=order)
    await until(lambda: len(received) == 1)
    image = received[0]
    assert image.counter == 200 and image.codes == codes
    np.testing.assert_array_equal(image.pressure, np.frombuffer(codes, np.uint8) * PRESSURE_LSB_PA)
    grid = image.grid()
    assert grid.shape == (9, 10)
    assert grid[0, 0] == grid[0, 9] == grid[8, 0] == grid[8, 9] == 0.0
    assert grid[0, 1] == codes[0] * PRESSURE_LSB_PA and grid[8, 8] == codes[85] * PRESSURE_LSB_PA
    assert array.latest is image
    assert isinstance(array, TactileSensor) and isinstance(image, PressureImage) and not array.faulted


async def test_torn_images_are_dropped_and_counted(streaming):
    array, peer = streaming.array, streaming.peer
    received = []
    array.add_listener(received.append)
    peer.send_image(single_taxel(0, 10), counter=1, segments=range(10))  # segments 10-14 lost
    peer.send_image(single_taxel(1, 20), counter=2)
    peer.send_image(single_taxel(2, 30), counter=5)                      # 3 and 4 lost entirely
    peer.send_image(single_taxel(3, 40), counter=6, segments=[0, 1, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 14])
    await until(lambda: len(received) == 3)
    assert [image.counter for image in received] == [2, 5, 6]
    assert int(np.argmax(received[0].pressure)) == 1  # nothing of image 1 leaked into image 2
    c = array.counters
    assert (c.images, c.torn_images, c.lost_images, c.duplicate_segments) == (3, 1, 2, 2)


async def test_force_and_centre_of_pressure_of_loaded_taxels(streaming):
    array, peer = streaming.array, streaming.peer
    received = []
    array.add_listener(received.append)
    k = taxel_at(0, 1)  # top row, second column
    peer.send_image(single_taxel(k, 100))  # 100 codes = 50 kPa on one 3 x 3 mm taxel
    j = taxel_at(4, 7)
    both = bytearray(single_taxel(k, 50))
    both[j] = 150
    peer.send_image(bytes(both))
    peer.send_image(single_taxel(j, 1))     # 0.5 kPa on one taxel: 4.5 mN, below the CoP threshold
    await until(lambda: len(received) == 3)
    one, two, faint = received
    assert one.total_force == pytest.approx(100 * PRESSURE_LSB_PA * PITCH * PITCH, rel=1e-12)  # 0.45 N
    xk, yk = (1 - 4.5) * PITCH, (4 - 0) * PITCH      # x along columns, y up, origin at pad centre
    xj, yj = (7 - 4.5) * PITCH, (4 - 4) * PITCH
    assert one.centre_of_pressure == pytest.approx((xk, yk), abs=1e-12)
    assert two.total_force == pytest.approx(200 * PRESSURE_LSB_PA * PITCH * PITCH, rel=1e-12)
    assert two.centre_of_pressure == pytest.approx(((xk + 3 * xj) / 4, (yk + 3 * yj) / 4), abs=1e-12)
    assert tuple(TAXEL_ROW_COL[j]) == (4, 7)
    assert faint.total_force == pytest.approx(PRESSURE_LSB_PA * PITCH * PITCH, rel=1e-9)
    assert faint.centre_of_pressure is None


async def test_baseline_is_captured_from_whole_images_and_subtracted(streaming):
    array, peer = streaming.array, streaming.peer
    rng = np.random.default_rng(11)
    rest = rng.integers(2, 6, TAXEL_COUNT)
    sent = []

    async def stream():
        while True:
            codes = bytes((rest + rng.integers(-1, 2, TAXEL_COUNT)).astype(np.uint8))
            sent.append(codes)
            # every other image torn: the baseline must only use whole ones
            peer.send_image(codes, segments=range(15) if len(sent) % 2 else range(14))
            await asyncio.sleep(0.003)

    whole = []
    array.add_listener(whole.append)
    task = asyncio.create_task(stream())
    try:
        baseline = await array.capture_baseline(n=6, progress=False)
    finally:
        task.cancel()
    expected = np.mean([np.frombuffer(image.codes, np.uint8) * PRESSURE_LSB_PA for image in whole[:6]], axis=0)
    np.testing.assert_allclose(baseline, expected)
    assert all(image.codes in sent[::2] for image in whole[:6])
    np.testing.assert_allclose(array.baseline, baseline)

    loaded = (rest + 1).astype(np.uint8)
    loaded[10] = 80
    loaded[20] = 0  # below its baseline: clipped at 0, never negative pressure
    n = array.counters.images
    peer.send_image(bytes(loaded))
    await until(lambda: array.counters.images > n)
    image = array.latest
    expected_pressure = np.clip(loaded * PRESSURE_LSB_PA - baseline, 0.0, None)
    np.testing.assert_allclose(image.pressure, expected_pressure)
    assert image.pressure[20] == 0.0 and image.pressure.min() >= 0.0
    assert image.total_force == pytest.approx(expected_pressure.sum() * PITCH * PITCH)


async def test_baseline_needs_a_running_stream_and_says_when_images_stop(rig):
    with pytest.raises(StreamError, match="start the stream first"):
        await rig.array.capture_baseline(n=3, progress=False)
    await rig.array.start()
    with pytest.raises(StreamError, match="images stopped arriving"):
        await rig.array.capture_baseline(n=3, progress=False, timeout_s=0.2)
    assert rig.array.baseline is None


async def test_malformed_segments_are_counted_and_do_not_stop_the_pump(streaming):
    array, peer = streaming.array, streaming.peer
    good = split_image(42, single_taxel(5, 9))
    peer.send_raw(peer.segment_id, good[0])
    peer.send_raw(peer.segment_id, good[1][:7])                      # DLC 7
    # indices 15 and 255: the encoder refuses to make them, so pack them by hand
    peer.send_raw(peer.segment_id, struct.pack("<BB6s", 42, 15, b"\x01" * 6))
    peer.send_raw(peer.segment_id, struct.pack("<BB6s", 42, 255, b"\x01" * 6))
    for payload in good[1:]:
        peer.send_raw(peer.segment_id, payload)
    await until(lambda: array.counters.images == 1)
    assert array.counters.malformed_frames == 3
    assert array.counters.torn_images == 0
    assert array.latest.counter == 42 and array.latest.pressure[5] == 9 * PRESSURE_LSB_PA
    assert streaming.pump.counters.callback_errors == 0


# -- the array's own pressure LSB (READ_SCALE) ------------------------------------------------
async def test_configure_reads_the_serial_and_the_lsb_and_images_convert_with_it(rig):
    array, peer = rig.array, rig.peer
    peer.scale = 125
    assert array.pressure_lsb_pa == PRESSURE_LSB_PA           # not asked yet: the default
    await array.configure()
    assert [(c.command, c.argument) for c in peer.commands] == [(0x06, 0), (0x08, 0)]
    assert array.serial == 77001 and array.pressure_lsb_pa == 125.0
    assert array.pressure_range_pa == 255 * 125.0             # 31.9 kPa
    received = []
    array.add_listener(received.append)
    await array.start()
    k = taxel_at(4, 4)
    peer.send_image(single_taxel(k, 200))
    await until(lambda: len(received) == 1)
    image = received[0]
    assert image.pressure[k] == 200 * 125.0 and image.pressure.sum() == 200 * 125.0
    assert image.total_force == pytest.approx(200 * 125.0 * PITCH * PITCH, rel=1e-12)   # 0.225 N, not 0.9 N
    assert image.centre_of_pressure == pytest.approx(((4 - 4.5) * PITCH, 0.0), abs=1e-12)


async def test_baseline_is_in_pa_of_the_arrays_lsb(rig):
    array, peer = rig.array, rig.peer
    peer.scale = 250
    await array.configure()
    await array.start()
    rest = np.full(TAXEL_COUNT, 4, dtype=np.uint8)

    async def stream():
        while True:
            peer.send_image(bytes(rest))
            await asyncio.sleep(0.003)

    task = asyncio.create_task(stream())
    try:
        baseline = await array.capture_baseline(n=3, progress=False)
    finally:
        task.cancel()
    np.testing.assert_array_equal(baseline, np.full(TAXEL_COUNT, 4 * 250.0))
    loaded = rest.copy()
    loaded[7] = 24
    n = array.counters.images
    peer.send_image(bytes(loaded))
    await until(lambda: array.counters.images > n and array.latest.pressure[7] > 0)
    assert array.latest.pressure[7] == 20 * 250.0 and array.latest.pressure.sum() == 20 * 250.0


async def test_an_array_without_read_scale_is_a_half_kpa_array(rig):
    array, peer = rig.array, rig.peer
    peer.scale = None                                         # older firmware: UNKNOWN_COMMAND
    await array.configure()
    assert array.serial == 77001 and array.pressure_lsb_pa == PRESSURE_LSB_PA == 500.0
    received = []
    array.add_listener(received.append)
    await array.start()
    peer.send_image(single_taxel(3, 10))
    await until(lambda: len(received) == 1)
    assert received[0].pressure[3] == 10 * 500.0


async def test_read_scale_failures_other_than_unknown_command_raise_and_keep_the_lsb(rig):
    array, peer = rig.array, rig.peer
    peer.scale = 125
    assert await array.read_pressure_lsb() == 125.0
    peer.forced_result = FtResult.VALUE_OUT_OF_RANGE
    with pytest.raises(CommandRejected, match="READ_SCALE failed: value out of range"):
        await array.read_pressure_lsb()
    peer.silent = True
    with pytest.raises(CommandTimeout, match="no response to READ_SCALE"):
        await array.read_pressure_lsb()
    peer.silent = False
    peer.scale = 0                                            # a misconfigured array: refused
    with pytest.raises(TactileError, match=r"READ_SCALE answered 0 Pa per code, outside 1\.\.65535"):
        await array.read_pressure_lsb()
    assert array.pressure_lsb_pa == 125.0                     # none of these changed the scale
