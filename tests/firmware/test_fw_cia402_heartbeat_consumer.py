"""The emulated drive's heartbeat consumer 0x1016 and its reaction 0x6007 (CiA 301 7.2.8.3.2.2,
CiA 402-2 6.4.4). Wall time is passed explicitly (DriveHarness.tick), so nothing sleeps.

Before this, 0x1016 was writable but did nothing: a drive kept running at speed with its
master's heartbeat gone."""

from __future__ import annotations

import pytest

from handbus.firmware_sim.cia402 import BallScrewTableFirmware, NumpyMotorPlant, NumpyTablePlant, ServoAmpFirmware
from handbus.firmware_sim.cia402.harness import DriveHarness
from handbus.firmware_sim.cia402.heartbeat_consumer import encode_entry
from handbus.protocol.cia402 import PowerState, StatusBit
from handbus.protocol.emcy import EmcyCode, decode_emcy
from handbus.protocol.nmt import NmtCommand, NmtState
from handbus.protocol.sdo import AbortCode

NODE = 6
MASTER = 127
EMCY = 0x80 + NODE
MASTER_HEARTBEAT = 0x700 + MASTER


def servo() -> DriveHarness:
    motor = NumpyMotorPlant(2e-5, 119.2 * 2e-5)
    return DriveHarness(ServoAmpFirmware("amp", NODE, motor), motor)


def watched(h: DriveHarness, time_ms: int = 80, producer: int = MASTER) -> DriveHarness:
    h.write_ok(0x1016, 1, encode_entry(producer, time_ms))
    return h


def enabled(h: DriveHarness, mode: int = 9) -> DriveHarness:
    h.nmt(NmtCommand.START)
    for word in (0x06, 0x07, 0x0F):
        h.rpdo1(word, mode, 0)
    assert h.node.psm.state == PowerState.OPERATION_ENABLED
    return h


def beat(h: DriveHarness, at: float, producer: int = MASTER, state: NmtState = NmtState.OPERATIONAL):
    h.wall_time = at
    return h.send(0x700 + producer, bytes([state]))


def run_ticks(h: DriveHarness, start: float, end: float, step: float = 0.001) -> list:
    """Ticks every ``step`` s from ``start`` to ``end`` (inclusive); the frames sent."""
    frames, n = [], 0
    while start + n * step <= end + 1e-12:
        frames += h.tick(start + n * step)
        n += 1
    return frames


def emcy_codes(frames) -> list[int]:
    return [decode_emcy(d).code for i, d in frames if i == EMCY]


def test_the_drive_quick_stops_and_sends_emcy_8130_when_the_master_heartbeat_stops():
    h = enabled(watched(servo(), 80))
    for k in range(10):                                   # master beats every 20 ms
        beat(h, 0.1 + 0.02 * k)
        assert emcy_codes(run_ticks(h, 0.1 + 0.02 * k, 0.1 + 0.02 * k + 0.019)) == []
    last = 0.1 + 0.02 * 9
    assert h.node.psm.state == PowerState.OPERATION_ENABLED
    frames = run_ticks(h, last + 0.020, last + 0.079)
    assert emcy_codes(frames) == [] and h.node.psm.state == PowerState.OPERATION_ENABLED
    frames = run_ticks(h, last + 0.080, last + 0.080)     # the first tick at the consumer time
    assert emcy_codes(frames) == [EmcyCode.HEARTBEAT_ERROR]
    emcy = decode_emcy([d for i, d in frames if i == EMCY][0])
    assert emcy.manufacturer[0] == MASTER and emcy.error_register & 0x10    # communication error
    # 0x6007 default 3: quick stop (0x605A default 2: ramp on 0x6085, then switch on disabled)
    assert h.read_value(0x6007) == 3
    assert h.node.psm.state == PowerState.QUICK_STOP_ACTIVE
    assert h.read_value(0x603F) == EmcyCode.HEARTBEAT_ERROR
    assert h.statusword() >> StatusBit.WARNING & 1
    (event,) = h.node.heartbeat_consumer.events
    assert event.producer == MASTER and event.last_seen == pytest.approx(last)
    assert event.latency_s == pytest.approx(0.080) and not event.deferred
    # one event per loss, not one per tick
    assert emcy_codes(run_ticks(h, last + 0.081, last + 0.3)) == []
    assert h.node.heartbeat_losses == 1


def test_the_error_resets_when_the_master_beats_again_and_the_drive_stays_stopped():
    h = enabled(watched(servo(), 50))
    beat(h, 0.1)
    run_ticks(h, 0.1, 0.2)
    assert h.node.psm.state == PowerState.QUICK_STOP_ACTIVE
    answers = beat(h, 0.25)
    assert emcy_codes(answers) == [EmcyCode.NO_ERROR]
    assert h.read_value(0x603F) == 0
    assert h.node.psm.state in (PowerState.QUICK_STOP_ACTIVE, PowerState.SWITCH_ON_DISABLED)
    # watched again from that heartbeat on: a second loss is a second event
    assert emcy_codes(run_ticks(h, 0.25, 0.31)) == [EmcyCode.HEARTBEAT_ERROR]
    assert len(h.node.heartbeat_consumer.events) == 2


@pytest.mark.parametrize("option, state", [(0, PowerState.OPERATION_ENABLED),
                                           (1, PowerState.FAULT_REACTION_ACTIVE),
                                           (2, PowerState.SWITCH_ON_DISABLED),
                                           (3, PowerState.QUICK_STOP_ACTIVE)])
