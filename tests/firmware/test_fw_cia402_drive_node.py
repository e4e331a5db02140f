"""Cia402Node communication: NMT, heartbeat, PDOs on SYNC, RPDO errors, EMCY, watchdog, reset."""

from __future__ import annotations

import math

import pytest

from handbus.firmware_sim.cia402 import NumpyMotorPlant, ServoAmpFirmware
from handbus.firmware_sim.cia402.harness import DriveHarness
from handbus.firmware_sim.cia402.servo_amp import VELOCITY_WINDOW_RPM
from handbus.protocol.cia402 import PowerState, StatusBit, decode_state
from handbus.protocol.emcy import decode_emcy
from handbus.protocol.nmt import NmtCommand, NmtState, decode_heartbeat
from handbus.protocol.pdo import decode_tpdo1, decode_tpdo2, encode_rpdo1

NODE = 6
EMCY, TPDO1, TPDO2, RPDO1, RPDO2, HEARTBEAT = 0x80 + NODE, 0x180 + NODE, 0x280 + NODE, 0x200 + NODE, 0x300 + NODE, 0x700 + NODE


def servo(**kwargs) -> DriveHarness:
    motor = NumpyMotorPlant(2e-5, 119.2 * 2e-5)
    return DriveHarness(ServoAmpFirmware("amp", NODE, motor, **kwargs), motor)


def operational_enabled(mode: int = 9) -> DriveHarness:
    h = servo()
    h.nmt(NmtCommand.START)
    for word in (0x06, 0x07, 0x0F):
        h.rpdo1(word, mode, 0)
    assert h.node.psm.state == PowerState.OPERATION_ENABLED
    return h


def emcys(frames) -> list:
    return [decode_emcy(d) for i, d in frames if i == EMCY]


# ---- NMT and heartbeat -------------------------------------------------------------------

def test_boot_up_then_heartbeats_in_pre_operational():
    h = servo()
    assert h.boot_frames == [(HEARTBEAT, b"\x00")]
    assert h.tick(0.05) == []
    assert h.tick(0.1) == [(HEARTBEAT, bytes([NmtState.PRE_OPERATIONAL]))]
    h.nmt(NmtCommand.START)
    assert decode_heartbeat(h.tick(0.2)[0][1]) == NmtState.OPERATIONAL


def test_heartbeat_period_from_constructor_and_0x1017():
    h = servo(heartbeat_ms=20)
    assert h.read_value(0x1017) == 20
    assert len([f for t in range(1, 101) for f in h.tick(t * 1e-3)]) == 5   # 0.1 s / 20 ms
    h.write_ok(0x1017, 0, 50)
    assert len([f for t in range(101, 301) for f in h.tick(t * 1e-3)]) == 4


def test_nmt_addressed_to_another_node_is_ignored_broadcast_is_not():
    h = servo()
    h.nmt(NmtCommand.START, node_id=NODE + 1)
    assert h.node.nmt_state == NmtState.PRE_OPERATIONAL
    h.nmt(NmtCommand.START, node_id=0)
    assert h.node.nmt_state == NmtState.OPERATIONAL


def test_pdos_flow_only_in_operational():
    h = servo()
    assert h.sync(1) == []                       # pre-operational
    h.rpdo1(0x06, 9, 1000)                       # RPDOs ignored too
    assert h.read_value(0x60FF) == 0 and h.node.psm.state == PowerState.SWITCH_ON_DISABLED
    h.nmt(NmtCommand.START)
    assert [i for i, _ in h.sync(2)] == [TPDO1, TPDO2]
    h.nmt(NmtCommand.STOP)
    assert h.sync(3) == []
    assert decode_heartbeat(h.tick(0.1)[0][1]) == NmtState.STOPPED
    h.node.raise_fault(0x1000)
    assert h.take() == []                        # no EMCY while stopped


def test_tpdo_contents_follow_the_od():
    h = operational_enabled(mode=9)
    h.plant.external_torque = -0.010             # a load of 20 % of the 50 mN*m rated torque
    h.rpdo1(0x0F, 9, 16000)                      # 1 rev/s
    h.step(1e-4, 2000)
    t1, t2 = h.sync(1)
    tp1, tp2 = decode_tpdo1(t1[1]), decode_tpdo2(t2[1])
    assert tp1.statusword == h.read_value(0x6041)
    assert decode_state(tp1.statusword) == PowerState.OPERATION_ENABLED
    assert tp1.mode_display == 9
    assert tp1.velocity_actual == pytest.approx(16000, abs=2)
    assert tp2.position_actual == h.read_value(0x6064)
    assert (tp2.current_actual, tp2.torque_actual) == (h.read_value(0x6078), h.read_value(0x6077))
    # The loop holds the speed against the load; the back-EMF B*w costs no current.
    assert tp2.torque_actual == pytest.approx(200, abs=1)
    assert tp2.current_actual == pytest.approx(200, abs=1)   # kt = rated torque / rated current


