"""The precompiled PDO codecs equal canopen's reading of the EDS mapping objects.

canopen builds its PDO maps from 0x1400/0x1600 (RPDO) and 0x1800/0x1A00 (TPDO) of each
shipped EDS (``read(from_od=True)``, no bus); its per-variable encoding concatenated in
mapping order must be our single ``struct`` call, both ways, for random values.
"""

from __future__ import annotations

import functools
import struct

import canopen
import pytest
from canopen import objectdictionary as od_module
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.errors import ProtocolError
from handbus.protocol import definition_path, pdo
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.eds import DATA_TYPES, packaged_eds

PROPERTY = settings(max_examples=400, deadline=None)
EDS_FILES = ["servo_amp.eds", "ball_screw_table.eds"]
NODE_IDS = (1, 2, 3, 17, 64, 100, 126, 127)

#: name -> (encode, decode, struct, function, canopen PDO group, PDO number, mapping index)
PDOS = {
    "rpdo1": (pdo.encode_rpdo1, pdo.decode_rpdo1, pdo.RPDO1, Function.RPDO1, "rpdo", 1, 0x1600),
    "rpdo2": (pdo.encode_rpdo2, pdo.decode_rpdo2, pdo.RPDO2, Function.RPDO2, "rpdo", 2, 0x1601),
    "tpdo1": (pdo.encode_tpdo1, pdo.decode_tpdo1, pdo.TPDO1, Function.TPDO1, "tpdo", 1, 0x1A00),
    "tpdo2": (pdo.encode_tpdo2, pdo.decode_tpdo2, pdo.TPDO2, Function.TPDO2, "tpdo", 2, 0x1A01),
}


@functools.lru_cache(maxsize=None)
def canopen_node(eds: str, node_id: int) -> canopen.RemoteNode:
    """A canopen node on a bus-less network with its PDO maps read from the EDS defaults."""
    network = canopen.Network()
    node = canopen.RemoteNode(node_id, canopen.import_od(str(definition_path(eds)), node_id))
    network.add_node(node)
    node.rpdo.read(from_od=True)
    node.tpdo.read(from_od=True)
    return node


def canopen_map(eds: str, name: str, node_id: int = 1):
    group, number = PDOS[name][4], PDOS[name][5]
    return getattr(canopen_node(eds, node_id), group)[number]


def _value_range(variable) -> tuple[int, int]:
    """Range of a canopen variable's data type, from canopen's own struct for it."""
    codec = od_module.ODVariable.STRUCT_TYPES[variable.od.data_type]
    bits = codec.size * 8
    if codec.format[-1].islower():
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return 0, (1 << bits) - 1


@pytest.mark.parametrize("eds", EDS_FILES)
@pytest.mark.parametrize("name", list(PDOS))
def test_mapping_table_is_what_canopen_and_our_eds_reader_find(eds, name):
    pdo_map = canopen_map(eds, name)
    assert tuple((v.index, v.subindex, v.length) for v in pdo_map.map) == pdo.MAPPING[name]
    ours = packaged_eds(eds)
    mapping_index = PDOS[name][6]
    count = ours[(mapping_index, 0)].default
    entries = [ours[(mapping_index, sub)].default for sub in range(1, count + 1)]
    assert tuple((e >> 16, e >> 8 & 0xFF, e & 0xFF) for e in entries) == pdo.MAPPING[name]


@pytest.mark.parametrize("eds", EDS_FILES)
@pytest.mark.parametrize("name", list(PDOS))
def test_struct_layout_follows_the_mapped_data_types(eds, name):
    codec = PDOS[name][2]
    pdo_map = canopen_map(eds, name)
    # (size, signed) of each field: canopen spells INTEGER32 "l", we spell it "i"
    ours = [(struct.calcsize("<" + c), c.islower()) for c in codec.format.lstrip("<")]
    theirs = [(od_module.ODVariable.STRUCT_TYPES[v.od.data_type].size,
               od_module.ODVariable.STRUCT_TYPES[v.od.data_type].format[-1].islower())
              for v in pdo_map.map]
    assert ours == theirs
    assert codec.format == "<" + "".join(DATA_TYPES[v.od.data_type][0][1] for v in pdo_map.map)
    assert codec.size * 8 == pdo_map.length == sum(bits for _, _, bits in pdo.MAPPING[name])
    assert all(v.od.pdo_mappable for v in pdo_map.map)


