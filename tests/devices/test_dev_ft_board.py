"""FtBoard against a scripted peer board on a python-can virtual bus (docs/protocol.md F/T).

The peer answers commands exactly as the protocol defines and sends the sample frames the
tests construct with handbus.protocol.ft_board; the host side is the real FramePump.
"""

from __future__ import annotations

import asyncio
import struct
import uuid
from pathlib import Path
from types import SimpleNamespace

import can
import numpy as np
import pytest

from handbus.devices.ft_board import (
    CalibrationMismatch, CommandRejected, CommandTimeout, FtBoard, InvalidArgument, NotConfigured, StreamError,
)
from handbus.devices.interfaces import ForceTorqueSensor, WrenchReading
from handbus.bus import FramePump
from handbus.errors import ConfigError, HandbusError
from handbus.ft_calibration import load_calibration
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import (
    ADC_MAX, MAX_RATE_HZ, RESULT_TEXT, STATUS_FAULT, FtCommand, FtResult, decode_command, encode_response,
    encode_sample_half,
)

CALIBRATION_DIR = Path(__file__).resolve().parents[2] / "rigs" / "calibration"
REFERENCE = load_calibration(CALIBRATION_DIR / "ft_10001.toml")
NODE = 5
SAFETY_S = 5.0  # safety limit only; nothing asserts on how long anything took


class PeerBoard:
    """A scripted F/T amp board: answers commands per docs/protocol.md, sends what it is told."""

    def __init__(self, bus: can.BusABC, node_id: int, *, serial: int, gains, loop):
        self.bus = bus
        self.node_id = node_id
        self.serial = serial
        self.gains = list(gains)
        self.rate = 1000
        self.streaming = False
        self.sync = False
        self.silent = False            # swallow commands (no response)
        self.forced_result: int | None = None
        self.commands: list = []       # every command frame received, decoded
        self.frames: list[can.Message] = []  # every frame received, any id
        self.sequence = 0
        self._command_id = cob_id(Function.FT_COMMAND, node_id)
        self._response_id = cob_id(Function.FT_RESPONSE, node_id)
        self._notifier = can.Notifier(bus, [self._on_message], timeout=0.05, loop=loop)

    def close(self) -> None:
        self._notifier.stop(timeout=1.0)

    def _on_message(self, msg: can.Message) -> None:
        self.frames.append(msg)
        if msg.arbitration_id != self._command_id:
            return
        command = decode_command(bytes(msg.data))
        self.commands.append(command)
        if self.silent:
            return
        result, value = self._execute(command)
        if self.forced_result is not None:
            result, value, self.forced_result = self.forced_result, 0, None
        self.respond(command.command, result, command.argument, value)

    def _execute(self, command) -> tuple[int, int]:
        cmd, arg, value = command
        if cmd == FtCommand.START_STREAM:
            self.streaming, self.sync = True, bool(arg)
            return FtResult.OK, 0
        if cmd == FtCommand.STOP_STREAM:
            self.streaming = False
            return FtResult.OK, 0
        if cmd == FtCommand.READ_SERIAL:
            return FtResult.OK, self.serial
        if cmd == FtCommand.READ_STATUS:
            return FtResult.OK, int(self.streaming) | int(self.sync) << 1
        if cmd == FtCommand.READ_GAIN:
            return (FtResult.OK, self.gains[arg]) if arg < 6 else (FtResult.BAD_CHANNEL, 0)
        if cmd in (FtCommand.SET_RATE, FtCommand.WRITE_GAIN) and self.streaming:
            return FtResult.BUSY_STREAMING, 0
        if cmd == FtCommand.SET_RATE:
            if not 1 <= value <= MAX_RATE_HZ:
                return FtResult.VALUE_OUT_OF_RANGE, 0
            self.rate = value
            return FtResult.OK, value
        if cmd == FtCommand.WRITE_GAIN:
            if arg >= 6:
                return FtResult.BAD_CHANNEL, 0
            if value == 0:
                return FtResult.VALUE_OUT_OF_RANGE, 0
            self.gains[arg] = value
            return FtResult.OK, value
        return FtResult.UNKNOWN_COMMAND, 0

    def respond(self, command: int, result: int, argument: int = 0, value: int = 0) -> None:
        self.send_raw(self._response_id, encode_response(command, result, argument, value))

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def send_a(self, counts, sequence: int, status: int = 0) -> None:
        self.send_raw(cob_id(Function.FT_SAMPLE_A, self.node_id), encode_sample_half(*counts[:3], sequence, status))

    def send_b(self, counts, sequence: int, status: int = 0) -> None:
        self.send_raw(cob_id(Function.FT_SAMPLE_B, self.node_id), encode_sample_half(*counts[3:], sequence, status))

    def send_sample(self, counts, status: int = 0, sequence: int | None = None) -> int:
        seq = self.sequence if sequence is None else sequence
        self.send_a(counts, seq, status)
        self.send_b(counts, seq, status)
        self.sequence = (seq + 1) & 0xFF
        return seq

    def counts_for(self, wrench, gains=None) -> list[int]:
        """What the board's ADC reads under ``wrench`` at its gains (the firmware chain)."""
        g = np.asarray(self.gains if gains is None else gains, dtype=float) / 100.0
        volts = REFERENCE.wrench_to_volts(np.asarray(wrench, dtype=float), g)
        return [int(c) for c in np.clip(np.round(volts / REFERENCE.lsb_volts), 0, ADC_MAX)]


