"""Faults injected in the emulator (frames: ``host.faults``; nodes: reboot, power, stick,
saturate) and what the host stack makes of them, end to end through the drivers and the Rig.
Lock-step throughout; wall-time waits only where the fault itself lives on wall time
(SDO/heartbeat/watchdog timers), always as polled conditions with a safety limit."""

from __future__ import annotations

import pytest

from handbus.devices.network.errors import DeviceTimeout, NotReady, SdoTimeout
from handbus.protocol.cia402 import Mode, PowerState
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.emcy import EmcyCode
from handbus.protocol.ft_board import ADC_MAX
from handbus.protocol.nmt import NmtState
from int_fixtures import running_rig, wait_until


@pytest.fixture
async def r():
    async with running_rig() as running:
        yield running


async def enabled_gripper(r, velocity: float = 5.0, steps: int = 20):
    gripper = r.rig.servo()
    await r.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    for _ in range(steps):
        gripper.command_velocity(velocity)
        await r.rig.step()
    return gripper


async def assert_moves(r, gripper, velocity: float = 5.0, steps: int = 60) -> None:
    start = gripper.position
    for _ in range(steps):
        gripper.command_velocity(velocity)
        await r.rig.step()
    assert gripper.velocity == pytest.approx(velocity, rel=0.05)
    assert gripper.position - start > 0.5 * velocity * steps * r.rig.period_s


# -- SDO and PDO frames lost ---------------------------------------------------------------
async def test_lost_sdo_responses_time_out_and_the_client_aborts(r):
    gripper, node = r.rig.servo(), r.node("gripper")
    rule = r.host.faults.drop((Function.SDO_RESPONSE, gripper.node_id))
    aborts = node.sdo.client_aborts
    with pytest.raises(SdoTimeout) as info:
        await gripper.sdo.read(0x1000)
    message = str(info.value)
    assert "gripper" in message and "node 1" in message and "0x1000:00" in message
    assert info.value.index == 0x1000 and gripper.sdo.timeouts == 1
    assert rule.fired == 1  # the node did answer; the bus lost it
    # the client told the server to drop the transfer (abort 0x05040000), and it arrived
    await wait_until(lambda: node.sdo.client_aborts == aborts + 1, "the client's SDO abort at the node")
    r.host.faults.remove(rule)
    assert await gripper.sdo.read(0x1000) == 0x00020192
    assert gripper.sdo.unexpected_responses == 0


async def test_lost_tpdos_make_the_step_time_out_naming_the_drive(r):
    gripper = r.rig.servo()
    rule = r.host.faults.drop({cob_id(Function.TPDO1, gripper.node_id), cob_id(Function.TPDO2, gripper.node_id)})
    with pytest.raises(DeviceTimeout) as info:
        await r.rig.step(timeout_s=0.5)
    message = str(info.value)
    assert "gripper" in message and "table" not in message and "TPDO2" in message
    assert r.rig.sync_stats.step_timeouts == 1 and rule.fired == 2
    r.host.faults.remove(rule)
    received = gripper.tpdo2_received
    await r.steps(5)
    assert gripper.tpdo2_received == received + 5


# -- nodes gone or rebooted ----------------------------------------------------------------
async def test_powered_off_ft_board_times_out_and_comes_back(r):
    rig, board = r.rig, r.rig.ft("ft_right")
    presence = rig.presence["ft_right"]
    r.node("ft_right").power(False)
    await wait_until(lambda: not presence.alive, "ft_right heartbeat timeout")
    assert presence.timeouts == 1
    assert rig.missing_nodes() == ["ft_right"]
    left, right = rig.ft("ft_left").counters.samples, board.counters.samples
    await r.steps(5)
    assert board.counters.samples == right and rig.ft("ft_left").counters.samples == left + 5

    # Power back: the board boots (boot-up heartbeat, pre-operational, stream off) and has
    # to be brought up again; the rig sees it present at once.
    boot_ups = presence.boot_ups
    r.node("ft_right").power(True)
    await wait_until(lambda: presence.alive and presence.boot_ups == boot_ups + 1, "ft_right boot-up")
    assert rig.missing_nodes() == []
    assert (await board.read_status()).streaming is False
    await board.configure()
    rig.nmt.start(board.node_id)
    await presence.wait_for_state(NmtState.OPERATIONAL, 2.0)
    await board.start(sync=True)
    await r.steps(5)
    assert board.counters.samples == right + 5 and board.latest_valid is not None


async def test_servo_amp_rebooted_while_enabled(r):
    gripper = await enabled_gripper(r)
    node, hb = r.node("gripper"), r.rig.servo().heartbeat
    boot_ups = hb.boot_ups
    node.reboot()
    await wait_until(lambda: hb.boot_ups == boot_ups + 1, "gripper boot-up heartbeat")
    # handbus/devices/cia402/drive.py: a boot-up of a configured drive unconfigures it and latches a fault
    assert not gripper.configured
    assert gripper.faulted and "rebooted" in gripper.fault and "configure() it again" in gripper.fault
    assert node.nmt_state == NmtState.PRE_OPERATIONAL and node.psm.state == PowerState.SWITCH_ON_DISABLED
    with pytest.raises(NotReady) as info:
        gripper.command_velocity(5.0)
    assert "faulted" in str(info.value)
    with pytest.raises(NotReady) as info:
        await r.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    assert "configure()" in str(info.value)
    await r.steps(3)  # the rig keeps cycling with the faulted drive left out

    await gripper.configure()
    r.rig.nmt.start(gripper.node_id)
    await hb.wait_for_state(NmtState.OPERATIONAL, 2.0)
    await r.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    assert gripper.fault is None and gripper.power_state == PowerState.OPERATION_ENABLED
    await assert_moves(r, gripper)
    assert r.host.node_errors == 0


