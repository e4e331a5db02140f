"""Faults: a device a controller uses faults -> that controller stops and its axes are
quick-stopped; the other controllers carry on."""

from __future__ import annotations

import pytest

from handbus.controllers.runtime import ControlLoop, ControlLoopError
from runtime_fakes import FakeAxis, FakeForceSensor, FakeTicker, Journal, Recorder

T = 0.002


def make_rig(**gripper_options):
    journal = Journal()
    devices = {"gripper": FakeAxis("gripper", journal, **gripper_options),
               "table": FakeAxis("table", journal),
               "ft_left": FakeForceSensor("ft_left", journal, fz=2.0)}
    ticker = FakeTicker(T)
    return devices, ticker, ControlLoop(devices, ticker, T)


async def test_a_drive_fault_stops_its_controller_and_quick_stops_its_axes_only():
    devices, ticker, loop = make_rig()
    grasp = Recorder("grasp", "gripper", command=1.0, reads={"gripper": "position", "ft_left": "wrench"})
    lift = Recorder("lift", "table", command=-0.2, reads={"table": "position"})
    loop.activate(grasp)
    loop.activate(lift)
    # The drive latches an EMCY while the loop waits for the 3rd tick (as the frame pump
    # would call the listener, between periods).
    ticker.hooks.append(lambda k: devices["gripper"].trip("EMCY 0x2310 over current") if k == 3 else None)
    await loop.run(cycles=6)

    gripper, table = devices["gripper"], devices["table"]
    assert gripper.commands == [("velocity", 1.0)] * 3          # nothing after the fault
    assert gripper.quick_stops == 1
    assert table.commands == [("velocity", -0.2)] * 6 and table.quick_stops == 0
    assert loop.active == ("lift",) and loop.owner_of("gripper") is None
    assert grasp.deactivated == 1 and lift.deactivated == 0
    assert loop.stats.fault_stops == 1
    event = loop.events[-1]
    assert (event.kind, event.controller, event.iteration) == ("fault_stop", "grasp", 3)
    assert "gripper faulted: EMCY 0x2310 over current" in event.detail and "gripper quick stop" in event.detail


async def test_a_polled_sensor_fault_stops_the_controller_that_reads_it():
    devices, ticker, loop = make_rig()
    loop.activate(Recorder("grasp", "gripper", reads={"ft_left": "wrench"}))
    loop.activate(Recorder("lift", "table", command=-0.2, reads={"table": "position"}))

    def sensor_fault(k):
        if k == 2:
            devices["ft_left"].fault = "heartbeat lost: nothing from node 3 for 0.5 s"
    ticker.hooks.append(sensor_fault)
    await loop.run(cycles=4)
    assert len(devices["gripper"].commands) == 2 and devices["gripper"].quick_stops == 1
    assert len(devices["table"].commands) == 4
    assert "ft_left faulted: heartbeat lost" in loop.events[-1].detail


async def test_an_axis_without_quick_stop_is_commanded_zero():
    devices, ticker, loop = make_rig(listeners=False, quick_stop=False)
    loop.activate(Recorder("grasp", "gripper", command=1.0))
    ticker.hooks.append(lambda k: devices["gripper"].trip("fault reaction active") if k == 2 else None)
    await loop.run(cycles=4)
    # no fault listener: found by polling `faulted`; no quick_stop(): a zero command
    assert devices["gripper"].commands == [("velocity", 1.0), ("velocity", 1.0), ("velocity", 0.0)]
    assert loop.active == ()


def test_activation_on_a_faulted_device_is_refused():
    devices, _, loop = make_rig()
    devices["gripper"].trip("EMCY 0x8250 watchdog")
    with pytest.raises(ControlLoopError, match=r"faulted device\(s\) gripper \(EMCY 0x8250 watchdog\); reset them first"):
        loop.activate(Recorder("grasp"))
    assert loop.active == () and loop.owner_of("gripper") is None


async def test_a_fault_reported_before_activation_does_not_stop_the_new_controller():
    devices, _, loop = make_rig()
    loop.activate(Recorder("lift", "table", reads={"table": "position"}))
    loop.activate(Recorder("first", "gripper"))       # the loop now listens to the gripper
    loop.deactivate("first")
    devices["gripper"].trip("EMCY")                    # reported while nobody uses it
    devices["gripper"].fault = None                    # ...and reset (enable() again)
    loop.activate(Recorder("second", "gripper"))
    await loop.run(cycles=2)
    assert set(loop.active) == {"lift", "second"} and loop.stats.fault_stops == 0


async def test_a_loop_ended_by_an_error_quick_stops_every_axis():
    devices, ticker, loop = make_rig()
    loop.activate(Recorder("grasp", "gripper"))
    loop.activate(Recorder("lift", "table", reads={"table": "position"}))

    def world_gone(k):
        if k == 2:
            raise TimeoutError("no TPDO2 answer to SYNC within 1 s from gripper")
    ticker.hooks.append(world_gone)
    with pytest.raises(TimeoutError):
        await loop.run(cycles=5)
    assert loop.active == ()
    assert devices["gripper"].quick_stops == 1 and devices["table"].quick_stops == 1


def test_close_drops_the_fault_listeners():
    devices, _, loop = make_rig()
    loop.activate(Recorder("grasp", "gripper"))
    assert len(devices["gripper"].fault_listeners) == 1
    loop.close()
    assert devices["gripper"].fault_listeners == [] and loop.active == ()
    assert devices["gripper"].commands[-1] == ("velocity", 0.0)
