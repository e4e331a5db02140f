"""CAN identifiers: ``cob_id`` and ``FUNCTION_OF`` are inverse, ids are unique, and the
custom F/T and tactile ranges stay clear of the CiA 301 predefined connection set.
"""

from __future__ import annotations

import pytest

from handbus.protocol.cob_id import (
    BASE, FUNCTION_OF, MAX_CANOPEN_NODE_ID, MAX_CUSTOM_NODE_ID, NMT_ID, SYNC_ID, Function, cob_id,
    describe,
)

BROADCAST = {Function.NMT, Function.SYNC}
CUSTOM = {Function.FT_SAMPLE_A, Function.FT_SAMPLE_B, Function.TACTILE_SEGMENT,
          Function.FT_COMMAND, Function.FT_RESPONSE, Function.TACTILE_COMMAND,
          Function.TACTILE_RESPONSE}
CANOPEN = set(Function) - BROADCAST - CUSTOM


def _node_range(function: Function) -> range:
    return range(1, (MAX_CUSTOM_NODE_ID if function in CUSTOM else MAX_CANOPEN_NODE_ID) + 1)


def _all_ids() -> list[tuple[int, Function, int]]:
    ids = [(NMT_ID, Function.NMT, 0), (SYNC_ID, Function.SYNC, 0)]
    for function in CUSTOM | CANOPEN:
        ids += [(cob_id(function, n), function, n) for n in _node_range(function)]
    return ids


def test_node_id_limits():
    assert (MAX_CANOPEN_NODE_ID, MAX_CUSTOM_NODE_ID) == (127, 31)


@pytest.mark.parametrize("function", sorted(CUSTOM | CANOPEN, key=lambda f: f.name), ids=lambda f: f.name)
def test_cob_id_and_function_of_are_inverse(function):
    for node_id in _node_range(function):
        identifier = cob_id(function, node_id)
        assert identifier == BASE[function] + node_id
        assert FUNCTION_OF[identifier] == (function, node_id)


@pytest.mark.parametrize("function", sorted(CUSTOM | CANOPEN, key=lambda f: f.name), ids=lambda f: f.name)
def test_node_id_outside_the_range_is_refused(function):
    limit = _node_range(function).stop
    for node_id in (0, -1, limit, limit + 1):
        with pytest.raises(ValueError, match=f"node id {node_id} out of range 1..{limit - 1} for {function.name}"):
            cob_id(function, node_id)


def test_broadcast_ids():
    assert FUNCTION_OF[NMT_ID] == (Function.NMT, 0)
    assert FUNCTION_OF[SYNC_ID] == (Function.SYNC, 0)
    assert (BASE[Function.NMT], BASE[Function.SYNC]) == (NMT_ID, SYNC_ID) == (0x000, 0x080)


def test_no_two_functions_share_an_id():
    ids = _all_ids()
    assert len({i for i, _, _ in ids}) == len(ids)
    # and FUNCTION_OF knows exactly those, all 11-bit
    assert {i: (f, n) for i, f, n in ids} == FUNCTION_OF
    assert max(FUNCTION_OF) <= 0x7FF


def _predefined_connection_set() -> set[int]:
    """CiA 301 predefined connection set (and LSS), for node ids 1..127."""
    ids = {0x000, 0x080, 0x100, 0x7E4, 0x7E5}  # NMT, SYNC, TIME, LSS
    for base in (0x080, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500, 0x580, 0x600, 0x700):
        ids |= {base + n for n in range(1, 128)}  # EMCY, TPDO/RPDO 1-4, SDO, heartbeat
    return ids


def test_custom_ids_avoid_the_cia301_predefined_connection_set():
    custom = {i for i, f, _ in _all_ids() if f in CUSTOM}
    assert not custom & _predefined_connection_set()
    # docs: the custom ranges are 0x101-0x15F and 0x681-0x6FF
    assert all(0x101 <= i <= 0x15F or 0x681 <= i <= 0x6FF for i in custom)


def test_canopen_ids_are_the_predefined_connection_set():
    canopen_ids = {i for i, f, _ in _all_ids() if f not in CUSTOM}
    assert canopen_ids <= _predefined_connection_set()


def test_force_samples_win_arbitration_over_drive_traffic():
    samples = [cob_id(f, n) for f in (Function.FT_SAMPLE_A, Function.FT_SAMPLE_B) for n in range(1, 32)]
    pdos = [cob_id(f, n) for f in (Function.TPDO1, Function.TPDO2, Function.RPDO1, Function.RPDO2)
            for n in range(1, 128)]
    assert max(samples) < min(pdos)


@pytest.mark.parametrize(("identifier", "text"), [
    (0x000, "NMT"),
    (0x080, "SYNC"),
    (0x083, "EMCY node 3"),
    (0x183, "TPDO1 node 3"),
    (0x11F, "FT_SAMPLE_A node 31"),
    (0x77F, "HEARTBEAT node 127"),
    (0x100, "unknown 0x100"),
    (0x7FF, "unknown 0x7ff"),
])
def test_describe(identifier, text):
    assert describe(identifier) == text