async def until(condition, what: str) -> None:
    """Let the pump work until ``condition()`` holds (asyncio timeout as a safety limit only)."""
    try:
        async with asyncio.timeout(SAFETY_S):
            while not condition():
                await asyncio.sleep(0.002)
    except TimeoutError:
        raise AssertionError(f"gave up waiting for {what}") from None


@pytest.fixture
async def rig():
    channel = f"test-ft-{uuid.uuid4()}"
    host_bus = can.Bus(interface="virtual", channel=channel)
    peer_bus = can.Bus(interface="virtual", channel=channel)
    peer = PeerBoard(peer_bus, NODE, serial=REFERENCE.serial, gains=REFERENCE.gain_registers,
                     loop=asyncio.get_running_loop())
    try:
        async with FramePump(host_bus) as pump:
            board = FtBoard(pump, NODE, name="ft_left", calibration=REFERENCE, response_timeout_s=0.3)
            yield SimpleNamespace(pump=pump, peer=peer, board=board)
            board.close()
    finally:
        peer.close()
        host_bus.shutdown()
        peer_bus.shutdown()


@pytest.fixture
async def streaming(rig):
    await rig.board.configure()
    await rig.board.start(sync=False)
    return rig


def reference_wrench(counts, gain_registers=REFERENCE.gain_registers) -> np.ndarray:
    """Counts -> wrench written out from the file format, independently of the driver."""
    lsb = REFERENCE.adc_full_scale_volts / 2 ** REFERENCE.adc_bits
    volts = np.asarray(counts, dtype=float) * lsb - np.asarray(REFERENCE.excitation_offset_volts)
    return np.asarray(REFERENCE.matrix) @ (volts / (np.asarray(gain_registers, dtype=float) / 100.0))


# -- commands -------------------------------------------------------------------------------

async def test_commands_round_trip_and_change_the_board(rig):
    board, peer = rig.board, rig.peer
    assert await board.read_serial() == 10001
    assert await board.set_rate(500) == 500 and peer.rate == 500
    await board.write_gain(3, 350)
    assert peer.gains[3] == 350
    assert await board.read_gain(3) == 350
    assert await board.read_gains() == (200, 200, 200, 350, 200, 200)
    assert tuple(await board.read_status()) == (False, False)
    await board.configure()
    await board.start(sync=True)
    assert peer.streaming and peer.sync
    assert tuple(await board.read_status()) == (True, True)
    await board.stop()
    assert not peer.streaming and not board.streaming
    # every command went out once, with the layout of docs/protocol.md
    sent = [(c.command, c.argument, c.value) for c in peer.commands]
    assert sent[:5] == [(0x06, 0, 0), (0x03, 0, 500), (0x05, 3, 350), (0x04, 3, 0), (0x04, 0, 0)]
    assert (0x01, 1, 0) in sent and sent[-1] == (0x02, 0, 0)
    assert all(len(m.data) == 8 for m in peer.frames)


