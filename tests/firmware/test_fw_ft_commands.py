"""Emulated F/T board: the command/response protocol, every result code, NMT gating of commands."""

from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from handbus.firmware_sim.ft_board import FtBoardFirmware
from handbus.firmware_sim.sensor_sources import ConstantWrench
from handbus.ft_calibration import load_calibration
from handbus.protocol import definition_path
from handbus.protocol.ft_board import FtCommand, FtResult, decode_response, encode_command
from handbus.protocol.nmt import NmtCommand, NmtState, decode_heartbeat, encode_nmt

REPO = Path(__file__).resolve().parents[2]
NODE = 5
COMMAND_ID = 0x680 + NODE
RESPONSE_ID = 0x6A0 + NODE


@pytest.fixture(scope="module")
def calibration():
    return load_calibration(REPO / "rigs/calibration/ft_10001.toml")


@pytest.fixture(scope="module")
def dbc():
    return cantools.database.load_file(str(definition_path("hand.dbc")))


class Board:
    """A booted board with its transmitted frames captured."""

    def __init__(self, calibration, *, serial=10001, nmt=NmtCommand.START):
        self.frames: list[tuple[int, bytes]] = []
        self.node = FtBoardFirmware("ft_left", NODE, serial, calibration, ConstantWrench(), seed=1)
        self.node.attach(lambda arbitration_id, data: self.frames.append((arbitration_id, bytes(data))))
        self.node.on_wall_tick(0.0)
        if nmt is not None:
            self.nmt(nmt)

    def nmt(self, command):
        self.node.on_frame(can.Message(arbitration_id=0, data=encode_nmt(command, NODE), is_extended_id=False), 0.0)

    def send(self, command, argument=0, value=0, *, data=None):
        self.frames.clear()
        payload = encode_command(command, argument, value) if data is None else data
        self.node.on_frame(can.Message(arbitration_id=COMMAND_ID, data=payload, is_extended_id=False), 0.0)
        return [decode_response(d) for i, d in self.frames if i == RESPONSE_ID]

    def ask(self, command, argument=0, value=0):
        (response,) = self.send(command, argument, value)
        assert response.command == command and response.argument == argument
        return FtResult(response.result), response.value


def test_boot_sends_boot_up_heartbeat_then_pre_operational(calibration):
    board = Board(calibration, nmt=None)
    assert board.frames[0] == (0x700 + NODE, b"\x00")
    assert board.node.nmt_state == NmtState.PRE_OPERATIONAL
    board.frames.clear()
    board.node.on_wall_tick(0.1)
    assert [decode_heartbeat(d) for i, d in board.frames if i == 0x700 + NODE] == [NmtState.PRE_OPERATIONAL]


def test_read_serial_reports_the_constructor_serial(calibration):
    board = Board(calibration, serial=0xDEADBEEF)
    assert board.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 0xDEADBEEF)


def test_read_status_follows_start_and_stop(calibration):
    board = Board(calibration)
    assert board.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0)
    assert board.ask(FtCommand.START_STREAM, 0) == (FtResult.OK, 0b01)
    assert board.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0b01)
    assert board.ask(FtCommand.START_STREAM, 1) == (FtResult.OK, 0b11)
    assert board.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0b11)
    assert board.ask(FtCommand.STOP_STREAM) == (FtResult.OK, 0)
    assert board.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0)


def test_start_stream_rejects_unknown_mode(calibration):
    board = Board(calibration)
    assert board.ask(FtCommand.START_STREAM, 2)[0] == FtResult.VALUE_OUT_OF_RANGE
    assert not board.node.streaming


def test_power_on_gains_are_the_calibration_registers(calibration):
    board = Board(calibration)
    for channel in range(6):
        assert board.ask(FtCommand.READ_GAIN, channel) == (FtResult.OK, calibration.gain_registers[channel])


def test_write_gain_then_read_back(calibration):
    board = Board(calibration)
    assert board.ask(FtCommand.WRITE_GAIN, 3, 450) == (FtResult.OK, 450)
    assert board.ask(FtCommand.READ_GAIN, 3) == (FtResult.OK, 450)
    assert board.ask(FtCommand.READ_GAIN, 2) == (FtResult.OK, calibration.gain_registers[2])
    np.testing.assert_allclose(board.node.gains[3], 4.5)


@pytest.mark.parametrize("command", [FtCommand.READ_GAIN, FtCommand.WRITE_GAIN])
@pytest.mark.parametrize("channel", [6, 7, 255])
def test_gain_commands_reject_bad_channel(calibration, command, channel):
    board = Board(calibration)
    assert board.ask(command, channel, 300)[0] == FtResult.BAD_CHANNEL


def test_write_gain_zero_is_out_of_range_and_keeps_the_register(calibration):
    board = Board(calibration)
    result, value = board.ask(FtCommand.WRITE_GAIN, 0, 0)
    assert result == FtResult.VALUE_OUT_OF_RANGE
    assert value == calibration.gain_registers[0]
    assert board.ask(FtCommand.READ_GAIN, 0) == (FtResult.OK, calibration.gain_registers[0])