async def test_watchdog_quick_stops_the_gripper_when_the_host_goes_quiet(r):
    gripper = await enabled_gripper(r)
    node = r.node("gripper")
    assert node.od[0x2000, 0] == r.rig.spec.node("gripper").watchdog_ms  # written at configure
    assert node.watchdog_trips == 0
    # No SYNC and no RPDO from now on: the firmware watchdog (wall time) runs out.
    await wait_until(lambda: gripper.faulted, "EMCY from the watchdog")
    assert node.watchdog_trips == 1
    assert "EMCY 0x8250" in gripper.fault
    assert EmcyCode.RPDO_TIMEOUT in [e.code for _, e in gripper.emcy.history]
    assert node.psm.state != PowerState.OPERATION_ENABLED
    with pytest.raises(NotReady):
        gripper.command_velocity(5.0)
    await r.steps(1)  # SYNCs again: the drive reports where the quick stop left it
    assert gripper.power_state in (PowerState.QUICK_STOP_ACTIVE, PowerState.SWITCH_ON_DISABLED)

    async with r.rig.ticking():
        await gripper.fault_reset()
    assert gripper.fault is None and gripper.power_state == PowerState.SWITCH_ON_DISABLED
    await r.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    await assert_moves(r, gripper)
    assert node.watchdog_trips == 1


# -- F/T sensor faults ---------------------------------------------------------------------
def collect(board, *, valid_only: bool) -> list:
    samples: list = []
    board.add_listener(samples.append, valid_only=valid_only)
    return samples


async def test_saturated_channel_is_flagged_and_kept_from_valid_listeners(r):
    board, node = r.rig.ft("ft_left"), r.node("ft_left")
    valid, every = collect(board, valid_only=True), collect(board, valid_only=False)
    await r.steps(10)
    assert len(valid) == len(every) == 10 and all(s.valid for s in every)
    saturated = board.counters.saturated_samples
    last_valid = board.latest_valid

    node.saturate(2)
    await r.steps(20)
    assert len(every) == 30 and len(valid) == 10          # none of the 20 reached valid-only
    assert board.counters.saturated_samples == saturated + 20
    assert all(not s.valid and s.saturated[2] and s.counts[2] == ADC_MAX for s in every[10:])
    assert all(not any(s.saturated[:2] + s.saturated[3:]) for s in every[10:])
    assert board.latest_valid is last_valid and not board.latest.valid

    node.clear_faults()
    await r.steps(5)
    assert len(valid) == 15 and board.latest.valid


async def test_stuck_sensor_repeats_its_counts(r):
    """What the host can see of a stuck sensor: samples keep coming, valid, with fresh
    sequence numbers, and the very same counts every time (a live gauge with 0.3 counts of
    noise never repeats all six counts for long). The driver does not flag it itself."""
    board, node = r.rig.ft("ft_left"), r.node("ft_left")
    every = collect(board, valid_only=False)
    await r.steps(20)
    assert len({s.counts for s in every}) > 1             # alive: noise moves the counts
    node.stick()
    await r.steps(20)
    stuck = every[20:]
    assert len(stuck) == 20 and len({s.counts for s in stuck}) == 1
    assert stuck[0].counts == every[19].counts            # frozen at the last live reading
    assert all(s.valid for s in stuck)
    sequences = [s.sequence for s in every]
    assert all((b - a) & 0xFF == 1 for a, b in zip(sequences, sequences[1:]))
    assert board.counters.sequence_gaps == 0 and board.counters.torn_samples == 0


async def test_truncated_sample_frames_are_counted_and_valid_samples_keep_flowing(r):
    board = r.rig.ft("ft_left")
    await r.steps(5)
    before = board.counters.samples
    rule = r.host.faults.corrupt((Function.FT_SAMPLE_A, board.node_id), count=5, mode="truncate")
    valid = collect(board, valid_only=True)
    await r.steps(15)
    assert rule.fired == 5
    c = board.counters
    assert c.malformed_frames == 5       # the cut A frames
    assert c.torn_samples == 5           # their B frames, alone
    assert c.sequence_gaps == 0 and c.duplicate_frames == 0
    assert c.samples == before + 10 and len(valid) == 10
    assert r.rig.pump.counters.callback_errors == 0


# -- frames late ---------------------------------------------------------------------------
async def test_delayed_frames_are_still_processed(r):
    gripper, board = r.rig.servo(), r.rig.ft("ft_left")
    faults = r.host.faults
    # an SDO answer 50 ms late is still the answer (client timeout 0.5 s)
    sdo = faults.delay((Function.SDO_RESPONSE, gripper.node_id), 0.05, count=1)
    assert await gripper.sdo.read(0x1000) == 0x00020192
    assert sdo.fired == 1
    # a late TPDO2 only makes its step wait for it
    tpdo2 = faults.delay((Function.TPDO2, gripper.node_id), 0.02, count=3)
    received = gripper.tpdo2_received
    await r.steps(3)
    assert tpdo2.fired == 3 and gripper.tpdo2_received == received + 3
    # a whole F/T sample late (A and B alike) arrives whole after the step
    ft = faults.delay({cob_id(Function.FT_SAMPLE_A, board.node_id), cob_id(Function.FT_SAMPLE_B, board.node_id)},
                      0.02, count=2)
    samples = board.counters.samples
    await r.steps(1)
    await wait_until(lambda: board.counters.samples == samples + 1, "the delayed F/T sample")
    assert ft.fired == 2 and faults.held == 0
    assert board.counters.torn_samples == 0 and board.counters.malformed_frames == 0
    assert faults.counters.delayed == 6
