"""The first paper's grasp controllers, free-running, against an emulator in another process.

This is the configuration of a real rig: the emulator (`hand-sim`, its own process, physics
paced to wall time) is on the far side of a socket (python-can ``udp_multicast`` on a port of
its own), and the host runs the same controller objects the lock-step experiments run
(`CloseOnObject`, then eq. 12 + the Fig. 7 PI servo in `SlipGraspController`) in a
`ControlLoop` paced by a free-running ticker (the kernel's timerfd, or the spinning
`PacedTicker` with ``pacing="spin"``) whose deadline sends the SYNC: one clock for the bus
and the loop. Nothing here knows it is not talking to hardware; the only thing taken from
the rig's model is where the fingers meet the object (an operator knows the object's width).

Used by the test that the controllers run unchanged on a real bus
(tests/integration/test_int_free_running_controllers.py) and by `handctl bench loop`, which
reports the loop's achieved rate and period error at 250 Hz, 500 Hz and 1 kHz.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.controllers.laws.grasp_force_law import GraspForceLaw
from handbus.controllers.runtime import ControlLoop
from handbus.controllers.runtime.timer_ticker import make_free_running_ticker
from handbus.controllers.runtime.ticker import percentiles_us
from handbus.daemon.child_stop import terminate_popen
from handbus.devices.rig import Rig
from handbus.errors import ConfigError
from handbus.protocol.cia402 import Mode
from handbus.rig_file import load_rig
from handbus.controllers.catalog.roles import TwoFingerGripper
from handbus.experiments.grasp_under_slip import CloseOnObject, SlipGraspController, servo_for
from handbus.experiments.runner import REFERENCE_RIG
from handbus.rig_budget import rig_bus_budget

GRAVITY = 9.81
#: Where the reference gripper's fingers touch its object, motor rad from open (the object's
#: width through the rack-and-pinion: docs/rig_model.md).
REFERENCE_CONTACT_ANGLE = 25.0
#: How long the closing may take before the run gives up (wall s).
CLOSE_TIMEOUT_S = 5.0
#: Grasp settling on the table before it drops (s), and the drop (the first paper's slower
#: acceleration, m/s^2, and a travel that clears the object from the table, m).
SETTLE_S = 0.4
TABLE_ACCELERATION = 0.3
TABLE_DROP_M = 0.02


async def _prepare(gripper, table) -> None:
    await gripper.enable(Mode.CYCLIC_SYNC_VELOCITY)
    await table.enable(Mode.HOMING)
    await table.home(method=35)
    await table.enable(Mode.PROFILE_POSITION)


async def _cycles(loop: ControlLoop, n: int) -> None:
    for _ in range(n):
        await loop.cycle()


async def _while_looping(loop: ControlLoop, work) -> None:
    """Run the loop's periods (its active controllers, and the SYNC) until ``work`` is done."""
    task = asyncio.ensure_future(work)
    try:
        while not task.done():
            await loop.cycle()
        await task
    finally:
        if not task.done():
            task.cancel()


#: The drives' consumer time for the host's heartbeat when hand-sim runs on the same machine.
SAME_MACHINE_CONSUMER_MS = 1000