async def test_a_rejected_command_names_the_command_and_the_result(streaming):
    board = streaming.board
    with pytest.raises(CommandRejected) as info:
        await board.write_gain(0, 300)  # the board refuses while streaming
    assert "WRITE_GAIN" in str(info.value) and "ft_left" in str(info.value)
    assert RESULT_TEXT[FtResult.BUSY_STREAMING] in str(info.value)
    assert info.value.result == FtResult.BUSY_STREAMING
    assert board.gain_registers == REFERENCE.gain_registers  # conversion untouched

    streaming.peer.forced_result = FtResult.UNKNOWN_COMMAND
    with pytest.raises(CommandRejected, match="READ_STATUS failed: unknown command"):
        await board.read_status()


async def test_timeout_then_a_late_answer_is_not_taken_for_the_next_command(rig):
    board, peer = rig.board, rig.peer
    peer.silent = True
    with pytest.raises(CommandTimeout, match="no response to READ_SERIAL") as info:
        await board.read_serial()
    assert isinstance(info.value, HandbusError)
    peer.silent = False
    peer.respond(FtCommand.READ_SERIAL, FtResult.OK, 0, 4242)  # the stale answer
    await until(lambda: board.stray_responses == 1, "stale answer counted")
    assert tuple(await board.read_status()) == (False, False)
    assert await board.read_serial() == 10001


@pytest.mark.parametrize("call", [
    lambda b: b.set_rate(0), lambda b: b.set_rate(MAX_RATE_HZ + 1), lambda b: b.set_rate(100.5),
    lambda b: b.set_rate(True), lambda b: b.read_gain(6), lambda b: b.read_gain(-1),
    lambda b: b.write_gain(6, 100), lambda b: b.write_gain(0, 0), lambda b: b.write_gain(0, 65536),
    lambda b: b.write_gain(0, 2.5),
])
async def test_invalid_arguments_are_refused_before_anything_is_sent(rig, call):
    with pytest.raises(InvalidArgument):
        await call(rig.board)
    await rig.board.read_serial()  # a sentinel: had anything been sent, it would arrive first
    assert [c.command for c in rig.peer.commands] == [FtCommand.READ_SERIAL]


# -- configuration --------------------------------------------------------------------------

async def test_serial_mismatch_with_the_calibration_is_a_clear_error(rig):
    rig.peer.serial = 10002
    with pytest.raises(CalibrationMismatch) as info:
        await rig.board.configure()
    message = str(info.value)
    assert "10002" in message and "10001" in message and "ft_10002.toml" in message
    assert isinstance(info.value, ConfigError)
    assert not rig.board.configured
    with pytest.raises(NotConfigured, match="configure"):
        await rig.board.start(sync=False)


async def test_calibration_is_found_by_serial_in_the_calibration_directory(rig, tmp_path):
    rig.board.close()
    rig.peer.serial = 10002
    board = FtBoard(rig.pump, NODE, name="ft_right", calibration_dir=CALIBRATION_DIR)
    try:
        await board.configure()
        assert board.serial == 10002 and board.calibration.serial == 10002
        assert board.calibration.source.endswith("ft_10002.toml")
    finally:
        board.close()
    board = FtBoard(rig.pump, NODE, name="ft_right", calibration_dir=tmp_path)
    try:
        with pytest.raises(ConfigError, match="ft_10002.toml"):
            await board.configure()
    finally:
        board.close()


# -- conversion -----------------------------------------------------------------------------