def test_the_reaction_is_the_abort_connection_option_code_6007(option, state):
    h = servo()
    h.write_ok(0x6007, 0, option)
    enabled(watched(h, 30))
    beat(h, 0.1)
    frames = run_ticks(h, 0.1, 0.15)
    assert emcy_codes(frames) == [EmcyCode.HEARTBEAT_ERROR]
    assert h.node.psm.state == state
    if option == 1:      # a fault: the master's return does not clear it, a fault reset does
        h.step(5e-4)
        assert h.node.psm.state == PowerState.FAULT
        assert emcy_codes(beat(h, 0.2)) == []
        assert h.read_value(0x603F) == EmcyCode.HEARTBEAT_ERROR
        h.rpdo1(0x80, 9, 0)
        assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED and h.read_value(0x603F) == 0


def test_6007_is_in_both_eds_files_and_refuses_what_the_drive_does_not_do():
    table = DriveHarness(BallScrewTableFirmware("table", NODE, NumpyTablePlant()), None)
    for h in (servo(), table):
        assert h.read_value(0x6007) == 3
        assert h.sdo_write(0x6007, 0, 4).abort_code == AbortCode.VALUE_TOO_HIGH
        assert h.sdo_write(0x6007, 0, -1).abort_code == AbortCode.VALUE_TOO_LOW
        assert h.read_value(0x1016, 0) >= 1


def test_no_event_before_the_first_heartbeat_and_none_when_unused():
    h = enabled(watched(servo(), 20))
    assert emcy_codes(run_ticks(h, 0.0, 1.0, 0.005)) == []
    assert h.node.heartbeat_consumer.events == [] and h.node.psm.state == PowerState.OPERATION_ENABLED
    h2 = enabled(servo())                                  # 0x1016:1 = 0: nothing watched
    beat(h2, 0.1)
    run_ticks(h2, 0.1, 1.0, 0.005)
    assert h2.node.heartbeat_consumer.events == [] and h2.node.psm.state == PowerState.OPERATION_ENABLED


def test_only_the_configured_producer_is_watched():
    h = enabled(watched(servo(), 30, producer=100))
    beat(h, 0.1, producer=MASTER)                          # somebody else's heartbeat
    run_ticks(h, 0.1, 0.3)
    assert h.node.heartbeat_consumer.events == []
    beat(h, 0.3, producer=100)
    run_ticks(h, 0.3, 0.34)
    assert [e.producer for e in h.node.heartbeat_consumer.events] == [100]


def test_entries_are_checked_as_cia_301_says():
    h = servo()
    assert h.sdo_write(0x1016, 1, 0x01_7F_0050).abort_code == AbortCode.INVALID_VALUE     # reserved bits
    assert h.sdo_write(0x1016, 1, encode_entry(200, 50)).abort_code == AbortCode.INVALID_VALUE
    h.write_ok(0x1016, 1, encode_entry(MASTER, 0))           # time 0: unused
    assert h.node.heartbeat_consumer.watched == {}
    h.write_ok(0x1016, 1, encode_entry(MASTER, 100))
    assert h.node.heartbeat_consumer.watched == {MASTER: 0.1}
    assert h.read_value(0x1016, 1) == MASTER << 16 | 100


def test_rewriting_the_entry_while_lost_ends_the_error():
    h = enabled(watched(servo(), 30))
    beat(h, 0.1)
    run_ticks(h, 0.1, 0.15)
    assert h.read_value(0x603F) == EmcyCode.HEARTBEAT_ERROR
    h.write_ok(0x1016, 1, 0)                               # the master stops being watched
    assert emcy_codes(h.take()) == [EmcyCode.NO_ERROR]
    assert h.read_value(0x603F) == 0


def test_a_stall_of_the_emulator_itself_defers_the_event_by_one_tick():
    # The node did not run for 200 ms: the master's heartbeats may wait unread in its
    # socket, so the first tick after the stall does not judge; the next one does.
    h = enabled(watched(servo(), 50))
    beat(h, 0.1)
    run_ticks(h, 0.1, 0.11)
    assert emcy_codes(h.tick(0.31)) == []                  # first tick after the stall
    beat(h, 0.3105)                                        # the heartbeat that was waiting
    assert emcy_codes(h.tick(0.311)) == []
    assert h.node.heartbeat_consumer.events == []
    # a master that is really gone is caught one tick later
    run_ticks(h, 0.312, 0.3604)
    h.tick(0.6)
    assert emcy_codes(h.tick(0.601)) == [EmcyCode.HEARTBEAT_ERROR]
    assert h.node.heartbeat_consumer.events[-1].deferred


def test_frames_waiting_unhandled_hold_the_event_at_most_one_more_consumer_time():
    # In lock-step the runner hands a node one frame between ticks: after a burst the host's
    # heartbeat can be on the bus but not yet handled. The drive then judges once the
    # backlog is gone, and a backlog that never ends still stops it one consumer time later.
    h = enabled(watched(servo(), 50))
    backlog = [True]
    h.node.frames_waiting = lambda: backlog[0]
    beat(h, 0.1)
    assert emcy_codes(run_ticks(h, 0.1, 0.149)) == []
    assert emcy_codes(run_ticks(h, 0.150, 0.170)) == []            # overdue, but frames wait
    beat(h, 0.1705)                                                # ...and one was its heartbeat
    backlog[0] = False
    assert emcy_codes(run_ticks(h, 0.171, 0.2205 - 0.001)) == []
    assert h.node.heartbeat_consumer.events == []
    backlog[0] = True                                              # a flood that never ends
    assert emcy_codes(run_ticks(h, 0.2205, 0.2704)) == []
    assert emcy_codes(run_ticks(h, 0.2705, 0.2715)) == [EmcyCode.HEARTBEAT_ERROR]
    (event,) = h.node.heartbeat_consumer.events
    assert event.deferred and event.latency_s <= 2 * 0.050 + 0.001
    assert h.node.psm.state == PowerState.QUICK_STOP_ACTIVE
