"""SDO server of the emulated CiA 402 drives: answers, every abort code, fuzzing."""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handbus.firmware_sim.cia402 import BallScrewTableFirmware, NumpyMotorPlant, NumpyTablePlant, ServoAmpFirmware
from handbus.firmware_sim.cia402.harness import DriveHarness
from handbus.firmware_sim.cia402.object_dictionary import RuntimeObjectDictionary
from handbus.firmware_sim.cia402.sdo_server import SdoServer
from handbus.protocol import sdo
from handbus.protocol.eds import load_eds
from handbus.protocol.nmt import NmtCommand
from handbus.protocol.sdo import AbortCode

NODE_ID = 4


def servo() -> DriveHarness:
    motor = NumpyMotorPlant(2e-5, 119.2 * 2e-5)
    return DriveHarness(ServoAmpFirmware("amp", NODE_ID, motor), motor)


def table() -> DriveHarness:
    plant = NumpyTablePlant()
    return DriveHarness(BallScrewTableFirmware("table", NODE_ID, plant), plant)


def raw_request(cmd: int, index: int, sub: int, data: bytes = b"\0\0\0\0") -> bytes:
    return struct.pack("<BHB4s", cmd, index, sub, data)


def abort_of(h: DriveHarness, payload: bytes) -> int:
    answer = h._single_answer(h.sdo_request(payload))
    assert answer.kind == "abort", answer
    return answer.abort_code


# ---- reads -------------------------------------------------------------------------------

def test_read_answers_with_the_object_size_and_echoes_index():
    h = servo()
    for (index, sub), size in {(0x1018, 1): 4, (0x6041, 0): 2, (0x1001, 0): 1, (0x6061, 0): 1}.items():
        answer = h.sdo_read(index, sub)
        assert (answer.kind, answer.index, answer.subindex, len(answer.data)) == ("read_ok", index, sub, size)
    assert h.read_value(0x1018, 1) == 0x0048424E
    assert h.read_value(0x1400, 1) == 0x200 + NODE_ID  # $NODEID substituted


def test_unknown_index_and_subindex():
    h = servo()
    assert h.sdo_read(0x5555, 0).abort_code == AbortCode.NO_OBJECT
    assert h.sdo_read(0x6092, 1).abort_code == AbortCode.NO_OBJECT      # table-only object
    assert h.sdo_read(0x1018, 9).abort_code == AbortCode.NO_SUBINDEX
    assert h.sdo_read(0x6040, 1).abort_code == AbortCode.NO_SUBINDEX    # VAR has sub 0 only
    assert h.sdo_write(0x1018, 7, 1, size=4).abort_code == AbortCode.NO_SUBINDEX
    assert h.sdo_write(0x5555, 0, 1, size=4).abort_code == AbortCode.NO_OBJECT


# ---- writes ------------------------------------------------------------------------------

def test_write_is_stored_and_read_back():
    h = servo()
    h.write_ok(0x2000, 0, 250)
    assert h.read_value(0x2000) == 250


def test_write_of_the_wrong_size():
    h = servo()
    assert h.sdo_write(0x6040, 0, 6, size=4).abort_code == AbortCode.LENGTH_TOO_HIGH
    assert h.sdo_write(0x6040, 0, 6, size=1).abort_code == AbortCode.LENGTH_TOO_LOW
    assert h.sdo_write(0x2000, 0, 5, size=4).abort_code == AbortCode.LENGTH_TOO_HIGH
    assert h.sdo_write(0x60FF, 0, 5, size=2).abort_code == AbortCode.LENGTH_TOO_LOW
    assert h.read_value(0x2000) == 0  # nothing was stored


def test_write_without_size_indication_takes_the_object_size():
    h = servo()
    cmd = (sdo.CCS_DOWNLOAD_INITIATE << 5) | 0x02  # expedited, size not indicated
    answer = h._single_answer(h.sdo_request(raw_request(cmd, 0x2000, 0, b"\x2c\x01\xff\xff")))
    assert answer.kind == "write_ok"
    assert h.read_value(0x2000) == 300


def test_write_to_read_only_objects():
    h = servo()
    for index, sub in ((0x6041, 0), (0x1000, 0), (0x1018, 1), (0x6502, 0), (0x6064, 0), (0x1400, 0)):
        entry = h.node.od.eds[index, sub]
        assert h.sdo_write(index, sub, 0, size=entry.size).abort_code == AbortCode.READ_ONLY
    # Access is checked before size: a ro object with a wrong size is still "read only".
    assert h.sdo_write(0x6041, 0, 0, size=4).abort_code == AbortCode.READ_ONLY