def test_write_gain_accepts_the_full_register_range(calibration):
    board = Board(calibration)
    assert board.ask(FtCommand.WRITE_GAIN, 1, 1) == (FtResult.OK, 1)
    assert board.ask(FtCommand.WRITE_GAIN, 1, 65535) == (FtResult.OK, 65535)


@pytest.mark.parametrize("rate", [1, 500, 2000])
def test_set_rate_accepts_1_to_2000(calibration, rate):
    board = Board(calibration)
    assert board.ask(FtCommand.SET_RATE, 0, rate) == (FtResult.OK, rate)
    assert board.node.rate_hz == rate


@pytest.mark.parametrize("rate", [0, 2001, 65535])
def test_set_rate_rejects_out_of_range(calibration, rate):
    board = Board(calibration)
    result, value = board.ask(FtCommand.SET_RATE, 0, rate)
    assert result == FtResult.VALUE_OUT_OF_RANGE
    assert board.node.rate_hz == 1000 == value


@pytest.mark.parametrize("command, argument, value", [(FtCommand.SET_RATE, 0, 500), (FtCommand.WRITE_GAIN, 0, 300)])
@pytest.mark.parametrize("mode", [0, 1])
def test_rate_and_gain_are_busy_while_streaming(calibration, command, argument, value, mode):
    board = Board(calibration)
    board.ask(FtCommand.START_STREAM, mode)
    assert board.ask(command, argument, value)[0] == FtResult.BUSY_STREAMING
    assert board.node.rate_hz == 1000
    assert board.node.gain_registers[0] == calibration.gain_registers[0]
    board.ask(FtCommand.STOP_STREAM)
    assert board.ask(command, argument, value)[0] == FtResult.OK


def test_read_gain_is_allowed_while_streaming(calibration):
    board = Board(calibration)
    board.ask(FtCommand.START_STREAM)
    assert board.ask(FtCommand.READ_GAIN, 4) == (FtResult.OK, calibration.gain_registers[4])


@pytest.mark.parametrize("command", [0x00, 0x08, 0x42, 0xFF])
def test_unknown_command(calibration, command):
    board = Board(calibration)
    assert board.ask(command, 9, 0)[0] == FtResult.UNKNOWN_COMMAND


@pytest.mark.parametrize("length", [0, 1, 7])
def test_wrong_dlc_is_counted_and_ignored(calibration, length):
    board = Board(calibration)
    assert board.send(0, data=encode_command(FtCommand.READ_SERIAL)[:length]) == []
    assert board.node.malformed_frames == 1
    assert board.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 10001)  # still answering


def test_commands_answered_in_pre_operational(calibration):
    board = Board(calibration, nmt=None)
    assert board.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 10001)


def test_commands_ignored_when_nmt_stopped(calibration):
    board = Board(calibration, nmt=NmtCommand.STOP)
    assert board.send(FtCommand.READ_SERIAL) == []
    assert board.node.ignored_commands == 1
    board.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert board.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 10001)


def test_powered_off_or_rebooting_board_ignores_commands(calibration):
    board = Board(calibration)
    board.node.power(False)
    assert board.send(FtCommand.READ_SERIAL) == []
    board.node.power(True)
    assert board.send(FtCommand.READ_SERIAL) == []  # not booted until its next wall tick
    board.node.on_wall_tick(1.0)
    assert board.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 10001)


def test_reset_restores_power_on_gains_rate_and_stops_stream(calibration):
    board = Board(calibration)
    board.ask(FtCommand.WRITE_GAIN, 2, 999)
    board.ask(FtCommand.SET_RATE, 0, 100)
    board.ask(FtCommand.START_STREAM, 1)
    board.nmt(NmtCommand.RESET_NODE)
    assert board.node.nmt_state == NmtState.PRE_OPERATIONAL
    assert board.ask(FtCommand.READ_GAIN, 2) == (FtResult.OK, calibration.gain_registers[2])
    assert board.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0)
    assert board.node.rate_hz == 1000


def test_board_listens_to_nmt_sync_and_its_command_id(calibration):
    board = Board(calibration)
    assert set(board.node.rx_ids()) == {0x000, 0x080, COMMAND_ID}


def test_responses_decode_identically_with_cantools(calibration, dbc):
    board = Board(calibration, serial=123456789)
    board.ask(FtCommand.WRITE_GAIN, 4, 1234)
    frames = []
    for command, argument, value in [(FtCommand.READ_SERIAL, 0, 0), (FtCommand.READ_GAIN, 4, 0), (FtCommand.SET_RATE, 0, 2001)]:
        board.send(command, argument, value)
        frames += board.frames
    decoded = [dbc.decode_message(arbitration_id - NODE, data, decode_choices=False) for arbitration_id, data in frames]
    assert [(d["Command"], d["Result"], d["Argument"], d["Value"]) for d in decoded] == [
        (6, 0, 0, 123456789), (4, 0, 4, 1234), (3, 3, 0, 1000),
    ]
