"""``handbus.protocol.eds.load_eds`` reads the shipped EDS files exactly as canopen does,
plus the error paths of the reader (a bad EDS is a ConfigError naming the file and entry).
"""

from __future__ import annotations

import functools
import struct

import canopen
import pytest
from canopen import objectdictionary as od_module
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.errors import ConfigError
from handbus.protocol import definition_path
from handbus.protocol.eds import DATA_TYPES, load_eds, packaged_eds

EDS_FILES = ["servo_amp.eds", "ball_screw_table.eds"]
NODE_IDS = [1, 5, 42, 127]


@functools.lru_cache(maxsize=None)
def canopen_variables(eds: str, node_id: int) -> dict[tuple[int, int], od_module.ODVariable]:
    """canopen's dictionary flattened to (index, subindex) -> variable; VARs at subindex 0."""
    od = canopen.import_od(str(definition_path(eds)), node_id)
    flat = {}
    for obj in od.values():
        if isinstance(obj, od_module.ODVariable):
            flat[(obj.index, 0)] = obj
        else:
            for sub in obj.values():
                flat[(obj.index, sub.subindex)] = sub
    return flat


@functools.lru_cache(maxsize=None)
def our_dictionary(eds: str):
    return packaged_eds(eds)


def _type_range(data_type: int) -> tuple[int, int]:
    codec = od_module.ODVariable.STRUCT_TYPES[data_type]
    bits = codec.size * 8
    signed = codec.format[-1].islower()
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)


@pytest.mark.parametrize("node_id", NODE_IDS)
@pytest.mark.parametrize("eds", EDS_FILES)
def test_same_entries_as_canopen(eds, node_id):
    ours = packaged_eds(eds, node_id)
    theirs = canopen_variables(eds, node_id)
    assert set(ours.entries) == set(theirs)
    for key, var in theirs.items():
        entry = ours[key]
        where = f"{eds} 0x{key[0]:04X}:{key[1]}"
        assert entry.name == var.name, where
        assert entry.data_type == var.data_type, where
        assert entry.access == var.access_type, where
        assert entry.default == var.default, where
        assert (entry.low, entry.high) == (var.min, var.max), where
        assert entry.pdo_mappable == var.pdo_mappable, where
        assert (entry.readable, entry.writable) == (var.readable, var.writable), where
        assert entry.size * 8 == len(var), where


@pytest.mark.parametrize("eds", EDS_FILES)
def test_nodeid_defaults_follow_the_node_id(eds):
    # The COB-ID defaults are the only $NODEID entries; they must actually move with the id.
    for node_id in NODE_IDS:
        ours = packaged_eds(eds, node_id)
        assert ours[(0x1400, 1)].default == 0x200 + node_id
        assert ours[(0x1801, 1)].default == 0x280 + node_id


@pytest.mark.parametrize("eds", EDS_FILES)
def test_limits_are_the_eds_limits_or_the_type_range(eds):
    ours = packaged_eds(eds)
    for key, var in canopen_variables(eds, 1).items():
        lo, hi = _type_range(var.data_type)
        expected = (lo if var.min is None else var.min, hi if var.max is None else var.max)
        assert ours[key].limits() == expected, key
    assert ours[(0x605A, 0)].limits() == (0, 8)  # the one object with explicit limits


@settings(max_examples=400, deadline=None)
@given(data=st.data())
@pytest.mark.parametrize("eds", EDS_FILES)
def test_entry_codec_equals_canopen_raw_codec(eds, data):
    variables = canopen_variables(eds, 1)
    key = data.draw(st.sampled_from(sorted(variables)), label="object")
    var, entry = variables[key], our_dictionary(eds)[key]
    value = data.draw(st.integers(*_type_range(var.data_type)), label="value")
    encoded = entry.encode(value)
    assert encoded == var.encode_raw(value)
    assert entry.decode(encoded) == var.decode_raw(encoded) == value


def test_data_type_table_matches_canopen():
    for data_type, (fmt, name) in DATA_TYPES.items():
        theirs = od_module.ODVariable.STRUCT_TYPES[data_type]
        assert theirs.size == struct.calcsize(fmt), name
        assert theirs.format[-1].islower() == fmt[-1].islower(), name
        assert getattr(od_module, name) == data_type


def test_dictionary_lookup_api():
    od = packaged_eds("ball_screw_table.eds", 3)
    assert (0x6092, 1) in od and (0x6092, 3) not in od
    assert od.get(0x6092, 1).name == "Feed (um)"
    assert od.get(0x6092, 3) is None
    assert od.has_index(0x6092) and not od.has_index(0x6093)
    assert od.defaults()[(0x1018, 4)] == 0x2001
    with pytest.raises(KeyError, match="0x6093:0 not in .*ball_screw_table.eds"):
        od[(0x6093, 0)]
    # ARRAY/RECORD headers are not entries: only their subs carry data
    assert (0x6092, 0) in od and od[(0x6092, 0)].default == 2


def test_servo_has_no_ball_screw_objects():
    servo = packaged_eds("servo_amp.eds")
    assert not servo.has_index(0x6092)
    assert not servo.has_index(0x6098)


# ---- reader error paths -----------------------------------------------------------------

_VAR = """[{index}]
ParameterName=Thing
ObjectType=0x7
DataType={data_type}
AccessType=rw
DefaultValue={default}
PDOMapping=0
"""


def _write(tmp_path, text: str):
    path = tmp_path / "bad.eds"
    path.write_text(text, encoding="utf-8")
    return path


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="EDS file not found"):
        load_eds(tmp_path / "nope.eds")


def test_non_integer_default_names_the_section(tmp_path):
    path = _write(tmp_path, _VAR.format(index="2001", data_type="0x0006", default="lots"))
    with pytest.raises(ConfigError, match=r"\[2001\] DefaultValue: 'lots' is not an integer"):
        load_eds(path)


def test_unsupported_data_type_names_the_section(tmp_path):
    path = _write(tmp_path, _VAR.format(index="1008", data_type="0x0009", default="x"))
    with pytest.raises(ConfigError, match=r"\[1008\]: data type 0x0009 not supported"):
        load_eds(path)


def test_file_without_objects_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no object dictionary entries"):
        load_eds(_write(tmp_path, "[FileInfo]\nFileName=bad.eds\n"))


def test_file_that_is_not_ini_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not a valid EDS"):
        load_eds(_write(tmp_path, "DataType=0x0006\n[2001]\n"))


def test_nodeid_expression_and_defaults(tmp_path):
    path = _write(tmp_path, _VAR.format(index="2001", data_type="0x0007", default="$NODEID+0x180")
                  + "\n[2002]\nDataType=0x0005\n")
    od = load_eds(path, node_id=9)
    assert od[(0x2001, 0)].default == 0x189
    # a bare entry: rw, default 0, no limits, not mappable
    bare = od[(0x2002, 0)]
    assert (bare.access, bare.default, bare.low, bare.high, bare.pdo_mappable) == ("rw", 0, None, None, False)
