"""CAN identifiers: CiA 301 predefined connection set plus the custom F/T and tactile ranges.

An identifier is ``function base + node id``. ``FUNCTION_OF`` maps any identifier back to
(function, node) in O(1) for the frame pump and for diagnostics (``handbus`` dump tools).
"""

from __future__ import annotations

from enum import Enum

MAX_CANOPEN_NODE_ID = 127
MAX_CUSTOM_NODE_ID = 31


class Function(Enum):
    """What a frame is for; ``BASE[function]`` is its identifier base."""

    NMT = "nmt"
    SYNC = "sync"
    EMCY = "emcy"
    FT_SAMPLE_A = "ft_sample_a"
    FT_SAMPLE_B = "ft_sample_b"
    TACTILE_SEGMENT = "tactile_segment"
    TPDO1 = "tpdo1"
    RPDO1 = "rpdo1"
    TPDO2 = "tpdo2"
    RPDO2 = "rpdo2"
    SDO_RESPONSE = "sdo_response"  # server -> client
    SDO_REQUEST = "sdo_request"    # client -> server
    FT_COMMAND = "ft_command"
    FT_RESPONSE = "ft_response"
    TACTILE_COMMAND = "tactile_command"
    TACTILE_RESPONSE = "tactile_response"
    HEARTBEAT = "heartbeat"


BASE: dict[Function, int] = {
    Function.NMT: 0x000,
    Function.SYNC: 0x080,
    Function.EMCY: 0x080,  # EMCY is 0x080 + id, SYNC is 0x080 itself
    Function.FT_SAMPLE_A: 0x100,
    Function.FT_SAMPLE_B: 0x120,
    Function.TACTILE_SEGMENT: 0x140,
    Function.TPDO1: 0x180,
    Function.RPDO1: 0x200,
    Function.TPDO2: 0x280,
    Function.RPDO2: 0x300,
    Function.SDO_RESPONSE: 0x580,
    Function.SDO_REQUEST: 0x600,
    Function.FT_COMMAND: 0x680,
    Function.FT_RESPONSE: 0x6A0,
    Function.TACTILE_COMMAND: 0x6C0,
    Function.TACTILE_RESPONSE: 0x6E0,
    Function.HEARTBEAT: 0x700,
}

# Functions whose range is 32 ids wide (custom nodes), the others are 128 wide.
_CUSTOM = {
    Function.FT_SAMPLE_A, Function.FT_SAMPLE_B, Function.TACTILE_SEGMENT,
    Function.FT_COMMAND, Function.FT_RESPONSE, Function.TACTILE_COMMAND,
    Function.TACTILE_RESPONSE,
}

NMT_ID = 0x000
SYNC_ID = 0x080


def cob_id(function: Function, node_id: int) -> int:
    """Identifier of ``function`` for ``node_id``, checking the id fits that function's range."""
    if function in (Function.NMT, Function.SYNC):
        raise ValueError(f"{function.name} is a broadcast identifier; it takes no node id")
    limit = MAX_CUSTOM_NODE_ID if function in _CUSTOM else MAX_CANOPEN_NODE_ID
    if not 1 <= node_id <= limit:
        raise ValueError(f"node id {node_id} out of range 1..{limit} for {function.name}")
    return BASE[function] + node_id


def _build_reverse_table() -> dict[int, tuple[Function, int]]:
    table: dict[int, tuple[Function, int]] = {NMT_ID: (Function.NMT, 0), SYNC_ID: (Function.SYNC, 0)}
    for fn, base in BASE.items():
        if fn in (Function.NMT, Function.SYNC):
            continue
        limit = MAX_CUSTOM_NODE_ID if fn in _CUSTOM else MAX_CANOPEN_NODE_ID
        for node in range(1, limit + 1):
            table[base + node] = (fn, node)
    return table


#: arbitration id -> (function, node id). EMCY ids decode as Function.EMCY.
FUNCTION_OF: dict[int, tuple[Function, int]] = _build_reverse_table()


def describe(arbitration_id: int) -> str:
    """Human-readable name of an identifier, e.g. ``TPDO1 node 3`` or ``unknown 0x7ff``."""
    entry = FUNCTION_OF.get(arbitration_id)
    if entry is None:
        return f"unknown 0x{arbitration_id:03x}"
    fn, node = entry
    return fn.name if node == 0 else f"{fn.name} node {node}"
