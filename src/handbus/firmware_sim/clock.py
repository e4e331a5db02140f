"""The two clocks of the emulated rig (DESIGN.md "Time").

Both run on the simulation thread, never inside an asyncio loop. They decide when the
world steps; NodeHost (runner.py) decides what a frame does.

- LockStepClock: the host's SYNC is the tick. Each SYNC advances the world by exactly one
  control period (an integer number of physics substeps), then the nodes answer. Between
  SYNCs the world is frozen, so a run is deterministic and as fast as the host can go.
- FreeRunningClock: the world steps on its own, paced to wall time with perf_counter;
  frames are handled between substeps as they arrive, as on real hardware.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from handbus.errors import ConfigError
from handbus.protocol.cob_id import SYNC_ID

WALL_TICK_S = 0.001
#: Free-running: if physics falls this far behind wall time, stop trying to catch up.
MAX_LAG_S = 0.05


@dataclass
class ClockStats:
    syncs: int = 0
    substeps: int = 0
    lag_resets: int = 0          # free-running: times physics fell > MAX_LAG_S behind
    max_lag_s: float = 0.0


def is_sync(msg) -> bool:
    """A well-formed SYNC: id 0x080, DLC 0 or 1 (docs/protocol.md). Anything else on that id
    is garbage the drives count as malformed; it must not advance the world nor make every
    node answer as if the host had closed a cycle."""
    return (msg.arbitration_id == SYNC_ID and not msg.is_error_frame and not msg.is_remote_frame
            and not msg.is_extended_id and len(msg.data) <= 1)


def substeps_per_period(period_s: float, physics_dt: float) -> int:
    n = round(period_s / physics_dt)
    if n < 1 or abs(n * physics_dt - period_s) > 1e-9 * max(1.0, period_s):
        raise ConfigError(
            f"clock period {period_s} s is not a whole number of physics steps of {physics_dt} s: "
            f"choose a period that is a multiple of [sim] physics_dt")
    return n


class LockStepClock:
    mode = "lock-step"

    def __init__(self, period_s: float, physics_dt: float):
        self.period_s = period_s
        self.substeps = substeps_per_period(period_s, physics_dt)
        self.stats = ClockStats()

    def handle(self, host, msg) -> None:
        """One frame from the host: delivered; a SYNC then steps the world a period and the
        nodes answer it (also called inline by an in-process NodeHost)."""
        host.deliver(msg)
        if is_sync(msg):
            for _ in range(self.substeps):
                host.substep()
            self.stats.syncs += 1
            self.stats.substeps += self.substeps
            host.answer_sync(msg)

    def run(self, host, stop) -> None:
        next_tick = time.monotonic()
        while not stop.is_set():
            timeout = max(0.0, next_tick - time.monotonic())
            msg = host.next_frame(timeout)
            if msg is not None:
                self.handle(host, msg)
            now = time.monotonic()
            if now >= next_tick:
                host.wall_tick(now)
                next_tick = now + WALL_TICK_S


class FreeRunningClock:
    mode = "free-running"

    def __init__(self, period_s: float, physics_dt: float):
        self.period_s = period_s
        self.physics_dt = physics_dt
        self.stats = ClockStats()

    def run(self, host, stop) -> None:
        start_wall = time.perf_counter()
        start_sim = host.world.time
        next_tick = time.monotonic()
        while not stop.is_set():
            # Frames first, every iteration: a world that runs late must still hear the bus.
            msg = host.next_frame(0.0)
            while msg is not None:
                self._handle(host, msg)
                msg = host.next_frame(0.0)
            due = start_wall + (host.world.time - start_sim)
            now = time.perf_counter()
            if now < due:
                # Ahead of wall time: wait for a frame until the next substep is due.
                msg = host.next_frame(due - now)
                if msg is not None:
                    self._handle(host, msg)
            else:
                lag = now - due
                self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
                if lag > MAX_LAG_S:
                    self.stats.lag_resets += 1
                    start_wall, start_sim = now, host.world.time
                host.substep()
                self.stats.substeps += 1
            mono = time.monotonic()
            if mono >= next_tick:
                host.wall_tick(mono)
                next_tick = mono + WALL_TICK_S

    def _handle(self, host, msg) -> None:
        host.deliver(msg)
        if is_sync(msg):
            self.stats.syncs += 1
            host.answer_sync(msg)


def make_clock(mode: str, period_s: float, physics_dt: float):
    if mode == "lock-step":
        return LockStepClock(period_s, physics_dt)
    if mode == "free-running":
        return FreeRunningClock(period_s, physics_dt)
    raise ConfigError(f"unknown clock mode '{mode}' (lock-step or free-running)")
