"""NMT commands, heartbeat states, SYNC counter and EMCY frames (CiA 301), against canopen's
tables where it keeps them.
"""

from __future__ import annotations

import canopen.emcy
import canopen.nmt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.errors import ProtocolError
from handbus.protocol import emcy, nmt

PROPERTY = settings(max_examples=300, deadline=None)


# ---- NMT --------------------------------------------------------------------------------

def test_nmt_command_bytes_are_cia301s():
    theirs = canopen.nmt.NMT_COMMANDS
    assert nmt.NmtCommand.START == theirs["OPERATIONAL"]
    assert nmt.NmtCommand.STOP == theirs["STOPPED"]
    assert nmt.NmtCommand.ENTER_PRE_OPERATIONAL == theirs["PRE-OPERATIONAL"]
    assert nmt.NmtCommand.RESET_NODE == theirs["RESET"]
    assert nmt.NmtCommand.RESET_COMMUNICATION == theirs["RESET COMMUNICATION"]


def test_heartbeat_states_are_cia301s():
    theirs = canopen.nmt.NMT_STATES
    assert theirs[nmt.NmtState.BOOT_UP] == "INITIALISING"
    assert theirs[nmt.NmtState.STOPPED] == "STOPPED"
    assert theirs[nmt.NmtState.OPERATIONAL] == "OPERATIONAL"
    assert theirs[nmt.NmtState.PRE_OPERATIONAL] == "PRE-OPERATIONAL"


@PROPERTY
@given(command=st.sampled_from(list(nmt.NmtCommand)), node_id=st.integers(0, 127))
def test_nmt_round_trip(command, node_id):
    frame = nmt.encode_nmt(command, node_id)
    assert frame == bytes((command, node_id))
    assert nmt.decode_nmt(frame) == (command, node_id)


@pytest.mark.parametrize("node_id", [-1, 128, 255])
def test_nmt_node_id_out_of_range(node_id):
    with pytest.raises(ValueError, match="0..127"):
        nmt.encode_nmt(nmt.NmtCommand.START, node_id)


@PROPERTY
@given(command=st.integers(0, 255).filter(lambda c: c not in set(nmt.NmtCommand)), node_id=st.integers(0, 255))
def test_unknown_nmt_command_is_a_protocol_error(command, node_id):
    with pytest.raises(ProtocolError, match=f"unknown NMT command 0x{command:02x}"):
        nmt.decode_nmt(bytes((command, node_id)))


@PROPERTY
@given(frame=st.binary(max_size=8).filter(lambda b: len(b) != 2))
def test_nmt_wrong_dlc(frame):
    with pytest.raises(ProtocolError, match=f"DLC 2, got {len(frame)}"):
        nmt.decode_nmt(frame)


@pytest.mark.parametrize("state", list(nmt.NmtState))
@pytest.mark.parametrize("toggle", [0x00, 0x80])
def test_heartbeat_round_trip_ignores_the_toggle_bit(state, toggle):
    assert nmt.encode_heartbeat(state) == bytes((state,))
    assert nmt.decode_heartbeat(bytes((state | toggle,))) == state


@PROPERTY
@given(byte=st.integers(0, 255).filter(lambda b: b & 0x7F not in set(nmt.NmtState)))
def test_unknown_heartbeat_state_is_a_protocol_error(byte):
    with pytest.raises(ProtocolError, match="unknown NMT state"):
        nmt.decode_heartbeat(bytes((byte,)))


@pytest.mark.parametrize("frame", [b"", b"\x05\x00"])
def test_heartbeat_wrong_dlc(frame):
    with pytest.raises(ProtocolError, match=f"DLC 1, got {len(frame)}"):
        nmt.decode_heartbeat(frame)


# ---- SYNC -------------------------------------------------------------------------------

def test_sync_without_counter_is_empty():
    assert nmt.encode_sync(None) == b""
    assert nmt.decode_sync(b"") is None


def test_sync_counter_round_trip():
    for counter in range(1, 241):
        assert nmt.encode_sync(counter) == bytes((counter,))
        assert nmt.decode_sync(nmt.encode_sync(counter)) == counter


@pytest.mark.parametrize("counter", [0, 241, 255, -1])
def test_sync_counter_out_of_range(counter):
    with pytest.raises(ValueError, match="1..240"):
        nmt.encode_sync(counter)


def test_sync_counter_visits_1_to_240_then_wraps():
    seen, counter = [], 1
    for _ in range(240):
        seen.append(counter)
        counter = nmt.next_sync_counter(counter)
    assert seen == list(range(1, 241))
    assert counter == 1


@pytest.mark.parametrize("frame", [b"\x01\x02", bytes(8)])
def test_sync_wrong_dlc(frame):
    with pytest.raises(ProtocolError, match=f"DLC 0 or 1, got {len(frame)}"):
        nmt.decode_sync(frame)


# ---- EMCY -------------------------------------------------------------------------------

@PROPERTY
@given(code=st.integers(0, 0xFFFF), register=st.integers(0, 0xFF), manufacturer=st.binary(max_size=5))
def test_emcy_round_trip_and_canopen_layout(code, register, manufacturer):
    frame = emcy.encode_emcy(code, register, manufacturer)
    padded = manufacturer.ljust(5, b"\x00")
    assert frame == canopen.emcy.EMCY_STRUCT.pack(code, register, padded)
    assert emcy.decode_emcy(frame) == emcy.Emcy(code, register, padded)


def test_emcy_names():
    assert emcy.decode_emcy(emcy.encode_emcy(emcy.EmcyCode.RPDO_TIMEOUT, 0x11)).name == "RPDO_TIMEOUT"
    assert emcy.Emcy(0x1234, 0).name == "0x1234"


def test_emcy_watchdog_code_is_the_documented_one():
    # docs/protocol.md: watchdog expiry -> EMCY 0x8250
    assert emcy.EmcyCode.RPDO_TIMEOUT == 0x8250


@PROPERTY
@given(frame=st.binary(max_size=16).filter(lambda b: len(b) != 8))
def test_emcy_wrong_dlc(frame):
    with pytest.raises(ProtocolError, match=f"DLC 8, got {len(frame)}"):
        emcy.decode_emcy(frame)