async def test_counts_become_the_wrench_of_the_reference_calibration(streaming):
    board, peer = streaming.board, streaming.peer
    received = []
    board.add_listener(received.append)
    counts = [2100, 1950, 2200, 2071, 1990, 2222]
    peer.send_sample(counts)
    bumped = [counts[0] + 1, *counts[1:]]
    peer.send_sample(bumped)
    await until(lambda: len(received) == 2, "two samples")
    first, second = received
    assert first.counts == tuple(counts) and first.valid
    np.testing.assert_allclose(first.wrench, reference_wrench(counts), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(first.force, first.wrench[:3])
    np.testing.assert_array_equal(first.torque, first.wrench[3:])
    # one count of gauge 0 is 25 N / 4096 = 0.0061 N of Fx (docs/calibration.md)
    d_fx = second.wrench[0] - first.wrench[0]
    assert d_fx == pytest.approx(25.0 / 4096, rel=1e-9)
    assert round(d_fx, 4) == 0.0061
    assert second.sequence == (first.sequence + 1) & 0xFF
    assert board.latest is second and board.latest_valid is second
    with pytest.raises(ValueError):
        first.wrench[0] = 0.0  # shared between listeners: read-only


async def test_configure_restores_the_calibrations_gains_on_a_stopped_board(rig):
    board, peer = rig.board, rig.peer
    peer.gains[2] = 400  # a reset, or someone, changed Fz's gain since the calibration was made
    await board.configure()
    assert peer.gains == list(REFERENCE.gain_registers)      # written back to the board
    assert board.gain_registers == REFERENCE.gain_registers


async def test_the_boards_actual_gain_registers_are_used(rig):
    board, peer = rig.board, rig.peer
    peer.gains[2] = 400  # changed since the calibration was made, and the board is streaming:
    peer.streaming = True  # gains cannot be written now, so the conversion uses the actual ones
    await board.configure()
    assert board.gain_registers == (200, 200, 400, 200, 200, 200)
    await board.stop()
    await board.start(sync=False)
    load = np.array([3.0, -2.0, 8.0, 0.05, -0.04, 0.02])
    counts = peer.counts_for(load)
    peer.send_sample(counts)
    await until(lambda: board.latest is not None, "a sample")
    assert board.latest.valid
    # compensated: the wrench is the load to within a couple of counts
    np.testing.assert_allclose(board.latest.wrench, load, atol=0.02)
    wrong = reference_wrench(counts, REFERENCE.gain_registers)
    assert abs(wrong[2] - load[2]) > 7.0  # what the calibration's own gains would have said

    # and after write_gain the conversion follows the new register
    await board.stop()
    await board.write_gain(2, 100)
    await board.start(sync=False)
    peer.send_sample(peer.counts_for(load))
    await until(lambda: board.counters.samples == 2, "second sample")
    np.testing.assert_allclose(board.latest.wrench, load, atol=0.03)


# -- validity -------------------------------------------------------------------------------

async def test_a_saturated_sample_is_flagged_and_never_delivered_as_valid(streaming):
    board, peer = streaming.board, streaming.peer
    valid, everything = [], []
    board.add_listener(valid.append)
    board.add_listener(everything.append, valid_only=False)
    good = [2000] * 6
    peer.send_sample(good)
    peer.send_sample([2000, 2000, 2000, 2000, 4095, 2000], status=1 << 4)  # flagged by the board
    peer.send_sample([0, 2000, 2000, 2000, 2000, 2000])                   # on a rail, flag missing
    peer.send_sample(good, status=STATUS_FAULT)                            # board fault
    await until(lambda: len(everything) == 4, "four samples")
    assert [s.valid for s in everything] == [True, False, False, False]
    assert everything[1].saturated == (False, False, False, False, True, False)
    assert everything[2].saturated == (True, False, False, False, False, False)
    assert everything[3].fault and not any(everything[3].saturated)
    assert valid == everything[:1]
    assert board.latest_valid is everything[0] and board.latest is everything[3]
    assert board.faulted and "fault" in board.fault
    assert isinstance(board, ForceTorqueSensor) and isinstance(everything[0], WrenchReading)
    assert board.counters.saturated_samples == 2 and board.counters.fault_samples == 1

    async def first_valid():
        async for sample in board.samples():
            return sample
    waiter = asyncio.create_task(first_valid())
    await asyncio.sleep(0)
    peer.send_sample(good, status=1)
    peer.send_sample([2001] * 6)
    async with asyncio.timeout(SAFETY_S):
        sample = await waiter
    assert sample.valid and sample.counts == (2001,) * 6
    await until(lambda: board.latest.counts == (2001,) * 6, "the last sample")
    assert not board.faulted


async def test_torn_samples_and_sequence_gaps_are_counted_and_dropped(streaming):
    board, peer = streaming.board, streaming.peer
    received = []
    board.add_listener(received.append, valid_only=False)
    c = [2000] * 6
    peer.send_sample(c, sequence=10)
    peer.send_b(c, 11)                       # B without its A
    peer.send_a(c, 12)                       # A replaced by a newer A before its B
    peer.send_sample(c, sequence=13)
    peer.send_a(c, 14, status=0)             # A and B disagree on the status byte
    peer.send_b(c, 14, status=1)
    peer.send_sample(c, sequence=18)         # 15, 16, 17 never arrived
    peer.send_sample([2001] * 6, sequence=19)
    await until(lambda: len(received) == 4, "whole samples")
    assert [s.sequence for s in received] == [10, 13, 18, 19]
    assert board.counters.torn_samples == 3
    assert board.counters.sequence_gaps == 3
    assert board.counters.samples == 4


async def test_malformed_frames_are_counted_and_do_not_stop_the_pump(streaming):
    board, peer = streaming.board, streaming.peer
    a_id, b_id = cob_id(Function.FT_SAMPLE_A, NODE), cob_id(Function.FT_SAMPLE_B, NODE)
    peer.send_raw(a_id, encode_sample_half(1, 2, 3, 0, 0)[:7])           # DLC 7
    # a count beyond 12 bits: the encoder refuses to make one, so pack it by hand
    peer.send_raw(a_id, struct.pack("<HHHBB", 0x1000, 2, 3, 1, 0))
    peer.send_raw(b_id, b"")                                              # DLC 0
    peer.send_sample([2050] * 6, sequence=2)
    await until(lambda: board.latest is not None, "the good sample")
    assert board.counters.malformed_frames == 3
    assert board.latest.counts == (2050,) * 6
    assert streaming.pump.counters.callback_errors == 0


# -- tare -----------------------------------------------------------------------------------

async def _stream(peer: PeerBoard, make_counts, period_s: float = 0.002) -> None:
    while True:
        counts, status = make_counts()
        peer.send_sample(counts, status)
        await asyncio.sleep(period_s)


async def test_tare_averages_valid_samples_and_then_subtracts_them(streaming, capsys):
    board, peer = streaming.board, streaming.peer
    rng = np.random.default_rng(7)
    offset_load = np.array([1.5, -0.7, 4.0, 0.01, -0.02, 0.005])
    base = np.array(peer.counts_for(offset_load))
    state = {"i": 0}

    def make_counts():
        state["i"] += 1
        if state["i"] % 3 == 0:  # every third sample saturated on gauge 1: tare must skip it
            return [int(base[0]), 4095, *map(int, base[2:])], 1 << 1
        return [int(c) for c in base + rng.integers(-2, 3, 6)], 0

    seen = []
    board.add_listener(seen.append)
    task = asyncio.create_task(_stream(peer, make_counts))
    try:
        offset = await board.tare(n=30, progress=True)
    finally:
        task.cancel()
    assert "ft_left tare" in capsys.readouterr().err  # the progress bar, on stderr
    collected = seen[:30]
    assert all(s.valid for s in collected)
    expected = np.mean([reference_wrench(s.counts) for s in collected], axis=0)
    np.testing.assert_allclose(offset, expected, atol=1e-9)
    np.testing.assert_allclose(board.tare_offset, offset)
    peer.send_sample([int(c) for c in base])
    n = board.counters.samples
    await until(lambda: board.counters.samples > n, "a sample after tare")
    np.testing.assert_allclose(board.latest.wrench, reference_wrench(base) - offset, atol=1e-9)
    assert np.all(np.abs(board.latest.force) < 0.05)


async def test_tare_needs_a_running_stream(rig):
    await rig.board.configure()
    with pytest.raises(StreamError, match="start the stream first"):
        await rig.board.tare(n=5, progress=False)


async def test_tare_says_why_when_samples_stop_or_are_all_saturated(streaming):
    board, peer = streaming.board, streaming.peer
    for _ in range(3):
        peer.send_sample([2000] * 6)
    task = asyncio.create_task(board.tare(n=50, progress=False, timeout_s=0.2))
    with pytest.raises(StreamError, match="stopped arriving"):
        async with asyncio.timeout(SAFETY_S):
            await task
    np.testing.assert_array_equal(board.tare_offset, np.zeros(6))  # unchanged after a failure

    saturated = asyncio.create_task(_stream(peer, lambda: ([4095] * 6, 0x3F)))
    try:
        with pytest.raises(StreamError, match="saturated"):
            async with asyncio.timeout(SAFETY_S):
                await board.tare(n=5, progress=False, timeout_s=0.2)
    finally:
        saturated.cancel()


async def test_a_second_driver_on_the_same_node_is_refused_and_leaves_the_first_working(rig):
    with pytest.raises(ValueError, match="already owned"):
        FtBoard(rig.pump, NODE, name="ft_again", calibration=REFERENCE)
    assert await rig.board.read_serial() == 10001
    # the refused driver took nothing with it: its ids are free again once the first closes
    rig.board.close()
    other = FtBoard(rig.pump, NODE, name="ft_again", calibration=REFERENCE)
    try:
        assert await other.read_serial() == 10001
    finally:
        other.close()
