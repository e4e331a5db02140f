"""ControlLoop: read-update-write-tick order, inputs, activation from the measured state,
overruns, stability refusal, bad wiring and bad parameters."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from handbus.controllers.runtime import (BusBudget, BusBudgetError, ControlLoop, ControlLoopError, Controller,
                                 DeclarationError, StabilityError, drive_traffic, ft_board_traffic,
                                 sync_traffic)
from handbus.devices.interfaces import ForceTorqueSensor, MotorAxis
from runtime_fakes import FakeAxis, FakeClock, FakeForceSensor, FakeTicker, Journal, PositionPI, Recorder

T = 0.002


def make_rig(journal=None):
    journal = journal if journal is not None else Journal()
    devices = {"gripper": FakeAxis("gripper", journal), "table": FakeAxis("table", journal),
               "ft_left": FakeForceSensor("ft_left", journal, fz=1.5)}
    return journal, devices


def test_fakes_implement_the_device_interfaces():
    _, devices = make_rig()
    assert isinstance(devices["gripper"], MotorAxis)
    assert isinstance(devices["ft_left"], ForceTorqueSensor)
    assert not isinstance(devices["ft_left"], MotorAxis)


async def test_each_period_reads_all_then_updates_all_then_writes_all_then_ticks():
    journal, devices = make_rig()
    loop = ControlLoop(devices, FakeTicker(T, journal=journal), T)
    loop.activate(Recorder("a", "gripper", reads={"gripper": "position", "ft_left": "wrench"}, journal=journal))
    loop.activate(Recorder("b", "table", reads={"table": "velocity", "gripper": "position"}, journal=journal))
    journal.clear()
    await loop.run(cycles=3)

    periods, current = [], []
    for entry in journal:
        current.append(entry)
        if entry[0] == "tick":
            periods.append(current)
            current = []
    assert len(periods) == 3 and not current
    for period in periods:
        kinds = [k for k, _ in period]
        # phases in order, none interleaved
        assert kinds == sorted(kinds, key=["read", "update", "write", "tick"].index), kinds
        reads = [w for k, w in period if k == "read"]
        # every declared signal once, gripper.position once although both controllers read it
        assert sorted(reads) == ["ft_left.wrench", "gripper.position", "table.velocity"]
        assert [w for k, w in period if k == "update"] == ["a", "b"]
        assert sorted(w for k, w in period if k == "write") == ["gripper.velocity", "table.velocity"]


async def test_inputs_hold_the_declared_signals_of_this_period_and_dt_is_the_period():
    _, devices = make_rig()
    ticker = FakeTicker(T)
    ticker.hooks.append(lambda k: devices["ft_left"].set_fz(10.0 + k))   # a new sample per SYNC
    seen_dt = []

    class Grasp(Controller):
        reads = {"ft_left": "wrench", "gripper": "position"}
        writes = {"gripper": "velocity"}

        def __init__(self):
            self.fz = []

        def update(self, inputs, dt):
            seen_dt.append(dt)
            assert set(inputs) == {"ft_left", "gripper"} and set(inputs["gripper"]) == {"position"}
            wrench = inputs["ft_left"]["wrench"]
            self.fz.append(wrench[2])
            wrench[:] = 99.0   # must not reach the driver or any other controller
            return {"gripper": -0.1 * wrench[2]}

    grasp = Grasp()
    loop = ControlLoop(devices, ticker, T)
    loop.activate(grasp)
    await loop.run(cycles=3)
    assert grasp.fz == [1.5, 11.0, 12.0]
    assert seen_dt == [T, T, T]
    assert devices["ft_left"].reading.wrench[2] == 13.0     # set by the 3rd tick, not 99
    assert [v for _, v in devices["gripper"].commands] == [-9.9, -9.9, -9.9]   # 99 after the write-back


async def test_dt_covers_the_periods_a_free_running_ticker_skipped():
    _, devices = make_rig()

    class SkippingTicker(FakeTicker):
        async def tick(self):
            await super().tick()
            return 3 if self.ticks == 2 else 1      # the 2nd tick came 2 slots late

    seen = []
    rec = Recorder("r")
    rec.update = lambda inputs, dt: seen.append(dt) or {"gripper": 0.0}
    loop = ControlLoop(devices, SkippingTicker(T), T)
    loop.activate(rec)
    await loop.run(cycles=4)
    assert seen == pytest.approx([T, T, 3 * T, T])


async def test_activation_starts_from_the_measured_state_not_a_stale_target():
    _, devices = make_rig()
    gripper = devices["gripper"]
    gripper.set_state(position=1.0)
    loop = ControlLoop(devices, FakeTicker(T), T)
    pi = PositionPI(kp=2.0, ki=5.0)
    loop.activate(pi)
    await loop.run(cycles=2)
    assert pi.target == 1.0 and gripper.commands[-1] == ("velocity", 0.0)
    loop.deactivate(pi)
    assert gripper.commands[-1] == ("velocity", 0.0)       # deactivation zeroes its axis

    gripper.set_state(position=2.0)   # moved by hand while nothing controlled it
    loop.activate(pi)
    await loop.run(cycles=1)
    assert pi.target == 2.0
    assert gripper.commands[-1] == ("velocity", 0.0)       # no jump back toward 1.0


async def test_on_activate_gets_fresh_reads_of_what_the_controller_declared():
    _, devices = make_rig()
    devices["gripper"].set_state(position=0.25, velocity=-3.0)
    loop = ControlLoop(devices, FakeTicker(T), T)
    rec = Recorder("r", reads={"gripper": ("position", "velocity"), "ft_left": "wrench"})
    loop.activate(rec)
    measured, handover = rec.activations[0]
    assert measured["gripper"] == {"position": 0.25, "velocity": -3.0}
    np.testing.assert_array_equal(measured["ft_left"]["wrench"], [0, 0, 1.5, 0, 0, 0])
    assert handover == {}


async def test_overruns_count_iterations_whose_work_exceeds_the_period():
    _, devices = make_rig()
    clock = FakeClock()
    slow_iterations = {2, 3, 7}

    class Slow(Recorder):
        def update(self, inputs, dt):
            if len(self.inputs) in slow_iterations:
                clock.advance(1.5 * T)      # this update alone takes 1.5 periods
            else:
                clock.advance(0.2 * T)
            return super().update(inputs, dt)

    # The tick itself takes 3 periods of (fake) wall time: lock-step waiting for the world
    # is not the loop's work and is not an overrun.
    loop = ControlLoop(devices, FakeTicker(T, clock=clock, extra_s=3 * T), T, clock=clock)
    loop.activate(Slow("slow"))
    await loop.run(cycles=10)
    stats = loop.stats
    assert stats.iterations == 10
    assert stats.overruns == len(slow_iterations)
    assert stats.as_dict()["work_max_us"] == pytest.approx(1.5 * T * 1e6)


async def test_a_controller_the_stability_check_rejects_is_refused_before_anything_moves():
    _, devices = make_rig()
    loop = ControlLoop(devices, FakeTicker(T), T)
    with pytest.raises(StabilityError) as err:
        loop.activate(PositionPI(kp=1500.0))
    assert "'pi'" in str(err.value) and "kp*T = 3 >= 2" in str(err.value) and "2 ms" in str(err.value)
    assert loop.active == () and devices["gripper"].commands == []
    assert loop.owner_of("gripper") is None

    class RaisesInstead(PositionPI):
        def check_stability(self, period_s):
            raise ValueError("largest pole |z| = 1.31 >= 0.98: lower kp")   # as the laws' checks do

    with pytest.raises(StabilityError, match=r"controller 'pi' refuses the loop period 2 ms: largest pole"):
        loop.activate(RaisesInstead())
    assert loop.active == ()

    stable = PositionPI(kp=500.0)
    loop.activate(stable)
    stable.kp = 1500.0          # retuned after activation: run() asks again before starting
    with pytest.raises(StabilityError):
        await loop.run(cycles=1)
    assert devices["gripper"].commands == []


async def test_update_errors_stop_only_that_controller():
    _, devices = make_rig()

    class Bad(Recorder):
        def __init__(self, name, axis, result):
            super().__init__(name, axis)
            self.result = result

        def update(self, inputs, dt):
            super().update(inputs, dt)
            if len(self.inputs) < 2:
                return {self.axis: 1.0}
            if isinstance(self.result, Exception):
                raise self.result
            return self.result

    for result, words in ((ZeroDivisionError("boom"), "update raised ZeroDivisionError: boom"),
                          ({"gripper": math.nan}, "not finite"),
                          ({}, "no command for gripper"),
                          ({"gripper": 1.0, "table": 2.0}, "undeclared table")):
        _, devices = make_rig()
        loop = ControlLoop(devices, FakeTicker(T), T)
        bad, good = Bad("bad", "gripper", result), Recorder("good", "table", command=0.5)
        loop.activate(bad)
        loop.activate(good)
        await loop.run(cycles=4)
        assert loop.active == ("good",)
        assert devices["gripper"].commands == [("velocity", 1.0)]   # never a NaN, nothing after
        assert devices["gripper"].quick_stops == 1
        assert devices["table"].commands == [("velocity", 0.5)] * 4
        event = loop.events[-1]
        assert (event.kind, event.controller) == ("controller_error", "bad") and words in event.detail
        assert loop.stats.controller_errors == 1 and bad.deactivated == 1


def test_wiring_errors_name_the_device_signal_or_channel():
    _, devices = make_rig()
    loop = ControlLoop(devices, FakeTicker(T), T)
    with pytest.raises(DeclarationError, match=r"'ft_middle'.*not among this loop's devices \(gripper, table, ft_left\)"):
        loop.activate(Recorder("r", reads={"ft_middle": "wrench"}))
    with pytest.raises(DeclarationError, match=r"reads 'ft_left.torque'.*offers: wrench, wrench_timestamp"):
        loop.activate(Recorder("r", reads={"ft_left": "torque"}))
    with pytest.raises(DeclarationError, match=r"writes 'ft_left.velocity'.*takes commands on: none"):
        loop.activate(Recorder("r", axis="ft_left", reads={}))
    with pytest.raises(DeclarationError, match=r"reads\['gripper'\] names no signal"):
        loop.activate(Recorder("r", reads={"gripper": ()}))
    assert loop.active == () and loop.owner_of("ft_left") is None

    class NotADevice:
        position = 0.0

    with pytest.raises(DeclarationError, match=r"device 'widget' \(NotADevice\) does not implement.*Faultable"):
        ControlLoop({"widget": NotADevice()}, FakeTicker(T), T)


@pytest.mark.parametrize("period", [0, -0.001, math.nan, math.inf, "fast", None, True])
def test_bad_period_is_a_value_error_naming_the_parameter(period):
    _, devices = make_rig()
    with pytest.raises(ValueError, match="period_s"):
        ControlLoop(devices, FakeTicker(T), period)


def test_ticker_must_tick_at_the_loop_period():
    _, devices = make_rig()
    with pytest.raises(ValueError, match=r"period_s 0.001 s differs from the ticker's period 0.002 s"):
        ControlLoop(devices, FakeTicker(0.002), 0.001)
    with pytest.raises(ValueError, match="ticker"):
        ControlLoop(devices, object(), T)


async def test_cycles_must_be_a_count():
    _, devices = make_rig()
    loop = ControlLoop(devices, FakeTicker(T), T)
    for cycles in (-1, 2.5, "10"):
        with pytest.raises(ValueError, match="cycles"):
            await loop.run(cycles=cycles)


def test_the_loop_refuses_a_rate_the_bus_cannot_carry():
    _, devices = make_rig()
    budget = BusBudget([sync_traffic(), drive_traffic("gripper"), drive_traffic("table"),
                        ft_board_traffic("ft_left")], bitrate=125_000)
    with pytest.raises(BusBudgetError, match="loop rate 500 Hz does not fit the bus"):
        ControlLoop(devices, FakeTicker(T), T, bus_budget=budget)
    loop = ControlLoop(devices, FakeTicker(0.02), 0.02, bus_budget=budget)
    assert loop.budget.fits


async def test_a_second_run_while_running_is_refused_and_stop_ends_run():
    _, devices = make_rig()
    loop = ControlLoop(devices, FakeTicker(T), T)
    loop.activate(Recorder("r"))
    task = asyncio.create_task(loop.run())
    for _ in range(5):
        await asyncio.sleep(0)
    with pytest.raises(ControlLoopError, match="already running"):
        await loop.run(cycles=1)
    loop.stop()
    await asyncio.wait_for(task, 5.0)
    assert loop.stats.iterations >= 1 and loop.active == ("r",)   # stop() keeps controllers
