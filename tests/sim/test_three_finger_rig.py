"""The three-finger rig file: the bus budget that sets its loop rate, and the rig brought up
through the drivers on the emulator (the same firmware as the reference rig), lock-step."""

from __future__ import annotations

import asyncio
from pathlib import Path

import can
import numpy as np
import pytest

from handbus.controllers.runtime import BusBudgetError
from handbus.firmware_sim.assembly import build_emulated_rig, build_world
from handbus.firmware_sim.world import HandWorld
from handbus.experiments.runner import open_rig
from handbus.rig_budget import rig_bus_budget
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Mode
from handbus.rig_file import load_rig

RIG = Path(__file__).resolve().parents[2] / "rigs" / "three_finger.toml"


def test_the_rig_file_has_the_papers_nodes_on_one_bus():
    spec = load_rig(RIG)
    assert [len(spec.nodes_of(k)) for k in ("servo_amp", "ft_board", "tactile_array")] == [12, 4, 3]
    assert not spec.nodes_of("ball_screw_table")
    assert spec.clock.period_s == 0.009
    assert spec.bus["bitrate"] == 1_000_000


def test_the_bus_budget_refuses_the_papers_quarter_millisecond_and_accepts_9_ms():
    budget = rig_bus_budget(load_rig(RIG), torque_commands=True)
    with pytest.raises(BusBudgetError) as refused:
        budget.check(0.25e-3)                                # the paper's 4 kHz on a direct bus
    message = str(refused.value)
    assert "5710.1 bits per 0.25 ms" in message and "250 bits per period" in message
    assert "113 Hz" in message                               # what would fit, said in the refusal
    ok = budget.check(0.009)
    assert ok.total_bits == pytest.approx(7988.7, abs=0.1) and ok.utilisation < 0.9
    # 9 ms is the shortest period on the 0.5 ms physics grid that fits: 8.5 and 8 ms do not
    for period in (0.008, 0.0085):
        with pytest.raises(BusBudgetError):
            budget.check(period)
    assert 1 / 0.009 < budget.max_rate_hz() < 1 / 0.0085


def test_the_emulated_drives_report_table_i_in_their_object_dictionaries():
    spec = load_rig(RIG)
    world = build_world(spec)
    assert isinstance(world, HandWorld) and world.physics_dt == spec.sim.physics_dt
    bus = can.Bus(interface="virtual", channel="test-three-finger-od")
    try:
        host = build_emulated_rig(spec, bus=bus, world=world)
        amps = {n.name: n for n in host.nodes if n.name.endswith(("_abd", "_flex1", "_flex2", "_flex3"))}
        assert len(amps) == 12
        flex1, flex3 = amps["thumb_flex1"], amps["thumb_flex3"]
        assert (flex1.od[odi.GEAR_RATIO, 1], flex1.od[odi.GEAR_RATIO, 2]) == (188, 1)
        assert (flex3.od[odi.GEAR_RATIO, 1], flex3.od[odi.GEAR_RATIO, 2]) == (94, 1)
        assert flex1.od[odi.ENCODER_RESOLUTION, 1] == 16000
        assert flex1.torque_limit() == pytest.approx(8.7e-3, rel=1e-3)    # the large motor's starting torque
        assert flex3.torque_limit() == pytest.approx(5.6e-3, rel=1e-3)
    finally:
        bus.shutdown()


@pytest.mark.timeout(120)
def test_the_rig_comes_up_and_a_torque_command_presses_the_thumb_on_the_wall():
    async def scenario():
        emu = await open_rig(rig_path=RIG, period_s=None, world_options={"object_shape": "cylinder"})
        try:
            assert emu.period_s == 0.009
            world = emu.world
            await emu.prepare(servo_modes={"thumb_flex2": Mode.CYCLIC_SYNC_TORQUE})
            world.place_object((0.12, 0.12, 0.05))
            origin, axes = world.pad_frame("thumb")
            world.place_wall(origin + (0.001 + world.wall_half_thickness()) * axes[:, 2], normal=-axes[:, 2])
            servo = emu.servo("thumb_flex2")
            for _ in range(60):
                servo.command_torque(0.1 / 100)                          # 0.1 N m at the joint
                await emu.step()
            reading = emu.ft("ft_thumb").latest_valid
            truth = world.contact_normal_force("thumb")
            assert truth > 0.3
            assert reading.wrench[2] == pytest.approx(truth, abs=0.03)   # through CAN, calibrated, tared
            # the encoder counts motor radians: joint angle x the gear ratio
            assert servo.position == pytest.approx(100 * world.joint_position("thumb_flex2"), abs=1e-3)
            image = emu.tactile("tactile_thumb").latest
            assert image is not None and image.total_force > 0.1
            # every other drive answered every SYNC without being commanded
            assert all(np.isfinite(emu.servo(n.name).position) for n in emu.spec.nodes_of("servo_amp"))
        finally:
            await emu.close()

    asyncio.run(scenario())
