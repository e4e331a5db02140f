"""BallScrewTable against a scripted profile-position / homing peer, in lock-step."""

from __future__ import annotations

import asyncio
import math

import pytest
from test_dev_cia402_peer import SYNC, LockStep, bus_with_peer, until

from handbus.devices.cia402 import BallScrewTable, TableLimits
from handbus.devices.network import DeviceFault, LimitError, NotReady
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Mode
from handbus.protocol.cob_id import Function

NODE = 9
EDS = "ball_screw_table.eds"
M_PER_INC = 0.010 / 4000          # 4000 inc/rev, 1:1, 10 mm feed per revolution
LIMITS = TableLimits(min_position=-0.12, max_position=0.005, max_velocity=0.5,
                     max_acceleration=10.0, max_current=3.0)


def make_table(pump, limits=LIMITS) -> BallScrewTable:
    return BallScrewTable(pump, NODE, name="table", limits=limits, heartbeat_timeout_s=1.5)


async def enabled_table(pump, mode=Mode.PROFILE_POSITION) -> tuple[BallScrewTable, LockStep]:
    """Configured, enabled, with the lock-step clock left running for the moves."""
    table = make_table(pump)
    await table.configure()
    pump.send(SYNC)
    await until(lambda: table.has_feedback)
    clock = LockStep(pump, table, max_cycles=2000)
    clock.start()
    await table.enable(mode)
    return table, clock


def words_after(peer, start: int) -> list[int]:
    return [r.controlword for r in peer.rpdo1s()[start:]]


async def test_configure_reads_software_limits_and_scales():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table = make_table(pump)
        await table.configure()
        lo, hi = table.drive_position_limits
        assert lo == pytest.approx(-0.15) and hi == pytest.approx(0.01)
        assert table.allowed_range() == (pytest.approx(-0.12), pytest.approx(0.005))
        assert peer.values[(odi.MAX_CURRENT, 0)] == 750            # 3 A of 4 A rated
        assert table.scaling.position.factor == pytest.approx(M_PER_INC)
        assert {Mode.PROFILE_POSITION, Mode.HOMING} <= table.supported_modes


async def test_move_to_profile_and_set_point_handshake():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump)
        n1, n2, nlog = len(peer.rpdo1s()), len(peer.frames(Function.RPDO2)), len(peer.log)
        await table.move_to(-0.05, velocity=0.02, acceleration=0.1, deceleration=0.2)
        assert peer.values[(odi.PROFILE_VELOCITY, 0)] == 8000
        assert peer.values[(odi.PROFILE_ACCELERATION, 0)] == 40000
        assert peer.values[(odi.PROFILE_DECELERATION, 0)] == 80000
        assert [r.target_position for r in peer.rpdo2s()[n2:]] == [-20000]
        assert words_after(peer, n1) == [0x1F, 0x0F]        # bit 4 up, then down
        # the target travelled before the edge that makes the drive take it
        rx = [m.arbitration_id for m in peer.rx]
        last_rpdo2 = len(rx) - 1 - rx[::-1].index(0x300 + NODE)
        first_edge = [i for i, m in enumerate(peer.rx) if m.arbitration_id == 0x200 + NODE][n1]
        assert last_rpdo2 < first_edge
        # bit 4 came down only after the drive acknowledged (statusword bit 12)
        log = peer.log[nlog:]
        up = log.index(("rpdo1", 0x1F))
        down = log.index(("rpdo1", 0x0F))
        assert any(kind == "tpdo1" and sw & 0x1000 for kind, sw in log[up:down])
        # and move_to returned on target reached
        assert peer.position == -20000
        assert table.position == pytest.approx(-0.05)
        assert table.statusword & 0x0400
        clock.stop()


async def test_move_without_wait_returns_after_the_handshake():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump)
        peer.pp_step = 10                  # 2000 cycles for the whole move
        await table.move_to(-0.05, velocity=0.02, acceleration=0.1, wait=False)
        assert peer.position != -20000
        assert peer._pp_target == -20000
        clock.stop()


@pytest.mark.parametrize("target, where", [
    (-0.13, "rig"),        # inside the drive's 0x607D, outside the rig's range
    (0.008, "rig"),
    (-0.2, "both"),
])
async def test_targets_outside_the_limits_raise_and_send_nothing(target, where):
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump)
        clock.stop()
        await asyncio.sleep(0.01)
        before = pump.counters.frames_out
        with pytest.raises(LimitError) as err:
            await table.move_to(target, velocity=0.02, acceleration=0.1)
        text = str(err.value)
        assert f"{target:.4f}" in text
        assert "rig limits [-0.1200, 0.0050]" in text and "0x607D [-0.1500, 0.0100]" in text
        assert pump.counters.frames_out == before