def test_write_outside_eds_limits():
    h = servo()
    assert h.sdo_write(0x605A, 0, 9).abort_code == AbortCode.VALUE_TOO_HIGH    # HighLimit 8
    assert h.sdo_write(0x605A, 0, -1).abort_code == AbortCode.VALUE_TOO_LOW    # LowLimit 0
    assert h.read_value(0x605A) == 2


def test_invalid_values():
    h = servo()
    assert h.sdo_write(0x605A, 0, 3).abort_code == AbortCode.INVALID_VALUE     # current-limit stop
    for mode in (1, 6, 8, 2, -1):                                              # servo: pv, csv, cst only
        assert h.sdo_write(0x6060, 0, mode).abort_code == AbortCode.INVALID_VALUE
    assert h.read_value(0x6061) == 0
    for mode in (3, 9, 10, 0):
        h.write_ok(0x6060, 0, mode)
        assert h.read_value(0x6061) == mode
    assert h.sdo_write(0x1005, 0, 0x40000080).abort_code == AbortCode.INVALID_VALUE  # SYNC producer
    assert h.sdo_write(0x6083, 0, 0).abort_code == AbortCode.VALUE_TOO_LOW
    assert h.sdo_write(0x608F, 1, 0).abort_code == AbortCode.VALUE_TOO_LOW
    assert h.sdo_write(0x1400, 1, 0x201).abort_code == AbortCode.INVALID_VALUE    # other node's COB-ID
    assert h.sdo_write(0x1800, 2, 0).abort_code == AbortCode.INVALID_VALUE        # acyclic TPDO


def test_table_modes_and_limit_pair():
    h = table()
    assert h.sdo_write(0x6060, 0, 9).abort_code == AbortCode.INVALID_VALUE
    for mode in (1, 3, 6):
        h.write_ok(0x6060, 0, mode)
    assert h.sdo_write(0x607D, 1, 5000).abort_code == AbortCode.MAX_BELOW_MIN   # min above max 4000
    assert h.sdo_write(0x607D, 2, -70000).abort_code == AbortCode.MAX_BELOW_MIN
    h.write_ok(0x607D, 1, -1000)


def test_pdo_mapping_refused_while_operational_and_checked_in_pre_operational():
    h = servo()
    h.nmt(NmtCommand.START)
    for index, sub, value in ((0x1600, 1, 0x60400010), (0x1A00, 0, 3), (0x1800, 2, 1), (0x1401, 1, 0x80000304)):
        assert h.sdo_write(index, sub, value).abort_code == AbortCode.DEVICE_STATE
    h.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    h.write_ok(0x1600, 1, 0x60400010)
    assert h.sdo_write(0x1600, 1, 0x60410010).abort_code == AbortCode.NOT_MAPPABLE   # ro in an RPDO
    assert h.sdo_write(0x1600, 1, 0x60400020).abort_code == AbortCode.NOT_MAPPABLE   # wrong bit length
    assert h.sdo_write(0x1600, 1, 0x60830020).abort_code == AbortCode.NOT_MAPPABLE   # not mappable
    assert h.sdo_write(0x1A00, 1, 0x55550010).abort_code == AbortCode.NOT_MAPPABLE   # no such object
    assert h.sdo_write(0x1600, 1, 0x60FF0020).abort_code == AbortCode.PDO_LENGTH     # 32+8+32 bits
    assert h.sdo_write(0x1600, 0, 4).abort_code == AbortCode.VALUE_TOO_HIGH


def test_unit_factors_refused_while_enabled():
    h = servo()
    h.enable(9)
    assert h.sdo_write(0x608F, 1, 4000).abort_code == AbortCode.DEVICE_STATE
    assert h.sdo_write(0x6075, 0, 3000).abort_code == AbortCode.DEVICE_STATE
    h.controlword(0x06)
    h.write_ok(0x608F, 1, 4000)


# ---- protocol ----------------------------------------------------------------------------

@pytest.mark.parametrize("cmd", [
    0x20,                                  # download initiate, segmented (e=0)
    0x21,                                  # segmented with size indicated
    0x00, 0x10,                            # download segment (no transfer in progress)
    0x60, 0x70,                            # upload segment
    0xA0, 0xA4,                            # block upload
    0xC0, 0xC6,                            # block download
    0xE0,                                  # ccs 7: not defined
])
def test_segmented_block_and_unknown_command_specifiers(cmd):
    assert abort_of(servo(), raw_request(cmd, 0x1018, 1)) == AbortCode.BAD_COMMAND_SPECIFIER


