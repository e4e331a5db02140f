"""The axis a jog drives: a servo of a rig in this process, or one behind a running daemon.

Both offer the same small interface to the jog loops (jog.runner):

    await axis.start()              enable (local: cyclic-sync velocity) / check the daemon
    axis.command(v)                 velocity setpoint, rad/s (0 stops)
    await axis.run_for(seconds)     let that much rig time pass (lock-step: SYNC steps)
    axis.state() -> AxisState       position, velocity, current, rig time
    await axis.close()              setpoint 0 (and, local, quick stop on rig close)

Local axis: in lock-step every ``run_for`` steps the rig, so the jog's velocity setpoint
is applied at each SYNC; the setpoint is re-sent each step (the drive's RPDO watchdog
wants a steady stream). Daemon axis: every ``command`` of a nonzero velocity is a `jog`
request with ``hold_s`` as the daemon's dead-man, renewed while the key is held; no
renewal -> the daemon stops the axis by itself after hold_s.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass

from handbus.handctl.tools.daemon_client import DaemonUnavailable


@dataclass(frozen=True)
class AxisState:
    position: float
    velocity: float
    current: float
    t: float


class LocalServoAxis:
    def __init__(self, rig, name: str):
        self.rig = rig
        self.name = name
        self.servo = rig.servo(name)
        self.time = 0.0            # rig time this axis let pass, s
        self._setpoint = 0.0
        self._wall0 = time.monotonic()

    async def start(self) -> None:
        from handbus.protocol.cia402 import Mode

        async with self.rig.ticking():
            await self.servo.enable(Mode.CYCLIC_SYNC_VELOCITY)

    def command(self, velocity: float) -> None:
        self._setpoint = float(velocity)
        self.servo.command_velocity(self._setpoint)

    async def run_for(self, seconds: float) -> None:
        rig = self.rig
        if rig.lock_step:
            for _ in range(max(1, round(seconds / rig.period_s))):
                self.servo.command_velocity(self._setpoint)
                await rig.step()
                self.time += rig.period_s
        else:
            self.servo.command_velocity(self._setpoint)
            await asyncio.sleep(seconds)
            self.time = time.monotonic() - self._wall0

    def state(self) -> AxisState:
        s = self.servo
        return AxisState(s.position, s.velocity, s.current, self.time)

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            self.command(0.0)
            await self.run_for(self.rig.period_s)


class DaemonServoAxis:
    """A servo of the rig a hand-daemon serves (handbus.handctl.tools.daemon_client)."""

    def __init__(self, daemon, name: str, *, hold_s: float = 0.3):
        if not 0.05 <= hold_s <= 2.0:
            raise ValueError(f"hold_s must be 0.05..2 s (the daemon's jog dead-man), got {hold_s}")
        self.daemon = daemon
        self.name = name
        self.hold_s = hold_s
        self._sent_velocity = 0.0
        self._sent_at = -math.inf
        self._latest: dict = {}
        self._task: asyncio.Task | None = None
        self._requests: set[asyncio.Task] = set()
        self.errors: list[str] = []
        self._wall0 = time.monotonic()

    async def start(self, timeout_s: float | None = None) -> None:
        """Enable the axis (velocity mode; the daemon refuses unless armed: `handctl daemon
        arm`), then follow its telemetry; returns at its first sample (within the client's
        timeout)."""
        timeout_s = self.daemon.timeout_s if timeout_s is None else timeout_s
        await self._check_is_a_servo()
        await self.daemon.request("enable", {"device": self.name}, timeout_s=max(timeout_s, 10.0))
        self._task = asyncio.create_task(self._follow())
        deadline = time.monotonic() + timeout_s
        while not self._latest:
            if self._task.done() or time.monotonic() > deadline:
                raise DaemonUnavailable(f"no telemetry of '{self.name}' from the daemon of rig '{self.daemon.rig}' "
                                        f"within {timeout_s:g} s: is '{self.name}' a device of that rig, and its "
                                        f"telemetry on?")
            await asyncio.sleep(0.02)

    async def _check_is_a_servo(self) -> None:
        """The daemon's rig must have a servo of this name: else BadInput (exit 2) listing the
        servos, before the state is looked at (an unknown name is not "not armed"), and a
        table is pointed to `handctl jog table`, never offered as a servo."""
        from handbus.cli_common import BadInput

        nodes = (await self.daemon.request("info")).get("nodes", [])
        kinds = {n.get("name"): n.get("kind") for n in nodes}
        servos = [name for name, kind in kinds.items() if kind == "servo_amp"]
        if kinds.get(self.name) == "servo_amp":
            return
        if kinds.get(self.name) == "ball_screw_table":
            raise BadInput(f"'{self.name}' is a ball-screw table, not a servo: handctl jog table {self.name} "
                           f"--to POS or --by D (m); servos: {', '.join(servos) or 'none'}")
        what = (f"'{self.name}' is a {kinds[self.name]}, not a servo" if self.name in kinds
                else f"rig '{self.daemon.rig}' has no device named '{self.name}'")
        raise BadInput(f"{what}; servos: {', '.join(servos) or 'none'}")

    async def _follow(self) -> None:
        async for device, sample in self.daemon.telemetry(self.name):
            self._latest = sample

    def _send(self, velocity: float) -> None:
        params = {"axis": self.name, "velocity": velocity, "hold_s": self.hold_s}

        async def request() -> None:
            try:
                await self.daemon.request("jog", params)
            except Exception as exc:  # noqa: BLE001 - shown to the user, the jog goes on stopping
                self.errors.append(str(exc))

        task = asyncio.create_task(request())
        self._requests.add(task)
        task.add_done_callback(self._requests.discard)

    def command(self, velocity: float) -> None:
        now = time.monotonic()
        if velocity == 0.0:
            if self._sent_velocity != 0.0:
                self._send(0.0)
                self._sent_velocity, self._sent_at = 0.0, now
            return
        # renew well before the daemon's hold runs out (but never pile renewals up behind a
        # slow broker: one in flight is enough); at once when the velocity changed
        renew_due = now - self._sent_at > self.hold_s / 3 and not self._requests
        if velocity != self._sent_velocity or renew_due:
            self._send(velocity)
            self._sent_velocity, self._sent_at = velocity, now

    async def begin(self, velocity: float) -> None:
        """The first jog request, awaited: a refusal (not armed, not enabled, a limit) raises
        DaemonError with the daemon's reason before the jog loop starts."""
        await self.daemon.request("jog", {"axis": self.name, "velocity": velocity, "hold_s": self.hold_s})
        self._sent_velocity, self._sent_at = velocity, time.monotonic()

    async def run_for(self, seconds: float) -> None:
        await asyncio.sleep(seconds)

    def state(self) -> AxisState:
        s = self._latest
        nan = math.nan
        # t: the rig's clock, the sample time of the daemon's telemetry (an emulated rig on a
        # loaded machine runs slower than the wall clock: --for T is T s of the rig's time)
        return AxisState(float(s.get("position", nan)), float(s.get("velocity", nan)),
                         float(s.get("current", nan)), float(s.get("t", nan)))

    async def close(self) -> None:
        self.command(0.0)
        if self._requests:
            await asyncio.wait(set(self._requests), timeout=self.daemon.timeout_s)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
