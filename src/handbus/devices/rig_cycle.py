"""The rig's cycle: the SYNC it sends and the answers it waits for (the SYNC half of
handbus.devices.rig.Rig, which inherits it; split off for size, it uses the rig's pump,
drivers and period).

- Lock-step: `step` sends one SYNC and returns once every live drive's TPDO2 for it and every
  SYNC-sampling F/T board's sample are in; `ticking` keeps stepping while something waits on
  the drives; `run_for` lets rig time pass either way.
- Free-running: `start_sync` is a paced SYNC producer; hand-daemon's loop sends its own with
  `send_sync_collecting` and waits for that SYNC's answers in `collect_cycle`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass, field

import can

from handbus.errors import HandbusError
from handbus.protocol.cob_id import SYNC_ID
from handbus.protocol.nmt import NmtState, encode_sync, next_sync_counter
from handbus.devices.network.errors import DeviceTimeout

log = logging.getLogger(__name__)

#: Lock-step: how long (wall s) a step waits, after the drives answered, for the F/T boards'
#: samples of the same SYNC (they come in the same burst; see RigCycle.step).
SAMPLE_GRACE_S = 0.05
#: Lock-step: the longest a step waits for SDO transfers / sensor commands in flight (s),
#: and how often it looks while one is (see RigCycle._settle_requests).
REQUEST_SETTLE_S = 2.0
SETTLE_POLL_S = 5e-5


class RigError(HandbusError):
    """The rig cannot come up or run: the message names the nodes at fault."""


@dataclass
class SyncStats:
    syncs: int = 0
    step_timeouts: int = 0
    late_syncs: int = 0           # free-running: SYNCs sent more than one period late
    late_samples: int = 0         # lock-step: steps whose F/T samples were not in within the grace
    late_cycles: int = 0          # free-running, clocked by the bus: cycles run before every answer was in
    period_errors_s: list[float] = field(default_factory=list)


class RigCycle:
    """Mixed into Rig; `_init_cycle` sets its state up (Rig.__init__ calls it)."""

    def _init_cycle(self) -> None:
        self.sync_stats = SyncStats()
        self._sync_counter = 1
        self._cycle_waiters: dict[str, asyncio.Future] = {}
        self._sample_waiters: dict[str, asyncio.Future] = {}
        self._collecting: list[asyncio.Future] = []      # send_sync_collecting -> collect_cycle
        #: Lock-step: SDO transfers in flight finish before a step's SYNC (`_settle_requests`).
        self.settle_sdo_in_step = True
        self._sync_task: asyncio.Task | None = None
        self._ticking = 0
        self._tick_task: asyncio.Task | None = None
        self._step_lock = asyncio.Lock()

    def _on_sample(self, name: str) -> None:
        fut = self._sample_waiters.pop(name, None)
        if fut is not None and not fut.done():
            fut.set_result(None)

    def _on_cycle(self, name: str) -> None:
        fut = self._cycle_waiters.pop(name, None)
        if fut is not None and not fut.done():
            fut.set_result(None)

    def send_sync(self) -> None:
        self.pump.send(can.Message(arbitration_id=SYNC_ID, data=encode_sync(self._sync_counter), is_extended_id=False))
        self._sync_counter = next_sync_counter(self._sync_counter)
        self.sync_stats.syncs += 1

    def _expect_answers(self) -> tuple[dict[str, asyncio.Future], dict[str, asyncio.Future]]:
        """Futures for the next SYNC's answers, resolved by _on_cycle / _on_sample: the TPDO2 of
        every live drive, the sample of every F/T board streaming on SYNC (by name)."""
        loop = asyncio.get_running_loop()
        waiting = {d.name: loop.create_future() for d in self.drives if self._answers_sync(d)}
        samples = {b.name: loop.create_future() for b in self.ft_boards if b.sync_stream and not b.faulted}
        self._cycle_waiters = dict(waiting)
        self._sample_waiters = dict(samples)
        return waiting, samples

    def send_sync_collecting(self) -> None:
        """Free-running, clocked by the bus: send SYNC and wait for its answers in
        `collect_cycle`, so the period's cycle reads this SYNC's state, not the last one's."""
        waiting, samples = self._expect_answers()
        self._collecting = [*waiting.values(), *samples.values()]
        self.send_sync()

    async def collect_cycle(self, timeout_s: float) -> bool:
        """After `send_sync_collecting`: True once every answer is in, False after ``timeout_s``
        with what came (counted in ``sync_stats.late_cycles``; the cycle goes on with the
        latest values, as a free-running master does: a late frame is not a stalled rig)."""
        pending = [f for f in self._collecting if not f.done()]
        self._collecting = []
        if not pending:
            return True
        _, late = await asyncio.wait(pending, timeout=timeout_s)
        if late:
            self.sync_stats.late_cycles += 1
            self._cycle_waiters.clear()
            self._sample_waiters.clear()
        return not late

    async def step(self, timeout_s: float = 1.0) -> None:
        """Lock-step: one SYNC; returns when every live drive has answered it with TPDO2 and
        every F/T board streaming on SYNC has delivered its sample of it.

        The samples are waited for only briefly (SAMPLE_GRACE_S, and never an error: a lost
        sample frame is the board's counters' business, not a stalled cycle): the emulator
        sends them in the same burst as the TPDOs, and a controller reading a board must see
        this cycle's sample in every run, not the previous one when the machine is busy."""
        async with self._step_lock:
            loop = asyncio.get_running_loop()
            if self.settle_sdo_in_step:
                await self._settle_requests(loop)
            waiting, samples = self._expect_answers()
            self.send_sync()
            if not waiting:
                # Nothing closes the cycle: pace SYNC at the period rather than flood the
                # emulator with SYNCs it can only work off long after this step "ended".
                await asyncio.sleep(self.period_s)
                self._sample_waiters.clear()
                return
            self.pump.read_queued()     # in-process: the answers are in already
            pending = [f for f in waiting.values() if not f.done()]
            if pending:
                _, pending = await asyncio.wait(pending, timeout=timeout_s)
            else:
                # Answered already: the loop's other tasks still get their turn after each
                # SYNC, as when the answers came through the loop.
                await asyncio.sleep(0)
            if pending:
                self.sync_stats.step_timeouts += 1
                late = [n for n, f in waiting.items() if not f.done()]
                self._cycle_waiters.clear()
                self._sample_waiters.clear()
                raise DeviceTimeout(f"rig '{self.spec.name}': no TPDO2 answer to SYNC within {timeout_s:g} s from {', '.join(late)}")
            if samples:
                late_samples = [f for f in samples.values() if not f.done()]
                if late_samples:
                    _, late_samples = await asyncio.wait(late_samples, timeout=SAMPLE_GRACE_S)
                if late_samples:
                    self.sync_stats.late_samples += 1
                self._sample_waiters.clear()

    def _request_channels(self) -> list:
        # SDO clients only: a sensor command (an F/T board's or a tactile array's) may be
        # answered only as the world moves on (seen on the three-finger rig), and holding
        # the world for it stalled the step instead of settling it.
        return [drv.sdo for drv in self.drivers.values() if hasattr(getattr(drv, "sdo", None), "busy")]

    async def _settle_requests(self, loop) -> None:
        """Lock-step: let the SDO transfers in flight finish before the world advances. On a real bus such an exchange takes a few hundred microseconds, well
        inside one period; here it would take however many SYNCs the machine's scheduling let
        pass, so a table move (three SDO writes, then its start) began a varying number of
        periods later from run to run. Bounded by REQUEST_SETTLE_S (a transfer that never
        answers times out on its own clock first)."""
        channels = self._request_channels()
        deadline = loop.time() + REQUEST_SETTLE_S
        quiet = 0
        # Quiet for two yields in a row: a transfer that just ended may have woken a task that
        # starts the next one in its very next step.
        while quiet < 2 and loop.time() < deadline:
            if any(c.busy for c in channels):
                quiet = 0
                await asyncio.sleep(SETTLE_POLL_S)
            else:
                quiet += 1
                await asyncio.sleep(0)

    @staticmethod
    def _answers_sync(drive) -> bool:
        """Whether ``drive`` answers the next SYNC with its TPDOs. An unfaulted drive must. A
        faulted one still does while its heartbeat says alive and OPERATIONAL (a CiA 402 fault,
        an EMCY, stops the motor, not the PDOs); one that rebooted (pre-operational) or
        vanished (heartbeat lost) is not waited for."""
        if not drive.faulted:
            return True
        return drive.heartbeat.alive and drive.heartbeat.state == NmtState.OPERATIONAL

    async def run_for(self, seconds: float) -> None:
        """Let ``seconds`` of rig time pass: SYNC steps in lock-step, wall time otherwise."""
        if self.lock_step:
            for _ in range(max(1, round(seconds / self.period_s))):
                await self.step()
        else:
            await asyncio.sleep(seconds)

    @contextlib.asynccontextmanager
    async def ticking(self):
        """Lock-step: keep the world running (SYNC steps back to back) while the body awaits
        something the drives must do. Free-running: nothing to do (the SYNC task runs)."""
        if not self.lock_step:
            yield
            return
        self._ticking += 1
        if self._tick_task is None:
            self._tick_task = asyncio.create_task(self._tick_loop())
        try:
            yield
        finally:
            self._ticking -= 1
            if self._ticking == 0 and self._tick_task is not None:
                # Let the step in flight finish rather than cancel it: a cancelled step's
                # TPDO2s still arrive, and would complete the NEXT step one cycle early.
                task, self._tick_task = self._tick_task, None
                await task

    async def _tick_loop(self) -> None:
        me = asyncio.current_task()
        while self._tick_task is me:  # ticking() ends it by letting go of the task
            try:
                await self.step()
            except DeviceTimeout as exc:
                log.warning("%s", exc)
                await asyncio.sleep(self.period_s)

    def start_sync(self) -> None:
        """Free-running: a paced SYNC producer at the rig's period (absolute deadlines, so
        errors do not accumulate; each period's error is recorded for the benchmarks)."""
        if self.lock_step:
            raise RigError("start_sync() is for the free-running clock; in lock-step call step()")
        if self._sync_task is None:
            self._sync_task = asyncio.create_task(self._sync_loop())

    async def _sync_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.period_s
        next_t = loop.time()
        errors = self.sync_stats.period_errors_s
        while True:
            now = loop.time()
            if now - next_t > period:
                self.sync_stats.late_syncs += 1
                next_t = now
            self.send_sync()
            errors.append(now - next_t)
            if len(errors) > 100_000:
                del errors[:50_000]
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