@pytest.mark.parametrize("eds", EDS_FILES)
@pytest.mark.parametrize("name", list(PDOS))
def test_cob_ids_and_transmission_types_for_every_node_id(eds, name):
    function = PDOS[name][3]
    for node_id in NODE_IDS:
        pdo_map = canopen_map(eds, name, node_id)
        assert pdo_map.cob_id == cob_id(function, node_id)
        assert pdo_map.enabled
        # docs: TPDOs on every SYNC (type 1), RPDOs act on reception (event driven)
        assert pdo_map.trans_type == (1 if name.startswith("tpdo") else 255)


@pytest.mark.parametrize("eds", EDS_FILES)
def test_cob_id_defaults_resolve_nodeid_in_our_reader(eds):
    comm = {"rpdo1": 0x1400, "rpdo2": 0x1401, "tpdo1": 0x1800, "tpdo2": 0x1801}
    for node_id in NODE_IDS:
        ours = packaged_eds(eds, node_id)
        for name, index in comm.items():
            assert ours[(index, 1)].default == cob_id(PDOS[name][3], node_id), (name, node_id)


@PROPERTY
@given(data=st.data())
@pytest.mark.parametrize("eds", EDS_FILES)
@pytest.mark.parametrize("name", list(PDOS))
def test_encoding_equals_canopen_variables_concatenated(eds, name, data):
    encode, decode = PDOS[name][0], PDOS[name][1]
    pdo_map = canopen_map(eds, name)
    values = [data.draw(st.integers(*_value_range(v)), label=v.name) for v in pdo_map.map]
    for variable, value in zip(pdo_map.map, values):
        variable.raw = value
    expected = b"".join(v.od.encode_raw(x) for v, x in zip(pdo_map.map, values))
    ours = encode(*values)
    assert ours == bytes(pdo_map.data) == expected
    assert list(decode(ours)) == values


@PROPERTY
@given(data=st.data())
@pytest.mark.parametrize("eds", EDS_FILES)
@pytest.mark.parametrize("name", list(PDOS))
def test_any_frame_decodes_like_canopen(eds, name, data):
    decode, codec = PDOS[name][1], PDOS[name][2]
    frame = data.draw(st.binary(min_size=codec.size, max_size=codec.size))
    pdo_map = canopen_map(eds, name)
    pdo_map.data = bytearray(frame)
    assert list(decode(frame)) == [v.raw for v in pdo_map.map]


@PROPERTY
@given(name=st.sampled_from(list(PDOS)), frame=st.binary(max_size=9))
def test_wrong_dlc_is_a_protocol_error(name, frame):
    decode, codec = PDOS[name][1], PDOS[name][2]
    if len(frame) == codec.size:
        decode(frame)
        return
    with pytest.raises(ProtocolError, match=f"{name.upper()} must have DLC {codec.size}, got {len(frame)}"):
        decode(frame)


def test_decoded_fields_are_named_in_mapping_order():
    assert pdo.decode_tpdo1(pdo.encode_tpdo1(0x0237, 9, -5)) == pdo.Tpdo1(
        statusword=0x0237, mode_display=9, velocity_actual=-5)
    assert pdo.decode_tpdo2(pdo.encode_tpdo2(-7, 300, -250)) == pdo.Tpdo2(
        position_actual=-7, current_actual=300, torque_actual=-250)
    assert pdo.decode_rpdo1(pdo.encode_rpdo1(0x000F, 10, 123)) == pdo.Rpdo1(
        controlword=0x000F, mode=10, target_velocity=123)
    assert pdo.decode_rpdo2(pdo.encode_rpdo2(4000, -1000)) == pdo.Rpdo2(
        target_position=4000, target_torque=-1000)
