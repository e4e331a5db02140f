"""Bus-level fault injection: drop, delay, corrupt, duplicate; matching; counters; seeding."""

from pathlib import Path

import can
import pytest

from handbus.firmware_sim.faults import FaultInjector
from handbus.firmware_sim.ft_board import FtBoardFirmware
from handbus.firmware_sim.sensor_sources import ConstantWrench
from handbus.ft_calibration import load_calibration
from handbus.protocol.cob_id import Function
from handbus.protocol.ft_board import FtCommand, decode_sample_half, encode_command
from handbus.protocol.nmt import NmtCommand, encode_nmt

TPDO1_3, TPDO2_3, TPDO1_4, SYNC = 0x183, 0x283, 0x184, 0x080
PAYLOAD = bytes(range(1, 9))


def message(arbitration_id, data=PAYLOAD):
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, timestamp=12.5)


def test_no_rules_passes_everything_unchanged():
    injector = FaultInjector(seed=1)
    assert injector.egress(TPDO1_3, PAYLOAD, 0.0) == [(TPDO1_3, PAYLOAD)]
    msg = message(SYNC, b"\x01")
    assert injector.ingress(msg, 0.0) is msg
    assert injector.due(10.0) == []
    assert injector.counters.passed == 2


# -- matching -------------------------------------------------------------------------------
@pytest.mark.parametrize("match, dropped", [
    (TPDO1_3, {TPDO1_3}),
    ({TPDO1_3, TPDO1_4}, {TPDO1_3, TPDO1_4}),
    ([TPDO2_3], {TPDO2_3}),
    (Function.TPDO1, {TPDO1_3, TPDO1_4}),
    ((3, Function.TPDO1), {TPDO1_3}),
    ((Function.TPDO2, 3), {TPDO2_3}),
    (lambda arbitration_id, data: arbitration_id & 0x0F == 4, {TPDO1_4}),
    (lambda arbitration_id, data: data[0] == 0xAA, {SYNC}),
])
def test_match_forms(match, dropped):
    injector = FaultInjector()
    injector.drop(match)
    frames = [(TPDO1_3, PAYLOAD), (TPDO2_3, PAYLOAD), (TPDO1_4, PAYLOAD), (SYNC, b"\xaa")]
    passed = {i for i, d in frames if injector.egress(i, d, 0.0)}
    assert passed == {i for i, _ in frames} - dropped


def test_function_match_tells_sync_from_emcy():
    injector = FaultInjector()
    injector.drop(Function.SYNC)
    assert injector.egress(SYNC, b"", 0.0) == []
    assert injector.egress(0x083, bytes(8), 0.0) == [(0x083, bytes(8))]  # EMCY node 3


def test_bad_match_is_explained():
    with pytest.raises(TypeError, match="predicate"):
        FaultInjector().drop(3.5)


# -- drop -----------------------------------------------------------------------------------
def test_drop_with_count_expires():
    injector = FaultInjector()
    rule = injector.drop(TPDO1_3, count=2)
    results = [injector.egress(TPDO1_3, PAYLOAD, t * 0.001) for t in range(4)]
    assert [len(r) for r in results] == [0, 0, 1, 1]
    assert rule.fired == 2 and rule.exhausted
    assert injector.counters.dropped == 2


def test_drop_on_ingress_returns_none():
    injector = FaultInjector()
    injector.drop(SYNC, count=1)
    assert injector.ingress(message(SYNC, b"\x01"), 0.0) is None
    assert injector.ingress(message(SYNC, b"\x02"), 0.001).data == b"\x02"


def test_direction_limits_a_rule():
    injector = FaultInjector()
    injector.drop(Function.SYNC, direction="ingress")
    assert injector.egress(SYNC, b"\x01", 0.0) == [(SYNC, b"\x01")]
    assert injector.ingress(message(SYNC, b"\x01"), 0.0) is None
    with pytest.raises(ValueError, match="direction"):
        injector.drop(SYNC, direction="sideways")


def test_probabilistic_drop_is_reproducible_by_seed():
    def pattern(seed):
        injector = FaultInjector(seed=seed)
        injector.drop(Function.TPDO1, probability=0.3)
        return [bool(injector.egress(TPDO1_3, PAYLOAD, k * 0.001)) for k in range(2000)]
    first, again, other = pattern(4), pattern(4), pattern(5)
    assert first == again and first != other
    assert 0.25 < first.count(False) / 2000 < 0.35


