"""The same driver tests on every transport: virtual, udp_multicast (hand-sim in its own
process), slcan over a pty, and socketcan on vcan0 (inside the QEMU guest only)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handbus.devices.network.errors import SdoAbort
from handbus.devices.rig import Rig
from handbus.protocol.cia402 import Mode, PowerState
from handbus.protocol.sdo import AbortCode
from rig_fixtures import emulated_reference_rig

TRANSPORTS = ["virtual", "udp_multicast", "slcan", pytest.param("socketcan", marks=pytest.mark.socketcan)]


@pytest.fixture(params=TRANSPORTS)
async def rig(request):
    with emulated_reference_rig(request.param) as (spec, bus, _host):
        rig = await Rig.open(spec, bus=bus)
        try:
            # the QEMU guest (socketcan) runs under TCG emulation: generous safety limits there
            slow = request.param == "socketcan"
            await rig.bring_up(presence_timeout_s=30.0 if slow else 10.0, state_timeout_s=30.0 if slow else 2.0)
            yield rig
        finally:
            await rig.close()
            if bus is not None:
                bus.shutdown()


async def test_bring_up_reads_every_node(rig):
    assert rig.missing_nodes() == []
    assert rig.servo().identity is not None
    assert rig.servo().supported_modes >= {Mode.PROFILE_VELOCITY, Mode.CYCLIC_SYNC_VELOCITY, Mode.CYCLIC_SYNC_TORQUE}
    assert rig.ft("ft_left").serial == 10001 and rig.ft("ft_right").serial == 10002
    assert rig.ft("ft_left").calibration.serial == 10001


async def test_sdo_round_trip_and_abort(rig):
    gripper = rig.servo()
    assert await gripper.sdo.read(0x1000) == 0x00020192
    await gripper.sdo.write(0x6083, 0, 123456)
    assert await gripper.sdo.read(0x6083) == 123456
    with pytest.raises(SdoAbort) as info:
        await gripper.sdo.read(0x5FFF)
    assert info.value.code == AbortCode.NO_OBJECT


async def test_velocity_command_moves_the_motor(rig):
    gripper = rig.servo()
    await rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    assert gripper.power_state == PowerState.OPERATION_ENABLED
    start = gripper.position
    steps = round(0.3 / rig.period_s)
    for _ in range(steps):
        gripper.command_velocity(5.0)
        await rig.step()
    assert gripper.velocity == pytest.approx(5.0, rel=0.05)
    # 0.3 s at up to 5 rad/s after the eq. 7 transient (~30 ms)
    assert 1.2 < gripper.position - start < 1.5


async def test_sensors_stream_whole_samples_and_images(rig):
    left = rig.ft("ft_left")
    async with rig.ticking():
        await left.tare(50)
    await rig.run_for(0.2)
    sample = left.latest_valid
    assert sample is not None and sample.valid
    assert np.all(np.abs(sample.wrench[:3]) < 0.05)  # tared, fingers open: no load
    assert left.counters.torn_samples == 0 and left.counters.sequence_gaps == 0
    tactile = rig.tactile("tactile_left")
    # 38.8 Hz of simulated time: 0.2 s of lock-step SYNCs gives 7 or 8 images
    assert tactile.latest is not None and tactile.counters.torn_images == 0
    assert tactile.latest.total_force == pytest.approx(0.0, abs=1e-9)


async def test_table_homes_and_moves(rig):
    table = rig.table()
    async with rig.ticking():
        await table.enable(Mode.HOMING)
        await table.home(method=35, timeout_s=60.0)
        assert table.position == pytest.approx(0.0, abs=1e-5)
        await table.enable(Mode.PROFILE_POSITION)
        # wall-clock safety limit: generous, the QEMU guest runs lock-step far below real time
        await table.move_to(-0.01, velocity=0.1, acceleration=1.0, timeout_s=60.0)
    assert table.position == pytest.approx(-0.01, abs=1e-4)
    assert not math.isnan(table.velocity)
