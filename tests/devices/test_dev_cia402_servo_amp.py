"""ServoAmp / Cia402Drive against a scripted CiA 402 peer on a virtual bus, in lock-step."""

from __future__ import annotations

import asyncio
import math

import pytest
from test_dev_cia402_peer import SYNC, LockStep, bus_with_peer, until

from handbus.devices.cia402 import DriveLimits, ServoAmp
from handbus.devices.network import DeviceFault, DeviceTimeout, NotReady, PdoMappingError
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Mode, PowerState
from handbus.protocol.cob_id import SYNC_ID, Function
from handbus.protocol.emcy import EmcyCode
from handbus.protocol.nmt import NmtState

NODE = 3
# 2 A rated current, 50 mN*m rated torque, 16000 increments/rev (servo_amp.eds)
LIMITS = DriveLimits(max_velocity=50.0, max_current=1.5, max_torque=0.04, torque_constant=0.02)
RAD_PER_INC = 2 * math.pi / 16000
V_LIMIT_RAW = math.floor(50.0 / RAD_PER_INC)     # 127323 increments/s
T_LIMIT_RAW = 600                                # min(0.04, 1.5 A * 0.02) = 0.03 N*m = 600 per mille


def make_amp(pump, **kwargs) -> ServoAmp:
    kwargs.setdefault("limits", LIMITS)
    # generous: a loaded CI machine must not lose heartbeats the tests did not mean to lose
    kwargs.setdefault("heartbeat_timeout_s", 1.5)
    return ServoAmp(pump, NODE, name="finger_motor", **kwargs)


async def first_feedback(pump, amp) -> None:
    pump.send(SYNC)
    await until(lambda: amp.has_feedback)


async def enabled_amp(pump, peer, mode=Mode.CYCLIC_SYNC_VELOCITY, *,
                      max_cycles: int = 100, **amp_kwargs) -> tuple[ServoAmp, LockStep]:
    amp = make_amp(pump, **amp_kwargs)
    await amp.configure()
    await first_feedback(pump, amp)
    clock = LockStep(pump, amp, max_cycles=max_cycles)
    task = asyncio.create_task(amp.enable(mode))
    await asyncio.sleep(0)       # enable sends its first word before the clock starts
    clock.start()
    await task
    clock.stop()
    return amp, clock


def controlwords(peer) -> list[int]:
    return [r.controlword for r in peer.rpdo1s()]


# -- bring-up ----------------------------------------------------------------------------

async def test_configure_reads_factors_and_writes_limits():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump, heartbeat_timeout_s=0.3, watchdog_s=0.05)
        await amp.configure()
        assert amp.identity.serial == peer.values[(odi.IDENTITY, 4)]
        assert amp.supported_modes == {Mode.PROFILE_VELOCITY, Mode.CYCLIC_SYNC_VELOCITY,
                                       Mode.CYCLIC_SYNC_TORQUE}
        assert amp.factors["encoder_increments"] == 16000
        assert amp.factors["rated_current_ma"] == 2000
        assert peer.values[(odi.PRODUCER_HEARTBEAT, 0)] == 100      # a third of 0.3 s
        assert peer.values[(odi.WATCHDOG_MS, 0)] == 50
        assert peer.values[(odi.MAX_CURRENT, 0)] == 750        # 1.5 A of 2 A rated
        assert peer.values[(odi.MAX_TORQUE, 0)] == T_LIMIT_RAW
        assert amp.configured


async def test_configure_rejects_a_changed_pdo_mapping():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.values[(0x1A01, 2)] = 0x60770010     # torque where current should be
        amp = make_amp(pump)
        with pytest.raises(PdoMappingError, match="TPDO2 mapping 0x1A01.*0x60780010"):
            await amp.configure()
        assert not amp.configured


async def test_configure_rejects_a_node_that_is_not_this_eds():
    async with bus_with_peer(NODE, eds="ball_screw_table.eds") as (pump, peer):
        peer.values[(odi.IDENTITY, 2)] = 0x403
        with pytest.raises(ConfigError, match="Product code 0x00000403.*servo_amp.eds"):
            await make_amp(pump).configure()