def test_probability_outside_0_1_is_rejected():
    with pytest.raises(ValueError, match="probability"):
        FaultInjector().drop(SYNC, probability=1.5)


# -- delay ----------------------------------------------------------------------------------
def test_delay_holds_frames_until_due_and_lets_others_overtake():
    injector = FaultInjector()
    injector.delay(TPDO1_3, 0.005)
    assert injector.egress(TPDO1_3, b"\x01", 1.000) == []
    assert injector.egress(TPDO1_3, b"\x02", 1.001) == []
    assert injector.egress(TPDO2_3, b"\x03", 1.002) == [(TPDO2_3, b"\x03")]
    assert injector.held == 2
    assert injector.due(1.0049) == []
    assert injector.due(1.005) == [(TPDO1_3, b"\x01")]
    assert injector.due(1.100) == [(TPDO1_3, b"\x02")]
    assert injector.held == 0 and injector.counters.delayed == 2


def test_frames_released_at_one_instant_keep_their_order():
    injector = FaultInjector()
    injector.delay(Function.TPDO1, 0.010)
    for k in range(5):
        injector.egress(TPDO1_3, bytes([k]), 0.0)
    assert injector.due(0.010) == [(TPDO1_3, bytes([k])) for k in range(5)]


def test_ingress_delay_releases_through_due_ingress():
    injector = FaultInjector()
    injector.delay(SYNC, 0.002, direction="ingress", count=1)
    assert injector.ingress(message(SYNC, b"\x07"), 0.0) is None
    assert injector.due(0.01) == []  # not an egress frame
    (released,) = injector.due_ingress(0.002)
    assert released.data == b"\x07" and released.arbitration_id == SYNC


def test_negative_delay_is_rejected():
    with pytest.raises(ValueError, match="delay"):
        FaultInjector().delay(SYNC, -0.1)


def test_clear_removes_rules_but_releases_held_frames():
    injector = FaultInjector()
    injector.delay(TPDO1_3, 0.5)
    injector.egress(TPDO1_3, b"\x01", 0.0)
    injector.clear()
    assert injector.egress(TPDO1_3, b"\x02", 0.1) == [(TPDO1_3, b"\x02")]
    assert injector.due(0.5) == [(TPDO1_3, b"\x01")]


def test_clear_can_discard_held_frames():
    injector = FaultInjector()
    injector.delay(TPDO1_3, 0.5)
    injector.egress(TPDO1_3, b"\x01", 0.0)
    injector.clear(discard_held=True)
    assert injector.due(1.0) == [] and injector.counters.dropped == 1


# -- corrupt --------------------------------------------------------------------------------
def test_flip_bit_changes_exactly_one_bit():
    injector = FaultInjector(seed=9)
    injector.corrupt(Function.TPDO1, mode="flip_bit")
    for k in range(50):
        ((arbitration_id, data),) = injector.egress(TPDO1_3, PAYLOAD, k * 0.001)
        assert arbitration_id == TPDO1_3 and len(data) == 8
        assert sum(bin(a ^ b).count("1") for a, b in zip(data, PAYLOAD)) == 1
    assert injector.counters.corrupted == 50


def test_truncate_shortens_the_frame():
    injector = FaultInjector(seed=2)
    injector.corrupt(TPDO1_3, mode="truncate")
    outputs = [injector.egress(TPDO1_3, PAYLOAD, 0.0)[0][1] for _ in range(200)]
    assert all(len(out) < 8 and out == PAYLOAD[:len(out)] for out in outputs)  # a cut-off prefix
    assert len({len(out) for out in outputs}) > 3


def test_random_mode_replaces_the_payload_keeping_its_length():
    injector = FaultInjector(seed=3)
    injector.corrupt(SYNC, mode="random", count=100)
    for _ in range(100):
        ((_, data),) = injector.egress(SYNC, b"\x05", 0.0)
        assert len(data) == 1 and data != b"\x05"


def test_corrupt_on_ingress_builds_a_consistent_message():
    injector = FaultInjector(seed=4)
    injector.corrupt(0x683, mode="truncate", count=1)
    out = injector.ingress(message(0x683), 3.0)
    assert out.dlc == len(out.data) < 8 and out.arbitration_id == 0x683 and out.timestamp == 12.5
    assert bytes(out.data) == PAYLOAD[:out.dlc]


