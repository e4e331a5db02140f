"""The identifier table of docs/protocol.md is the contract: the code and hand.dbc must say
the same. The table is parsed from the document itself, so editing either side alone fails.
"""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import pytest

from handbus.protocol import definition_path, emcy, nmt, pdo, sdo
from handbus.protocol.cob_id import BASE, Function, cob_id

PROTOCOL_MD = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"

#: Row names of the docs table -> the function they describe.
DOC_ROW_FUNCTION = {
    "NMT command": Function.NMT,
    "SYNC": Function.SYNC,
    "EMCY": Function.EMCY,
    "F/T sample A (gauges 0-2)": Function.FT_SAMPLE_A,
    "F/T sample B (gauges 3-5)": Function.FT_SAMPLE_B,
    "tactile image segment": Function.TACTILE_SEGMENT,
    "TPDO1": Function.TPDO1,
    "RPDO1": Function.RPDO1,
    "TPDO2": Function.TPDO2,
    "RPDO2": Function.RPDO2,
    "SDO response": Function.SDO_RESPONSE,
    "SDO request": Function.SDO_REQUEST,
    "F/T command": Function.FT_COMMAND,
    "F/T response": Function.FT_RESPONSE,
    "tactile command": Function.TACTILE_COMMAND,
    "tactile response": Function.TACTILE_RESPONSE,
    "heartbeat": Function.HEARTBEAT,
}

_ROW = re.compile(r"^\|\s*([^|]+?)\s*\|\s*(0x[0-9A-Fa-f]+)(\s*\+\s*id)?\s*\|\s*([^|]+?)\s*\|\s*(\d+)")


def _doc_table() -> dict[Function, tuple[int, bool, int]]:
    """function -> (identifier base, whether ``+ id`` is added, DLC) as the document says."""
    rows = {}
    for line in PROTOCOL_MD.read_text(encoding="utf-8").splitlines():
        m = _ROW.match(line)
        if m and m.group(1) in DOC_ROW_FUNCTION:
            rows[DOC_ROW_FUNCTION[m.group(1)]] = (int(m.group(2), 16), bool(m.group(3)), int(m.group(5)))
    return rows


DOC = _doc_table()
DBC = cantools.database.load_file(str(definition_path("hand.dbc")))


def test_docs_table_lists_every_function_once():
    assert set(DOC) == set(Function), "docs/protocol.md identifier table and cob_id.Function differ"


@pytest.mark.parametrize("function", list(Function), ids=lambda f: f.name)
def test_identifier_base_matches_docs(function):
    base, per_node, _ = DOC[function]
    assert BASE[function] == base
    if per_node:
        assert cob_id(function, 1) == base + 1
    else:
        assert function in (Function.NMT, Function.SYNC)


def test_dbc_messages_are_the_documented_custom_frames():
    custom = {Function.FT_SAMPLE_A, Function.FT_SAMPLE_B, Function.TACTILE_SEGMENT,
              Function.FT_COMMAND, Function.FT_RESPONSE, Function.TACTILE_COMMAND,
              Function.TACTILE_RESPONSE}
    assert {m.name for m in DBC.messages} == {f.name for f in custom}
    for function in custom:
        message = DBC.get_message_by_name(function.name)
        base, per_node, dlc = DOC[function]
        assert (message.frame_id, message.length) == (base, dlc), function.name
        assert per_node and not message.is_extended_frame
        assert dlc == 8


def test_expected_frame_ids_in_docs_for_custom_frames():
    # The concrete numbers the brief and the firmware authors rely on.
    assert [DBC.get_message_by_name(f.name).frame_id for f in (
        Function.FT_SAMPLE_A, Function.FT_SAMPLE_B, Function.TACTILE_SEGMENT, Function.FT_COMMAND,
        Function.FT_RESPONSE, Function.TACTILE_COMMAND, Function.TACTILE_RESPONSE,
    )] == [0x100, 0x120, 0x140, 0x680, 0x6A0, 0x6C0, 0x6E0]


@pytest.mark.parametrize(("function", "size"), [
    (Function.TPDO1, pdo.TPDO1.size),
    (Function.RPDO1, pdo.RPDO1.size),
    (Function.TPDO2, pdo.TPDO2.size),
    (Function.RPDO2, pdo.RPDO2.size),
    (Function.EMCY, len(emcy.encode_emcy(0x1000, 1))),
    (Function.SDO_REQUEST, len(sdo.encode_read(0x6041, 0))),
    (Function.SDO_RESPONSE, len(sdo.encode_write_response(0x6041, 0))),
    (Function.NMT, len(nmt.encode_nmt(nmt.NmtCommand.START, 0))),
    (Function.SYNC, len(nmt.encode_sync(1))),
    (Function.HEARTBEAT, len(nmt.encode_heartbeat(nmt.NmtState.OPERATIONAL))),
], ids=lambda v: getattr(v, "name", str(v)))
def test_codec_frame_lengths_match_documented_dlc(function, size):
    assert size == DOC[function][2]