async def test_enable_before_configure_or_in_a_foreign_mode_is_refused():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        with pytest.raises(NotReady, match="configure"):
            await amp.enable(Mode.CYCLIC_SYNC_VELOCITY)
        await amp.configure()
        with pytest.raises(ValueError, match="PROFILE_POSITION"):
            await amp.enable(Mode.PROFILE_POSITION)
        peer.values[(odi.SUPPORTED_DRIVE_MODES, 0)] = 1 << 2     # pv only
        await amp.configure()
        with pytest.raises(ValueError, match="does not support mode CYCLIC_SYNC_TORQUE"):
            await amp.enable(Mode.CYCLIC_SYNC_TORQUE)
        assert peer.frames(Function.RPDO1) == []


# -- power state walk --------------------------------------------------------------------

async def test_enable_walks_one_transition_per_sync_from_switch_on_disabled():
    async with bus_with_peer(NODE) as (pump, peer):
        # three SYNC cycles are all the clock gives: enough for three transitions
        amp, clock = await enabled_amp(pump, peer, max_cycles=3)
        assert controlwords(peer) == [0x06, 0x07, 0x0F]
        assert {r.mode for r in peer.rpdo1s()} == {Mode.CYCLIC_SYNC_VELOCITY}
        assert clock.cycles == 3
        # on the wire every RPDO1 precedes the SYNC whose feedback it answers
        order = [("sync" if m.arbitration_id == SYNC_ID else "rpdo1") for m in peer.rx
                 if m.arbitration_id in (SYNC_ID, 0x200 + NODE)]
        assert order == ["sync", "rpdo1", "sync", "rpdo1", "sync", "rpdo1", "sync"]
        assert amp.power_state == PowerState.OPERATION_ENABLED and not amp.faulted
        assert peer.state == PowerState.OPERATION_ENABLED


async def test_enable_from_fault_uses_a_rising_edge_and_clears_the_fault():
    async with bus_with_peer(NODE, state=PowerState.FAULT) as (pump, peer):
        amp = make_amp(pump)
        faults = []
        amp.add_fault_listener(lambda drive, reason: faults.append(reason))
        await amp.configure()
        await first_feedback(pump, amp)
        pump.send(SYNC)
        await until(lambda: amp.tpdo1_received == 2)
        assert amp.faulted and len(faults) == 1 and "FAULT" in faults[0]
        clock = LockStep(pump, amp)
        task = asyncio.create_task(amp.enable(Mode.PROFILE_VELOCITY))
        await asyncio.sleep(0)
        clock.start()
        await task
        words = controlwords(peer)
        assert words == [0x00, 0x80, 0x06, 0x07, 0x0F]   # bit 7 low, then high: an edge
        assert not amp.faulted and amp.fault is None
        assert len(faults) == 1


async def test_enable_times_out_naming_the_stuck_state():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        await amp.configure()
        await first_feedback(pump, amp)
        peer.ignore_controlword = True
        clock = LockStep(pump, amp, max_cycles=20)
        clock.start()
        with pytest.raises(DeviceTimeout, match="stuck in SWITCH_ON_DISABLED.*statusword 0x0240"):
            await amp.enable(Mode.CYCLIC_SYNC_VELOCITY, timeout_s=0.3)


async def test_enable_without_feedback_says_no_tpdo():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        await amp.configure()
        with pytest.raises(DeviceTimeout, match="no TPDO1.*SYNC"):
            await amp.enable(Mode.CYCLIC_SYNC_VELOCITY, timeout_s=0.05)


async def test_enable_refuses_a_node_not_operational():
    async with bus_with_peer(NODE, operational=False) as (pump, peer):
        amp = make_amp(pump, heartbeat_timeout_s=5.0)
        await amp.configure()
        peer.heartbeat()
        await until(lambda: amp.heartbeat.state == NmtState.PRE_OPERATIONAL)
        with pytest.raises(NotReady, match="PRE_OPERATIONAL.*NMT start"):
            await amp.enable(Mode.CYCLIC_SYNC_VELOCITY)