def test_empty_payload_has_nothing_to_corrupt():
    injector = FaultInjector()
    rule = injector.corrupt(SYNC)
    assert injector.egress(SYNC, b"", 0.0) == [(SYNC, b"")]
    assert rule.fired == 0


def test_unknown_corrupt_mode_is_rejected():
    with pytest.raises(ValueError, match="flip_bit"):
        FaultInjector().corrupt(SYNC, mode="scramble")


def test_corrupted_then_delayed_frame_stays_corrupted():
    injector = FaultInjector(seed=1)
    injector.corrupt(TPDO1_3, mode="random")
    injector.delay(TPDO1_3, 0.01)
    assert injector.egress(TPDO1_3, PAYLOAD, 0.0) == []
    ((_, data),) = injector.due(0.01)
    assert data != PAYLOAD


# -- duplicate and rule management ----------------------------------------------------------
def test_duplicate_sends_extra_copies():
    injector = FaultInjector()
    injector.duplicate(0x103, copies=2, count=1)
    assert injector.egress(0x103, PAYLOAD, 0.0) == [(0x103, PAYLOAD)] * 3
    assert injector.egress(0x103, PAYLOAD, 0.001) == [(0x103, PAYLOAD)]
    assert injector.counters.duplicated == 2


def test_removed_rule_stops_acting():
    injector = FaultInjector()
    rule = injector.drop(TPDO1_3)
    assert injector.egress(TPDO1_3, PAYLOAD, 0.0) == []
    injector.remove(rule)
    assert injector.egress(TPDO1_3, PAYLOAD, 0.0) == [(TPDO1_3, PAYLOAD)]


def test_first_drop_rule_wins_and_later_rules_see_nothing():
    injector = FaultInjector()
    first = injector.drop(TPDO1_3, count=1)
    second = injector.drop(TPDO1_3)
    injector.egress(TPDO1_3, PAYLOAD, 0.0)
    assert (first.fired, second.fired) == (1, 0)
    injector.egress(TPDO1_3, PAYLOAD, 0.0)
    assert (first.fired, second.fired) == (1, 1)


# -- wired as the runner wires it -----------------------------------------------------------
def test_injector_between_a_board_and_the_bus():
    """Drop every third B frame of node 1's samples on egress; corrupt the host's NMT start once on ingress."""
    calibration = load_calibration(Path(__file__).resolve().parents[2] / "rigs/calibration/ft_10001.toml")
    injector = FaultInjector(seed=0)
    bus: list[tuple[int, bytes]] = []
    sim_time = 0.0
    board = FtBoardFirmware("ft", 1, 10001, calibration, ConstantWrench(), noise_counts=0.0)
    board.attach(lambda arbitration_id, data: bus.extend(injector.egress(arbitration_id, data, sim_time)))
    b_frames_seen = 0

    def every_third_b_frame(arbitration_id, data):
        nonlocal b_frames_seen
        if arbitration_id != 0x121:
            return False
        b_frames_seen += 1
        return b_frames_seen % 3 == 0

    injector.drop(every_third_b_frame)
    injector.corrupt(Function.NMT, mode="truncate", count=1, direction="ingress")

    def deliver(arbitration_id, data):
        msg = injector.ingress(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False), sim_time)
        if msg is not None:
            board.on_frame(msg, sim_time)

    board.on_wall_tick(0.0)
    deliver(0x000, encode_nmt(NmtCommand.START, 0))  # truncated: the board counts and ignores it
    assert board.malformed_frames == 1
    deliver(0x000, encode_nmt(NmtCommand.START, 0))
    deliver(0x681, encode_command(FtCommand.START_STREAM))
    bus.clear()
    for k in range(1, 10):
        sim_time = k * 0.001
        board.on_sim_step(sim_time)
    a = [decode_sample_half(d).sequence for i, d in bus if i == 0x101]
    b = [decode_sample_half(d).sequence for i, d in bus if i == 0x121]
    assert a == list(range(9))
    assert b == [0, 1, 3, 4, 6, 7]
    assert injector.counters.dropped == 3 and injector.counters.corrupted == 1
