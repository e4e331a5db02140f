"""Test doubles for the control-loop runtime: devices that implement the handbus.devices.interfaces
Protocols and log every read and command into a shared journal, a fake clock and a ticker
that advances it, and small example controllers."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np

from handbus.controllers.runtime import Controller


class Journal(list):
    """Ordered log of ("read"|"write"|"update"|"tick"|..., what) entries."""

    def kinds(self) -> list[str]:
        return [entry[0] for entry in self]


class FakeClock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class FakeTicker:
    """A lock-step tick: advances the fake clock by one period (and logs it)."""

    def __init__(self, period_s: float, clock: FakeClock | None = None, journal: Journal | None = None,
                 extra_s: float = 0.0):
        self.period_s = period_s
        self.clock = clock
        self.journal = journal
        self.extra_s = extra_s
        self.ticks = 0
        self.hooks: list = []       # called at each tick: what "the world" does meanwhile

    async def tick(self) -> None:
        await asyncio.sleep(0)     # a real tick yields to the event loop
        self.ticks += 1
        if self.journal is not None:
            self.journal.append(("tick", self.ticks))
        if self.clock is not None:
            self.clock.advance(self.extra_s)
        for hook in self.hooks:
            hook(self.ticks)


class _Faults:
    def __init__(self, name: str, journal: Journal | None):
        self._name = name
        self.journal = journal if journal is not None else Journal()
        self.fault: str | None = None

    @property
    def name(self) -> str:
        return self._name

    @property
    def faulted(self) -> bool:
        return self.fault is not None

    def _log(self, kind: str, what: str) -> None:
        self.journal.append((kind, f"{self._name}.{what}"))


class FakeAxis(_Faults):
    """A MotorAxis. ``listeners=True``: reports faults like a Cia402Drive
    (add_fault_listener); ``quick_stop=False``: has no quick_stop()."""

    def __init__(self, name: str, journal: Journal | None = None, *, listeners: bool = True,
                 quick_stop: bool = True, position: float = 0.0, velocity: float = 0.0):
        super().__init__(name, journal)
        self._position, self._velocity, self._current, self._torque = position, velocity, 0.0, 0.0
        self.commands: list[tuple[str, float]] = []
        self.quick_stops = 0
        self.fault_listeners: list = []
        if not listeners:
            self.add_fault_listener = None        # not callable: the loop must poll
        if not quick_stop:
            self.quick_stop = None

    def set_state(self, position: float | None = None, velocity: float | None = None) -> None:
        if position is not None:
            self._position = position
        if velocity is not None:
            self._velocity = velocity

    @property
    def position(self) -> float:
        self._log("read", "position")
        return self._position

    @property
    def velocity(self) -> float:
        self._log("read", "velocity")
        return self._velocity

    @property
    def current(self) -> float:
        return self._current

    @property
    def torque(self) -> float:
        return self._torque

    def command_velocity(self, rad_s: float) -> None:
        self._log("write", "velocity")
        self.commands.append(("velocity", rad_s))

    def command_torque(self, n_m: float) -> None:
        self._log("write", "torque")
        self.commands.append(("torque", n_m))

    def quick_stop(self) -> bool:
        self._log("write", "quick_stop")
        self.quick_stops += 1
        return True

    def add_fault_listener(self, callback) -> None:
        self.fault_listeners.append(callback)

    def remove_fault_listener(self, callback) -> None:
        self.fault_listeners.remove(callback)

    def trip(self, reason: str) -> None:
        """Latch a fault the way a drive does: once, and tell the listeners."""
        if self.fault is None:
            self.fault = reason
            if callable(self.add_fault_listener):
                for callback in list(self.fault_listeners):
                    callback(self, reason)


@dataclass
class FakeReading:
    wrench: np.ndarray
    valid: bool = True
    timestamp: float = 0.0


class FakeForceSensor(_Faults):
    """A ForceTorqueSensor (no fault listener: polled, like FtBoard)."""

    def __init__(self, name: str, journal: Journal | None = None, fz: float = 0.0):
        super().__init__(name, journal)
        self.reading: FakeReading | None = FakeReading(np.array([0, 0, fz, 0, 0, 0], dtype=float))

    @property
    def latest_valid(self) -> FakeReading | None:
        self._log("read", "wrench")
        return self.reading

    def set_fz(self, fz: float) -> None:
        self.reading = FakeReading(np.array([0, 0, fz, 0, 0, 0], dtype=float))


# -- example controllers ------------------------------------------------------------------

class Recorder(Controller):
    """Writes a fixed velocity; records what it was given."""

    def __init__(self, name: str, axis: str = "gripper", *, command: float = 1.0,
                 reads: dict | None = None, journal: Journal | None = None):
        self.name = name
        self.reads = reads if reads is not None else {axis: ("position", "velocity")}
        self.writes = {axis: "velocity"} if axis else {}
        self.axis = axis
        self.command = command
        self.journal = journal
        self.activations: list[tuple[dict, dict]] = []
        self.inputs: list[dict] = []
        self.deactivated = 0

    def on_activate(self, measured, handover):
        self.activations.append((measured, dict(handover)))

    def update(self, inputs, dt):
        if self.journal is not None:
            self.journal.append(("update", self.name))
        self.inputs.append(inputs)
        return {self.axis: self.command} if self.axis else {}

    def on_deactivate(self):
        self.deactivated += 1


class PositionPI(Controller):
    """Velocity command u = kp*e + ki*integral(e), e = target - position. Bumpless: the
    target is the measured position at activation, the integrator starts at the handed-over
    command (so the first command equals it), not at what a previous run left."""

    def __init__(self, name: str = "pi", axis: str = "gripper", *, kp: float = 2.0, ki: float = 5.0):
        self.name = name
        self.axis = axis
        self.reads = {axis: "position"}
        self.writes = {axis: "velocity"}
        self.kp, self.ki = kp, ki
        self.target = 0.0
        self.integral = 0.0
        self.step = 0.0

    def move_target(self, target: float) -> None:
        self.target = target

    def on_activate(self, measured, handover):
        self.target = measured[self.axis]["position"]
        # u0 = kp*0 + ki*I  ==  handover  (or 0 on a fresh start)
        self.integral = handover.get(self.axis, 0.0) / self.ki

    def update(self, inputs, dt):
        error = self.target - inputs[self.axis]["position"]
        self.integral += error * dt
        return {self.axis: self.kp * error + self.ki * self.integral}

    def check_stability(self, period_s):
        # A stand-in for a real discrete-time criterion: forward-Euler integration of a
        # pure integrator plant is stable for kp*T < 2.
        if self.kp * period_s >= 2:
            return f"kp*T = {self.kp * period_s:g} >= 2 (unstable): lower kp or the period"
        return None