async def test_disable_quick_stop_and_fault_reset():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, clock = await enabled_amp(pump, peer)
        clock.start()
        before = len(controlwords(peer))
        assert amp.quick_stop()
        await until(lambda: amp.power_state == PowerState.QUICK_STOP_ACTIVE)
        # the first word after the quick stop request is the quick stop (how many enable
        # words preceded it depends on how many SYNCs the peer's timer clock sent meanwhile)
        assert controlwords(peer)[before] == 0x02 and peer.rpdo1s()[before].target_velocity == 0
        await amp.disable()
        assert amp.power_state == PowerState.SWITCH_ON_DISABLED
        assert controlwords(peer)[-1] == 0x00
        peer.fault(EmcyCode.OVERCURRENT)
        # the EMCY latches the fault, the next TPDO1 shows FAULT: wait for both, or the reset
        # walk would start from the SWITCH_ON_DISABLED of before and have no edge to send
        await until(lambda: amp.faulted and amp.power_state == PowerState.FAULT)
        n = len(controlwords(peer))
        await amp.fault_reset()
        # the peer hears the RPDOs on its own bus thread: wait until the reset edge is in
        await until(lambda: len(controlwords(peer)) > n)
        words = controlwords(peer)
        assert words[n - 1] == 0x00 and words[n] == 0x80    # last word low, so one high = edge
        assert amp.power_state == PowerState.SWITCH_ON_DISABLED and not amp.faulted
        clock.stop()


# -- faults ------------------------------------------------------------------------------

async def test_heartbeat_timeout_faults_the_drive_and_calls_listeners():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, _ = await enabled_amp(pump, peer, heartbeat_timeout_s=0.3)
        lost = asyncio.Event()
        amp.add_fault_listener(lambda drive, reason: lost.set())
        peer.go_silent()
        async with asyncio.timeout(5):
            await lost.wait()
        assert amp.faulted and "heartbeat lost" in amp.fault
        with pytest.raises(NotReady, match="heartbeat lost"):
            amp.command_velocity(1.0)
        with pytest.raises(DeviceFault, match="heartbeat"):
            await amp.enable(Mode.CYCLIC_SYNC_VELOCITY)


async def test_emcy_faults_the_drive_but_error_reset_does_not():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, _ = await enabled_amp(pump, peer)
        reasons = []
        amp.add_fault_listener(lambda drive, reason: reasons.append(reason))
        peer.emcy(EmcyCode.NO_ERROR, 0)
        await until(lambda: amp.emcy.received == 1)
        assert not amp.faulted
        peer.emcy(EmcyCode.RPDO_TIMEOUT, 0x11)
        peer.emcy(EmcyCode.OVERCURRENT, 0x03)
        await until(lambda: amp.emcy.received == 3)
        assert reasons == ["EMCY 0x8250 RPDO_TIMEOUT, error register 0x11"]
        assert amp.fault == reasons[0]


async def test_fault_statusword_while_enabled_is_reported_once():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, clock = await enabled_amp(pump, peer)
        reasons = []
        amp.add_fault_listener(lambda drive, reason: reasons.append(reason))
        peer.fault()
        clock.max_cycles = clock.cycles + 5
        clock.start()
        await until(lambda: clock.cycles == clock.max_cycles and amp.tpdo2_received >= 9)
        assert len(reasons) == 1 and "statusword 0x0218" in reasons[0]


async def test_drive_leaving_operation_enabled_on_its_own_is_a_fault():
    """A drive-side stop whose EMCY never arrived (lost in a stall): the peer drops to
    SWITCH_ON_DISABLED by itself while the host still sends "enable operation"."""
    async with bus_with_peer(NODE) as (pump, peer):
        amp, clock = await enabled_amp(pump, peer)
        reasons = []
        amp.add_fault_listener(lambda drive, reason: reasons.append(reason))
        amp.command_velocity(1.0)
        peer.state = PowerState.SWITCH_ON_DISABLED      # no EMCY, no fault statusword
        clock.max_cycles = clock.cycles + 5
        clock.start()
        await until(lambda: amp.power_state == PowerState.SWITCH_ON_DISABLED and amp.faulted)
        assert len(reasons) == 1 and "left OPERATION_ENABLED on its own" in reasons[0]
        with pytest.raises(NotReady):
            amp.command_velocity(1.0)


async def test_host_disable_and_quick_stop_are_not_faults():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, clock = await enabled_amp(pump, peer)
        clock.start()
        amp.quick_stop()
        await until(lambda: amp.power_state == PowerState.QUICK_STOP_ACTIVE)
        await amp.disable()
        await amp.enable(Mode.CYCLIC_SYNC_VELOCITY)
        await amp.disable()
        clock.stop()
        assert not amp.faulted and amp.power_state == PowerState.SWITCH_ON_DISABLED


async def test_boot_up_after_configure_is_a_fault_needing_reconfiguration():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        await amp.configure()
        peer.reboot()
        await until(lambda: amp.faulted)
        assert "rebooted" in amp.fault and not amp.configured


# -- commands ----------------------------------------------------------------------------