def test_transmission_type_and_valid_bit():
    h = servo()
    h.write_ok(0x1800, 2, 2)                     # TPDO1 every 2nd SYNC
    h.write_ok(0x1801, 1, 0x80000000 | TPDO2)    # TPDO2 not valid
    h.nmt(NmtCommand.START)
    sent = [[i for i, _ in h.sync(n)] for n in range(1, 5)]
    assert sent == [[], [TPDO1], [], [TPDO1]]


def test_remapped_tpdo_in_pre_operational():
    h = servo()
    h.write_ok(0x1A00, 0, 0)
    h.write_ok(0x1A00, 1, 0x60640020)            # position actual only
    h.write_ok(0x1A00, 0, 1)
    h.nmt(NmtCommand.START)
    (tpdo1, _tpdo2) = h.sync()
    assert len(tpdo1[1]) == 4


def test_synchronous_rpdo_takes_effect_at_the_next_sync():
    h = servo()
    h.write_ok(0x1400, 2, 1)
    h.nmt(NmtCommand.START)
    h.rpdo1(0x06, 9, 500)
    assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED and h.read_value(0x60FF) == 0
    h.sync()
    assert h.node.psm.state == PowerState.READY_TO_SWITCH_ON and h.read_value(0x60FF) == 500


# ---- RPDO errors and EMCY ----------------------------------------------------------------

@pytest.mark.parametrize("dlc", [0, 3, 6, 8])
def test_rpdo1_with_wrong_dlc_sends_emcy_8210_and_is_ignored(dlc):
    h = operational_enabled()
    good = encode_rpdo1(0x0F, 9, 1234)
    bad = (good + b"\0")[:dlc]
    (emcy,) = emcys(h.send(RPDO1, bad))
    assert (emcy.code, emcy.error_register) == (0x8210, 0x11)   # generic + communication
    assert h.read_value(0x60FF) == 0
    assert h.node.rpdo_length_errors == 1
    assert h.statusword() >> StatusBit.WARNING & 1
    (reset,) = emcys(h.send(RPDO1, good))                       # the next good RPDO resets it
    assert (reset.code, reset.error_register) == (0, 0)
    assert h.read_value(0x60FF) == 1234
    assert not h.statusword() >> StatusBit.WARNING & 1


def test_rpdo2_with_wrong_dlc():
    h = operational_enabled()
    (emcy,) = emcys(h.send(RPDO2, b"\1\2\3\4\5\6\7"))
    assert emcy.code == 0x8210


def test_a_refused_rpdo_value_is_dropped_alone():
    h = operational_enabled()
    h.rpdo1(0x0F, 1, 777)                      # mode 1 not supported by the servo amp
    assert h.node.rejected_pdo_values == 1
    assert h.read_value(0x6061) == 9 and h.read_value(0x60FF) == 777


# ---- watchdog (wall time, passed explicitly) ----------------------------------------------

def run_comm(h: DriveHarness, start: float, stop: float, *, rpdo: bool, sync: bool) -> float:
    t = start
    while t < stop - 1e-9:
        h.tick(t)
        if rpdo:
            h.rpdo1(0x0F, 9, 0)
        if sync:
            h.sync()
        t = round(t + 0.001, 6)
    return t


def silent_ticks(h: DriveHarness, start: float, stop: float) -> list[tuple[float, list]]:
    out, t = [], start
    while t <= stop + 1e-9:
        out.append((t, h.tick(t)))
        t = round(t + 0.001, 6)
    return out


@pytest.mark.parametrize("rpdo, sync", [(True, True), (True, False), (False, True)])
def test_watchdog_trips_after_the_timeout_without_rpdo_and_sync(rpdo, sync):
    h = operational_enabled()
    h.write_ok(0x2000, 0, 50)
    last = run_comm(h, 1.0, 1.5, rpdo=rpdo, sync=sync) - 0.001   # communication until 1.499
    assert h.node.watchdog_trips == 0
    ticks = silent_ticks(h, last + 0.001, last + 0.060)
    tripped_at = [t for t, frames in ticks if any(e.code == 0x8250 for e in emcys(frames))]
    assert len(tripped_at) == 1
    assert 0.050 <= tripped_at[0] - last <= 0.052
    assert h.node.psm.state == PowerState.QUICK_STOP_ACTIVE
    assert h.read_value(0x603F) == 0x8250 and h.read_value(0x1001) == 0x11
    h.step(1e-4, 600)                                           # at rest: the 50 ms standstill
    assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED   # option 2: ramp, then disabled
    (reset,) = emcys(h.sync())                                  # communication is back
    assert reset.code == 0


def test_watchdog_counts_on_sync_hooks_without_frames():
    """Lock-step runners may call on_sync only: the next wall tick stamps it."""
    h = operational_enabled()
    h.write_ok(0x2000, 0, 20)
    for k in range(200):
        h.tick(1.0 + k * 0.001)
        h.node.on_sync(None, 0.0)
    assert h.node.watchdog_trips == 0