def test_no_answer_to_client_abort_or_wrong_dlc():
    h = servo()
    assert h.sdo_request(sdo.encode_abort(0x1018, 1, AbortCode.TIMEOUT)) == []
    before = h.node.malformed_frames
    for n in (0, 1, 4, 7):
        assert h.sdo_request(sdo.encode_read(0x1018, 1)[:n]) == []
    assert h.node.malformed_frames == before + 4
    assert h.sdo_read(0x1018, 1).kind == "read_ok"  # still serving


def test_sdo_in_each_nmt_state():
    h = servo()
    assert h.sdo_read(0x1000).kind == "read_ok"              # pre-operational
    h.nmt(NmtCommand.START)
    assert h.sdo_read(0x1000).kind == "read_ok"              # operational
    h.nmt(NmtCommand.STOP)
    assert h.sdo_request(sdo.encode_read(0x1000, 0)) == []   # stopped: no answer
    h.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert h.sdo_read(0x1000).kind == "read_ok"


def test_read_of_write_only_and_write_of_const(tmp_path):
    eds = tmp_path / "wo.eds"
    eds.write_text(
        "[1000]\nParameterName=Device type\nObjectType=0x7\nDataType=0x0007\nAccessType=const\nDefaultValue=1\n"
        "[2001]\nParameterName=Command\nObjectType=0x7\nDataType=0x0006\nAccessType=wo\nDefaultValue=0\n")
    server = SdoServer(RuntimeObjectDictionary(load_eds(eds)))
    read_wo = sdo.decode_response(server.handle(sdo.encode_read(0x2001, 0)))
    assert read_wo.abort_code == AbortCode.WRITE_ONLY
    assert sdo.decode_response(server.handle(sdo.encode_write(0x2001, 0, b"\1\0"))).kind == "write_ok"
    write_const = sdo.decode_response(server.handle(sdo.encode_write(0x1000, 0, b"\0\0\0\0")))
    assert write_const.abort_code == AbortCode.READ_ONLY


# ---- fuzzing -----------------------------------------------------------------------------

KNOWN_ABORTS = {int(code) for code in AbortCode}


def _objects():
    motor = NumpyMotorPlant(2e-5, 119.2 * 2e-5)
    keys = set(ServoAmpFirmware("x", 1, motor).od.eds.entries)
    keys |= set(BallScrewTableFirmware("y", 1, NumpyTablePlant()).od.eds.entries)
    return sorted(keys)


OBJECTS = _objects()

random_payload = st.binary(min_size=0, max_size=8)
targeted_payload = st.builds(
    lambda cmd, key, sub_delta, data: raw_request(cmd, key[0], (key[1] + sub_delta) & 0xFF, data),
    st.sampled_from([0x40, 0x2F, 0x2B, 0x27, 0x23, 0x22, 0x20, 0x60, 0x80, 0xE0]) | st.integers(0, 255),
    st.sampled_from(OBJECTS),
    st.sampled_from([0, 0, 0, 1]),
    st.binary(min_size=4, max_size=4),
)


def check_answers(h: DriveHarness, payload: bytes, answers) -> None:
    sdo_answers = [a for a in answers if a[0] == 0x580 + NODE_ID]
    documented_silence = len(payload) != 8 or payload[0] >> 5 == sdo.CS_ABORT
    if documented_silence:
        assert sdo_answers == []
        return
    assert len(sdo_answers) == 1
    answer = sdo.decode_response(sdo_answers[0][1])
    _, index, sub, _ = struct.unpack("<BHB4s", payload)
    assert (answer.index, answer.subindex) == (index, sub)
    assert answer.kind in ("read_ok", "write_ok", "abort")
    if answer.kind == "abort":
        assert answer.abort_code in KNOWN_ABORTS
    if answer.kind == "read_ok":
        assert len(answer.data) == h.node.od.eds[index, sub].size


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["servo", "table"]), operational=st.booleans(),
       requests=st.lists(random_payload | targeted_payload, min_size=1, max_size=25))
def test_random_requests_never_crash_and_get_one_wellformed_answer(kind, operational, requests):
    h = servo() if kind == "servo" else table()
    if operational:
        h.nmt(NmtCommand.START)
    for payload in requests:
        answers = h.sdo_request(payload)
        check_answers(h, payload, answers)
        h.step(1e-3)      # the firmware runs between requests: writes must leave it consistent
        h.sync()
    assert h.node.sdo.internal_errors == 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames=st.lists(st.tuples(st.sampled_from([0x000, 0x080, 0x200, 0x300, 0x600]), random_payload),
                       min_size=1, max_size=30))
def test_random_frames_on_every_id_never_crash(frames):
    h = servo()
    h.nmt(NmtCommand.START)
    for base, payload in frames:
        h.send(base + (NODE_ID if base else 0), payload)
        h.step(1e-3)
        h.sync()
    assert h.node.sdo.internal_errors == 0
