"""Command ownership: one owner per device channel; hand-over only by a bumpless switch."""

from __future__ import annotations

import pytest

from handbus.controllers.runtime import CommandOwnership, ControlLoop, OwnershipError
from runtime_fakes import FakeAxis, FakeTicker, Journal, PositionPI, Recorder

T = 0.002


def make_loop():
    journal = Journal()
    devices = {"gripper": FakeAxis("gripper", journal), "table": FakeAxis("table", journal)}
    ticker = FakeTicker(T)
    return devices, ticker, ControlLoop(devices, ticker, T)


def integrate_velocity(axis: FakeAxis):
    """The plant: the axis moves at the last commanded velocity for one period per tick."""
    def hook(_k):
        if axis.commands:
            axis.set_state(position=axis._position + axis.commands[-1][1] * T)
    return hook


async def test_a_second_controller_on_an_owned_channel_is_refused_naming_the_owner():
    devices, _, loop = make_loop()
    loop.activate(Recorder("grasp", command=1.0))
    with pytest.raises(OwnershipError) as err:
        loop.activate(Recorder("handover", command=-1.0))
    message = str(err.value)
    assert "controller 'handover' cannot command gripper.velocity" in message
    assert "gripper.velocity is owned by controller 'grasp'" in message
    assert "switch('grasp'" in message
    await loop.run(cycles=2)
    assert loop.active == ("grasp",) and loop.owner_of("gripper") == "grasp"
    assert devices["gripper"].commands == [("velocity", 1.0)] * 2


def test_another_channel_of_an_owned_device_is_refused_too():
    _, _, loop = make_loop()
    loop.activate(Recorder("velocity_law"))
    torque_law = Recorder("torque_law")
    torque_law.writes = {"gripper": "torque"}
    with pytest.raises(OwnershipError, match=r"gripper is commanded \(velocity\) by controller 'velocity_law'"):
        loop.activate(torque_law)


async def test_after_deactivation_the_channel_is_free():
    devices, _, loop = make_loop()
    first = Recorder("first", command=1.0)
    loop.activate(first)
    loop.deactivate("first")
    loop.activate(Recorder("second", command=2.0))
    await loop.run(cycles=1)
    assert loop.owner_of("gripper") == "second"
    assert devices["gripper"].commands == [("velocity", 0.0), ("velocity", 2.0)]
    assert first.deactivated == 1


async def test_switch_is_bumpless_the_command_is_continuous():
    devices, ticker, loop = make_loop()
    gripper = devices["gripper"]
    ticker.hooks.append(integrate_velocity(gripper))
    soft = PositionPI("soft", kp=2.0, ki=5.0)
    loop.activate(soft)
    soft.move_target(0.5)                     # a step: the integrator winds up
    await loop.run(cycles=200)
    before = [v for _, v in gripper.commands]
    u_last = before[-1]
    assert abs(u_last) > 0.1                 # a command well away from zero is handed over

    stiff = PositionPI("stiff", kp=20.0, ki=50.0)
    loop.switch(soft, stiff)
    assert loop.active == ("stiff",) and loop.owner_of("gripper") == "stiff"
    await loop.run(cycles=5)
    after = [v for _, v in gripper.commands[len(before):]]
    # the first command of the new law continues the old one: the step between them is no
    # bigger than the old law's own steps just before the switch
    typical_step = max(abs(a - b) for a, b in zip(before[-5:], before[-6:-1]))
    assert abs(after[0] - u_last) <= 2 * typical_step + 1e-12
    assert loop.events[-1].kind == "switched" and f"gripper={u_last:g}" in loop.events[-1].detail

    # Control: the same law started fresh (no hand-over) jumps to zero.
    devices2, ticker2, loop2 = make_loop()
    devices2["gripper"].set_state(position=gripper._position)
    fresh = PositionPI("fresh", kp=20.0, ki=50.0)
    loop2.activate(fresh)
    await loop2.run(cycles=1)
    assert abs(devices2["gripper"].commands[0][1] - u_last) > 10 * typical_step


async def test_switch_hands_over_the_last_command_and_frees_what_the_new_one_does_not_take():
    devices, _, loop = make_loop()
    both = Recorder("both", command=0.7)
    both.writes = {"gripper": "velocity", "table": "velocity"}
    both.update = lambda inputs, dt: {"gripper": 0.7, "table": -0.3}
    loop.activate(both)
    await loop.run(cycles=1)
    new = Recorder("gripper_only", command=0.7)
    loop.switch("both", new)
    assert new.activations[0][1] == {"gripper": 0.7}
    assert loop.owner_of("table") is None and loop.owner_of("gripper") == "gripper_only"
    assert devices["table"].commands[-1] == ("velocity", 0.0)
    assert both.deactivated == 1


async def test_a_refused_switch_changes_nothing():
    devices, _, loop = make_loop()
    old = Recorder("old", command=1.0)
    loop.activate(old)
    loop.activate(Recorder("table_law", axis="table", reads={"table": "position"}))

    greedy = Recorder("greedy")
    greedy.writes = {"gripper": "velocity", "table": "velocity"}
    with pytest.raises(OwnershipError, match=r"cannot take over from 'old': table.velocity is owned by controller 'table_law'"):
        loop.switch(old, greedy)

    class Failing(Recorder):
        def on_activate(self, measured, handover):
            raise RuntimeError("cannot start")

    with pytest.raises(RuntimeError, match="cannot start"):
        loop.switch(old, Failing("failing"))
    assert set(loop.active) == {"old", "table_law"} and loop.owner_of("gripper") == "old"
    assert old.deactivated == 0
    await loop.run(cycles=1)
    assert devices["gripper"].commands == [("velocity", 1.0)]


def test_command_ownership_transfer_and_release():
    own = CommandOwnership()
    own.claim("a", {"gripper": "velocity", "table": "velocity"})
    with pytest.raises(OwnershipError, match="owned by controller 'a'"):
        own.claim("b", {"table": "velocity"})
    dropped = own.transfer("a", "b", {"gripper": "velocity"})
    assert [(c.device, c.owner) for c in dropped] == [("table", "a")]
    assert own.owner_of("gripper").owner == "b" and own.owner_of("table") is None
    assert [c.device for c in own.release("b")] == ["gripper"] and own.owner_of("gripper") is None