def test_watchdog_off_or_not_enabled_never_trips():
    h = operational_enabled()
    silent_ticks(h, 1.0, 3.0)                 # 0x2000 = 0: off
    assert h.node.watchdog_trips == 0
    h2 = servo()
    h2.write_ok(0x2000, 0, 10)
    h2.nmt(NmtCommand.START)
    silent_ticks(h2, 1.0, 1.5)                # disabled drive: nothing to stop
    assert h2.node.watchdog_trips == 0


def test_watchdog_counts_from_enabling():
    h = servo()
    h.write_ok(0x2000, 0, 30)
    h.nmt(NmtCommand.START)
    silent_ticks(h, 0.0, 5.0)                 # long silence before enabling
    h.enable(9)                               # over SDO
    ticks = silent_ticks(h, 5.001, 5.040)
    tripped = [t for t, frames in ticks if emcys(frames)]
    assert tripped and 5.030 <= tripped[0] <= 5.033


# ---- NMT state changes and reset ---------------------------------------------------------

@pytest.mark.parametrize("command", [NmtCommand.STOP, NmtCommand.ENTER_PRE_OPERATIONAL])
def test_leaving_operational_while_enabled_quick_stops(command):
    h = operational_enabled()
    h.rpdo1(0x0F, 9, 16000)
    h.step(1e-4, 500)
    h.nmt(command)
    assert h.node.psm.state == PowerState.QUICK_STOP_ACTIVE
    h.step(1e-4, 2000)
    assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED
    # Stopped to the standstill window, then power off: zero current, the motor is free.
    assert abs(h.plant.omega) <= VELOCITY_WINDOW_RPM * 2 * math.pi / 60
    assert h.node.current == 0.0                 # (stopped: no SDO to read 0x6078)


def test_a_quick_stop_leaves_a_free_motor_at_rest_not_coasting_at_the_window_speed():
    # The frictionless plant keeps whatever speed the power stage leaves it with: a stop
    # declared on the first sample inside the 10 rpm window left it turning at ~1 rad/s.
    h = operational_enabled()
    h.rpdo1(0x0F, 9, 16000)                      # 1 rev/s
    h.step(1e-4, 2000)
    assert h.plant.omega > 5.0
    h.controlword(0x02)                          # quick stop (option 2: ramp, then disabled)
    h.step(1e-4, 5000)
    assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED
    window = VELOCITY_WINDOW_RPM * 2 * math.pi / 60
    assert abs(h.plant.omega) < 0.05 * window
    start = h.plant.theta
    h.step(1e-4, 10000)                          # 1 s free
    assert abs(h.plant.theta - start) < 0.05


@pytest.mark.parametrize("command", [NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION])
def test_reset_restores_the_object_dictionary(command):
    h = operational_enabled()
    h.write_ok(0x2000, 0, 80)
    h.write_ok(0x605A, 0, 6)
    h.rpdo1(0x0F, 9, 3000)
    answers = h.nmt(command)
    assert answers == [(HEARTBEAT, b"\x00")]          # boot-up
    assert h.node.nmt_state == NmtState.PRE_OPERATIONAL
    assert h.node.psm.state == PowerState.SWITCH_ON_DISABLED
    for index, default in ((0x2000, 0), (0x605A, 2), (0x60FF, 0), (0x6060, 0), (0x6061, 0), (0x6040, 0)):
        assert h.read_value(index) == default
    assert h.node.torque == 0.0


def test_construction_overrides_survive_reset_and_bad_overrides_are_named():
    from handbus.errors import ConfigError

    h = servo(od_overrides={(0x608F, 1): 4096, (0x6075, 0): 1500})
    h.nmt(NmtCommand.RESET_NODE)
    assert h.read_value(0x608F, 1) == 4096 and h.read_value(0x6075) == 1500
    with pytest.raises(ConfigError, match="0x6092:1"):
        servo(od_overrides={(0x6092, 1): 5})            # a table object on the servo amp
    with pytest.raises(ConfigError, match="0x605A"):
        servo(od_overrides={(0x605A, 0): 42})           # outside the EDS limits
    with pytest.raises(ConfigError, match="0x6083"):
        servo(od_overrides={(0x6083, 0): 0})            # refused by the firmware


def test_powered_off_node_is_silent_and_reboots():
    h = servo()
    h.node.power(False)
    assert h.tick(1.0) == [] and h.sdo_request(b"\x40\x00\x10\x00\0\0\0\0") == []
    h.node.power(True)
    assert h.tick(1.1) == [(HEARTBEAT, b"\x00")]


def test_a_stream_of_bad_rpdos_sends_one_emcy_until_a_good_one():
    h = operational_enabled()
    frames = [f for _ in range(10) for f in h.send(RPDO1, b"\1\2")]
    assert [e.code for e in emcys(frames)] == [0x8210]
    assert h.node.rpdo_length_errors == 10
    assert [e.code for e in emcys(h.rpdo1(0x0F, 9, 0))] == [0]
    assert [e.code for e in emcys(h.send(RPDO1, b"\1\2"))] == [0x8210]
