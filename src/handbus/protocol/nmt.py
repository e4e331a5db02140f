"""NMT commands and node states (CiA 301 section 7.2.8), heartbeat and SYNC frames."""

from __future__ import annotations

from enum import IntEnum

from handbus.errors import ProtocolError


class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """The state byte a heartbeat carries."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def encode_nmt(command: NmtCommand, node_id: int) -> bytes:
    """NMT frame payload for ``node_id`` (0 addresses every node)."""
    if not 0 <= node_id <= 127:
        raise ValueError(f"NMT node id {node_id} out of range 0..127")
    return bytes((int(command), node_id))


def decode_nmt(data: bytes) -> tuple[NmtCommand, int]:
    if len(data) != 2:
        raise ProtocolError(f"NMT frame must have DLC 2, got {len(data)}")
    try:
        return NmtCommand(data[0]), data[1]
    except ValueError:
        raise ProtocolError(f"unknown NMT command 0x{data[0]:02x}") from None


def encode_heartbeat(state: NmtState) -> bytes:
    return bytes((int(state),))


def decode_heartbeat(data: bytes) -> NmtState:
    if len(data) != 1:
        raise ProtocolError(f"heartbeat must have DLC 1, got {len(data)}")
    try:
        return NmtState(data[0] & 0x7F)  # bit 7 is the (unused) toggle bit
    except ValueError:
        raise ProtocolError(f"unknown NMT state 0x{data[0]:02x} in heartbeat") from None


def encode_sync(counter: int | None) -> bytes:
    """SYNC payload: empty, or a counter 1..240 (CiA 301 synchronous counter overflow value)."""
    if counter is None:
        return b""
    if not 1 <= counter <= 240:
        raise ValueError(f"SYNC counter {counter} out of range 1..240")
    return bytes((counter,))


def decode_sync(data: bytes) -> int | None:
    if len(data) == 0:
        return None
    if len(data) != 1:
        raise ProtocolError(f"SYNC must have DLC 0 or 1, got {len(data)}")
    return data[0]


def next_sync_counter(counter: int) -> int:
    return 1 if counter >= 240 else counter + 1
