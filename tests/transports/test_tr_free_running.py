"""Free-running clock: hand-sim paces its physics to wall time on its own thread, in its
own process; the host runs its own paced SYNC producer over udp_multicast. The drivers are
the same as in lock-step; only the clock differs."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from handbus.devices.rig import Rig
from handbus.protocol.cia402 import Mode, PowerState
from handbus.rig_file import load_rig
from rig_fixtures import REFERENCE_RIG, free_udp_port, start_hand_sim, stop_process


@contextlib.asynccontextmanager
async def free_running_rig(*, produces_sync: bool):
    port = free_udp_port()
    proc = start_hand_sim(REFERENCE_RIG, "--interface", "udp_multicast", "--port", str(port), "--clock", "free-running")
    spec = load_rig(REFERENCE_RIG).with_bus(interface="udp_multicast", options={"port": port}).with_clock("free-running")
    rig = await Rig.open(spec)
    rig.produces_sync = produces_sync
    try:
        await rig.bring_up(presence_timeout_s=10.0)
        rig.start_sync()
        yield rig
    finally:
        await rig.close()
        stop_process(proc)


@pytest.fixture
async def free_rig():
    # produces_sync left False (its default free-running): the F/T boards stream at rate_hz
    async with free_running_rig(produces_sync=False) as rig:
        yield rig


async def until(condition, limit_s: float = 10.0) -> None:
    """Wait for a state (the limit is only a safety net, not an assertion on speed)."""
    for _ in range(int(limit_s / 0.01)):
        if condition():
            return
        await asyncio.sleep(0.01)
    raise AssertionError("condition not reached")


async def test_free_running_streams_and_velocity_control(free_rig):
    rig = free_rig
    gripper, left = rig.servo(), rig.ft("ft_left")
    assert not left.latest_valid or not left.latest_valid.sync_mode
    await until(lambda: left.counters.samples > 200)       # streams on its own rate, no SYNC needed
    assert left.latest_valid is not None and not left.latest_valid.sync_mode
    await rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    assert gripper.power_state == PowerState.OPERATION_ENABLED
    start = gripper.position

    async def command():
        while True:
            gripper.command_velocity(4.0)
            await asyncio.sleep(0.002)

    task = asyncio.create_task(command())
    try:
        await until(lambda: gripper.position - start > 1.0)
        assert gripper.velocity == pytest.approx(4.0, rel=0.1)
    finally:
        task.cancel()
    assert rig.sync_stats.syncs > 0 and not gripper.faulted
    assert left.counters.torn_samples == 0
    tactile = rig.tactile("tactile_left")
    await until(lambda: tactile.counters.images >= 3)      # 38.8 Hz of simulated time


async def test_a_host_that_produces_sync_gets_one_f_t_sample_per_sync():
    # hand-daemon, handctl's direct rig and recording say so before bring_up: a board with
    # sync = true then samples on each SYNC, as the rig's bus budget counts it, instead of
    # streaming at its 1 kHz beside a 500 Hz loop
    async with free_running_rig(produces_sync=True) as rig:
        left = rig.ft("ft_left")
        await until(lambda: left.counters.samples > 100)
        assert left.latest_valid.sync_mode and rig.ft_samples_on_sync(rig.spec.node("ft_left"))
        samples, syncs = left.counters.samples, rig.sync_stats.syncs
        await asyncio.sleep(1.0)
        got, sent = left.counters.samples - samples, rig.sync_stats.syncs - syncs
        # one per SYNC (streaming at its 1 kHz beside the 500 Hz SYNC it would be ~2 per SYNC);
        # a loaded machine leaves the last few SYNCs' samples in flight
        assert abs(got - sent) <= 0.1 * sent + 3, (got, sent)