async def test_the_drive_limits_apply_when_tighter_than_the_rig():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        wide = TableLimits(min_position=-1.0, max_position=1.0, max_velocity=0.5,
                           max_acceleration=10.0, max_current=3.0)
        table = make_table(pump, wide)
        await table.configure()
        with pytest.raises(LimitError, match="allowed range .-0.1500, 0.0100."):
            await table.move_to(-0.16, velocity=0.02, acceleration=0.1)


@pytest.mark.parametrize("kwargs, match", [
    ({"velocity": 0.6, "acceleration": 1.0}, "velocity 0.6000 m/s exceeds"),
    ({"velocity": 0.1, "acceleration": 12.0}, "acceleration 12.0000"),
    ({"velocity": 0.1, "acceleration": 1.0, "deceleration": 11.0}, "deceleration 11.0000"),
])
async def test_profile_beyond_limits_raises_before_sending(kwargs, match):
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table = make_table(pump)
        await table.configure()
        before = pump.counters.frames_out
        with pytest.raises(LimitError, match=match):
            await table.move_to(-0.01, **kwargs)
        assert pump.counters.frames_out == before


async def test_move_needs_an_enabled_drive_and_finite_numbers():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table = make_table(pump)
        await table.configure()
        with pytest.raises(NotReady, match="enable"):
            await table.move_to(-0.01, velocity=0.1, acceleration=1.0)
        with pytest.raises(ValueError, match="finite"):
            await table.move_to(math.nan, velocity=0.1, acceleration=1.0)
        with pytest.raises(ValueError, match="positive"):
            await table.move_to(-0.01, velocity=0.0, acceleration=1.0)
        assert peer.frames(Function.RPDO1) == [] and peer.frames(Function.RPDO2) == []


async def test_move_down_accelerates_over_the_whole_distance():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump)
        await table.move_down(2.0, 0.05)
        a_raw = round(2.0 / M_PER_INC)                      # 800000 increments/s^2
        d_raw = round(0.05 / M_PER_INC)                     # 20000 increments
        assert peer.values[(odi.PROFILE_ACCELERATION, 0)] == a_raw
        assert peer.values[(odi.PROFILE_VELOCITY, 0)] == math.ceil(math.sqrt(2 * a_raw * d_raw))
        assert peer.values[(odi.PROFILE_DECELERATION, 0)] == round(10.0 / M_PER_INC)
        assert peer.position == -d_raw
        clock.stop()


async def test_move_down_too_fast_for_the_velocity_limit():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump)
        clock.stop()
        await asyncio.sleep(0.01)
        before = pump.counters.frames_out
        with pytest.raises(LimitError, match="velocity"):
            await table.move_down(5.0, 0.1)                # sqrt(2*5*0.1) = 1 m/s > 0.5
        with pytest.raises(LimitError, match="-0.1300"):
            await table.move_down(0.1, 0.13)               # below the rig's minimum
        assert pump.counters.frames_out == before


async def test_home_runs_the_method_and_releases_bit4():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        peer.position = 1234
        table, clock = await enabled_table(pump, Mode.HOMING)
        n1 = len(peer.rpdo1s())
        await table.home(35)
        assert peer.values[(odi.HOMING_METHOD, 0)] == 35
        await until(lambda: len(words_after(peer, n1)) >= 2)
        assert words_after(peer, n1) == [0x1F, 0x0F]
        assert table.statusword & 0x1400 == 0x1400
        await until(lambda: table.position_raw == 0)
        clock.stop()


async def test_home_switches_mode_when_enabled_in_profile_position():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump, Mode.PROFILE_POSITION)
        n1 = len(peer.rpdo1s())
        await table.home()
        sent = peer.rpdo1s()[n1:]
        assert sent[0].controlword == 0x0F and sent[0].mode == Mode.HOMING
        assert table.mode_display == Mode.HOMING
        clock.stop()


async def test_homing_error_raises():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        peer.homing_fails = True
        table, clock = await enabled_table(pump, Mode.HOMING)
        with pytest.raises(DeviceFault, match="homing error"):
            await table.home(35, timeout_s=5)
        await until(lambda: peer.rpdo1s()[-1].controlword == 0x0F)   # bit 4 released
        clock.stop()


async def test_fault_during_a_move_fails_it():
    async with bus_with_peer(NODE, EDS) as (pump, peer):
        table, clock = await enabled_table(pump)
        peer.pp_step = 5
        move = asyncio.create_task(table.move_to(-0.1, velocity=0.1, acceleration=1.0))
        await until(lambda: peer._pp_target is not None)
        peer.fault()
        with pytest.raises(DeviceFault, match="FAULT"):
            await move
        clock.stop()


def test_table_limits_are_validated():
    with pytest.raises(ConfigError, match="min_position"):
        TableLimits(min_position=0.1, max_position=0.0, max_velocity=1, max_acceleration=1,
                    max_current=1)
    with pytest.raises(ConfigError, match="max_acceleration"):
        TableLimits(min_position=-0.1, max_position=0.0, max_velocity=1, max_acceleration=0,
                    max_current=1)