@contextlib.contextmanager
def hand_sim_process(rig_path: Path, port: int, period_s: float, *, mass: float | None = None,
                     friction: float | None = None, startup_timeout_s: float = 60.0):
    """`hand-sim` free-running on udp_multicast ``port``; yields the process once it is ready."""
    cmd = [sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(rig_path), "--interface", "udp_multicast",
           "--port", str(port), "--clock", "free-running", "--period", repr(period_s)]
    if mass is not None:
        cmd += ["--object-mass", repr(mass)]
    if friction is not None:
        cmd += ["--object-friction", repr(friction)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + startup_timeout_s
        for line in proc.stdout:
            if line.strip() == "ready":
                break
            if time.monotonic() > deadline:
                raise ConfigError(f"hand-sim did not get ready within {startup_timeout_s:g} s")
        else:
            proc.wait(10)
            raise ConfigError(f"hand-sim exited with {proc.returncode}: {proc.stderr.read()[-2000:]}")
        yield proc
    finally:
        terminate_popen(proc)


class StampedTicker:
    """The loop's free-running ticker (``pacing``: the kernel timer or the spin) that keeps
    the wall time each tick returned (for the period error)."""

    def __init__(self, period_s: float, *, pacing: str = "timerfd", keep: int = 200_000, **kw):
        self._inner = make_free_running_ticker(period_s, pacing=pacing, **kw)
        self.period_s = period_s
        self.stats = self._inner.stats
        self.stamps: list[float] = []
        self._keep = keep

    async def tick(self) -> int:
        elapsed = await self._inner.tick()
        if len(self.stamps) < self._keep:
            self.stamps.append(time.perf_counter())
        return elapsed

    def close(self) -> None:
        close = getattr(self._inner, "close", None)
        if close is not None:
            close()


@dataclass
class FreeRunningResult:
    rate_hz: float
    seconds: float
    touched: bool
    grasp_force_n: float            # per finger, mean over the last half of the hold
    reference_n: float              # eq. 12's F_r at rest: m g / (2 mu) + Fi
    felt_weight_n: float            # f = Fx_l + Fx_r, mean over the last half of the hold
    loop: dict = field(default_factory=dict)
    pacing: dict = field(default_factory=dict)
    budget: dict = field(default_factory=dict)
    over_budget: bool = False

    def as_dict(self) -> dict:
        return dict(vars(self))


def period_error_stats(stamps, period_s: float) -> dict:
    """Achieved rate and |interval - T| percentiles from the tick return times."""
    if len(stamps) < 3:
        return {"achieved_hz": math.nan, **percentiles_us([], prefix="period_error")}
    a = np.asarray(stamps)
    intervals = np.diff(a)
    return {"achieved_hz": round((len(a) - 1) / (a[-1] - a[0]), 2),
            **percentiles_us(np.abs(intervals - period_s), prefix="period_error")}


async def run_free_running_grasp(rate_hz: float, hold_s: float, *, port: int, rig_path: Path = REFERENCE_RIG,
                                 mass: float = 0.2, mu: float = 0.4, contact_force: float = 1.0,
                                 allow_over_budget: bool = False, presence_timeout_s: float = 20.0,
                                 pacing: str = "timerfd") -> FreeRunningResult:
    """Close on the object and hold it with eq. 12 + Fig. 7 for ``hold_s`` wall seconds at
    ``rate_hz``, SYNC period = loop period, against a hand-sim already listening on ``port``.

    The loop rate must fit the rig's bus (BusBudgetError says why not) unless
    ``allow_over_budget``: udp_multicast carries any rate, a 1 Mbit/s CAN bus would not (the
    benchmark runs 1 kHz that way and says so)."""
    period = 1.0 / rate_hz
    spec = load_rig(rig_path).with_bus(interface="udp_multicast", options={"port": port}).with_clock("free-running", period)
    # hand-sim on this machine: the drives' watch on this process's heartbeat (80 ms in the
    # rig file) would stop the rig whenever a busy machine holds this process that long
    # (gaps of 170 ms were seen at load 16 on two cores); the other timers stay as filed.
    spec = spec.with_comm_timeouts(heartbeat_timeout_s=0.0, watchdog_ms=0, consumer_heartbeat_ms=SAME_MACHINE_CONSUMER_MS)
    budget = rig_bus_budget(spec)
    over = not budget.report(period).fits
    if over and not allow_over_budget:
        budget.check(period)            # raises BusBudgetError with the numbers
    rig = await Rig.open(spec)
    try:
        await rig.bring_up(presence_timeout_s=presence_timeout_s)
        for name in ("ft_left", "ft_right"):
            await rig.ft(name).tare(100, progress=False)
        gripper = rig.servo()
        ticker = StampedTicker(period, pacing=pacing, on_deadline=rig.send_sync)
        devices = {"gripper": gripper, "ft_left": rig.ft("ft_left"), "ft_right": rig.ft("ft_right")}
        loop = ControlLoop(devices, ticker, period, bus_budget=None if over else budget)
        table = rig.table()
        # Enabling and homing need SYNCs (the drives answer them): the loop ticks meanwhile.
        await _while_looping(loop, _prepare(gripper, table))
        hand = TwoFingerGripper.of_rig(rig.spec)
        close = CloseOnObject(hand, REFERENCE_CONTACT_ANGLE)
        loop.activate(close)
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        while not close.touched and time.monotonic() < deadline:
            await loop.cycle()
        law = GraspForceLaw(mu, contact_force, 8.0)
        grasp = SlipGraspController(law, servo_for({}, period, rig.spec), hand)
        forces: list[tuple[float, float]] = []
        if close.touched:
            loop.switch(close, grasp)
            await _cycles(loop, round(SETTLE_S * rate_hz))
            # The first paper's scene: the table drops away and the grasp takes the weight.
            await _while_looping(loop, table.move_down(TABLE_ACCELERATION, TABLE_DROP_M))
            ticker.stamps.clear()
            ticker.stats.lateness_s.clear()
            ticks = round(hold_s * rate_hz)
            for i in range(ticks):
                await loop.cycle()
                if i >= ticks // 2:
                    left, right = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
                    if left is not None and right is not None:
                        forces.append((0.5 * (left.wrench[2] + right.wrench[2]), left.wrench[0] + right.wrench[0]))
        loop.stop_all(reason="benchmark done", quick=True)
        grip = float(np.mean([f for f, _ in forces])) if forces else math.nan
        felt = float(np.mean([w for _, w in forces])) if forces else math.nan
        result = FreeRunningResult(
            rate_hz=rate_hz, seconds=hold_s, touched=close.touched, grasp_force_n=round(grip, 4),
            reference_n=round(mass * GRAVITY / (2 * mu) + contact_force, 4), felt_weight_n=round(felt, 4),
            loop=loop.stats.as_dict(), pacing=period_error_stats(ticker.stamps, period),
            budget={"fits": not over, "summary": budget.report(period).describe()}, over_budget=over)
        loop.close()
        return result
    finally:
        await rig.close()