async def test_velocity_commands_are_clamped_before_sending():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, _ = await enabled_amp(pump, peer)
        assert amp.command_velocity(10.0)
        amp.command_velocity(100.0)
        amp.command_velocity(-1e9)
        await until(lambda: len(peer.rpdo1s()) == 6)
        sent = peer.rpdo1s()[3:]
        assert [r.target_velocity for r in sent] == [round(10.0 / RAD_PER_INC), V_LIMIT_RAW,
                                                      -V_LIMIT_RAW]
        assert {r.controlword for r in sent} == {0x0F}
        assert {r.mode for r in sent} == {Mode.CYCLIC_SYNC_VELOCITY}
        assert amp.limited_commands == 2


async def test_torque_commands_are_clamped_to_the_tightest_limit():
    async with bus_with_peer(NODE) as (pump, peer):
        amp, _ = await enabled_amp(pump, peer, Mode.CYCLIC_SYNC_TORQUE)
        before = len(peer.rpdo2s())
        amp.command_torque(0.01)
        amp.command_torque(0.035)      # within max_torque, beyond max_current * kt
        amp.command_torque(-5.0)
        await until(lambda: len(peer.rpdo2s()) == before + 3)
        assert [r.target_torque for r in peer.rpdo2s()[before:]] == [200, T_LIMIT_RAW,
                                                                     -T_LIMIT_RAW]
        assert amp.limited_commands == 2
        with pytest.raises(NotReady, match="CYCLIC_SYNC_TORQUE.*needs PROFILE_VELOCITY"):
            amp.command_velocity(1.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
async def test_non_finite_commands_raise_and_send_nothing(bad):
    async with bus_with_peer(NODE) as (pump, peer):
        amp, _ = await enabled_amp(pump, peer)
        before = pump.counters.frames_out
        with pytest.raises(ValueError, match="finite"):
            amp.command_velocity(bad)
        with pytest.raises(ValueError, match="finite"):
            amp.command_torque(bad)
        assert pump.counters.frames_out == before
        assert amp.limited_commands == 0


async def test_commands_to_a_drive_not_enabled_raise_not_ready():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        await amp.configure()
        await first_feedback(pump, amp)
        before = pump.counters.frames_out
        with pytest.raises(NotReady, match="SWITCH_ON_DISABLED.*enable"):
            amp.command_velocity(1.0)
        with pytest.raises(NotReady):
            amp.command_torque(0.01)
        assert pump.counters.frames_out == before


async def test_feedback_in_si_on_the_motor_shaft():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        cycles = []
        amp.add_feedback_listener(lambda drive: cycles.append(drive.position))
        assert math.isnan(amp.position)
        await amp.configure()
        peer.position, peer.velocity, peer.current, peer.torque = 16000, -8000, 500, -200
        await first_feedback(pump, amp)
        assert amp.position == pytest.approx(2 * math.pi)
        assert amp.velocity == pytest.approx(-math.pi)
        assert amp.current == pytest.approx(1.0)
        assert amp.torque == pytest.approx(-0.01)
        assert cycles == [pytest.approx(2 * math.pi)]


async def test_malformed_tpdos_are_counted_and_ignored():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        await amp.configure()
        peer.send_raw(0x180 + NODE, b"\x40\x02\x00")            # TPDO1 with DLC 3
        peer.send_raw(0x280 + NODE, b"\x00" * 7)                # TPDO2 with DLC 7
        await first_feedback(pump, amp)
        assert amp.malformed_pdos == 2
        assert amp.tpdo1_received == 1 and amp.power_state == PowerState.SWITCH_ON_DISABLED
        assert pump.counters.callback_errors == 0


async def test_profile_acceleration_over_sdo():
    async with bus_with_peer(NODE) as (pump, peer):
        amp = make_amp(pump)
        with pytest.raises(NotReady):
            await amp.set_profile_acceleration(100.0)
        await amp.configure()
        await amp.set_profile_acceleration(2 * math.pi * 10)    # 10 rev/s^2
        assert peer.values[(odi.PROFILE_ACCELERATION, 0)] == 160000
        with pytest.raises(ValueError):
            await amp.set_profile_acceleration(math.nan)


def test_limits_are_validated():
    with pytest.raises(ConfigError, match="max_velocity"):
        DriveLimits(max_velocity=-1.0, max_current=1.0)
    with pytest.raises(ConfigError, match="max_current"):
        DriveLimits(max_velocity=1.0, max_current=math.nan)
