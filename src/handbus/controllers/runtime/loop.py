"""The control loop: every period, read all inputs, update every active controller, write
all commands, then wait for the tick.

    loop = ControlLoop({"gripper": rig.servo("gripper"), "ft_left": rig.ft("ft_left")},
                       StepTicker(rig.step, rig.period_s), rig.period_s, bus_budget=budget)
    loop.activate(GraspForce(...))
    await loop.run(cycles=5000)          # or run() until loop.stop()

One read per (device, signal) per period, shared by every controller that declared it, so
two controllers see the same sample. Commands are written only after every controller has
updated, so no controller's update sees another's output of the same period. `dt` is the
nominal period (in lock-step exactly the simulated time per tick; discrete laws are designed
for a fixed sample time), or a whole multiple of it after a free-running overrun skipped
periods.

Faults: a device a controller uses (reads or writes) that faults stops that controller:
its `on_deactivate` runs and its axes get a quick stop (the device's `quick_stop()`, or a
zero command if it has none); the others carry on. Drives report faults through
`add_fault_listener` (the report is acted on at the start of the next period, before any
command goes out); other devices are polled (`faulted`) every period. A controller whose
update raises, returns a wrong set of commands or a non-finite one, or whose write is
refused by the device, is stopped the same way. All of it lands in `stats` and `events`.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from handbus.controllers.runtime import params
from handbus.controllers.runtime.bus_budget import BudgetReport, BusBudget
from handbus.controllers.runtime.controller import Declaration, declaration_of
from handbus.controllers.runtime.errors import ControlLoopError, DeclarationError, OwnershipError, StabilityError
from handbus.controllers.runtime.loop_stats import LoopEvent, LoopStats
from handbus.controllers.runtime.ownership import CommandOwnership
from handbus.controllers.runtime.signals import (Reader, bring_to_stop, channels_of, command_method,
                                         interfaces_of, is_supervisable, readers_of)

log = logging.getLogger(__name__)

#: How far a ticker's period may differ from the loop's (relative) before it is refused.
_PERIOD_TOLERANCE = 1e-9


@dataclass
class _Running:
    controller: Any
    decl: Declaration
    readers: dict[tuple[str, str], Reader]
    writers: dict[str, Callable[[float], Any]]
    last: dict[str, float] = field(default_factory=dict)   # last command written, per device


class ControlLoop:
    def __init__(self, devices: Mapping[str, object], ticker, period_s: float, *,
                 bus_budget: BusBudget | None = None, clock: Callable[[], float] = time.perf_counter):
        self.period_s = params.positive(period_s, "period_s", "s")
        if not isinstance(devices, Mapping) or not devices:
            raise ValueError(f"devices must be a non-empty mapping name -> device, got {devices!r}")
        for name, device in devices.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"device names must be non-empty strings, got {name!r}")
            if not is_supervisable(device):
                raise DeclarationError(f"device '{name}' ({type(device).__name__}) does not implement "
                                       f"handbus.devices.interfaces.Faultable (name, faulted, fault): the loop "
                                       f"could not tell when it faults")
        if not callable(getattr(ticker, "tick", None)):
            raise ValueError(f"ticker must have an async tick() method, got {ticker!r}")
        ticker_period = getattr(ticker, "period_s", None)
        if ticker_period is not None:
            ticker_period = params.positive(ticker_period, "ticker.period_s", "s")
            if abs(ticker_period - self.period_s) > _PERIOD_TOLERANCE * self.period_s:
                raise ValueError(f"period_s {self.period_s:g} s differs from the ticker's period "
                                 f"{ticker_period:g} s: give both the same period")
        self.budget: BudgetReport | None = None if bus_budget is None else bus_budget.check(self.period_s)
        self._devices = dict(devices)
        self._ticker = ticker
        self._clock = clock
        self._ownership = CommandOwnership()
        self._active: dict[str, _Running] = {}
        self._fault_reports: list[tuple[str, str]] = []
        self._listeners: dict[str, Callable] = {}
        self._polled: list[str] = []
        self._read_plan: dict[tuple[str, str], Reader] = {}
        self._stats = LoopStats(self.period_s)
        self.events: list[LoopEvent] = []
        self._iteration = 0
        self._periods_elapsed = 1
        self._running = False
        self._in_cycle = False
        self._stop_requested = False

    # -- what is running -----------------------------------------------------------------
    @property
    def active(self) -> tuple[str, ...]:
        return tuple(self._active)

    @property
    def devices(self) -> dict[str, object]:
        return dict(self._devices)

    def owner_of(self, device: str) -> str | None:
        claim = self._ownership.owner_of(device)
        return None if claim is None else claim.owner

    @property
    def stats(self) -> LoopStats:
        ticker_stats = getattr(self._ticker, "stats", None)
        if ticker_stats is not None and hasattr(ticker_stats, "as_dict"):
            self._stats.ticker = ticker_stats.as_dict()
        return self._stats

    # -- activation ----------------------------------------------------------------------
    def activate(self, controller) -> None:
        """Run `controller` from the next period on, starting from the measured state.
        Refused (nothing changes) if a device it names is missing or faulted, a signal or
        channel does not exist, its stability check refuses the period, or a channel it
        writes is owned by another controller."""
        decl = declaration_of(controller)
        if decl.name in self._active:
            raise ControlLoopError(f"controller '{decl.name}' is already active; give the second "
                                   f"one another name, or switch() to it")
        run = self._prepare(controller, decl)
        self._ownership.claim(decl.name, decl.writes)
        try:
            controller.on_activate(self._read_for(run), {})
        except BaseException:
            self._ownership.release(decl.name)
            raise
        self._start(run, "activated", f"writes {decl.describe_writes()}")

    def deactivate(self, controller) -> None:
        """Stop running `controller` (object or name); its axes get a zero command."""
        run = self._lookup(controller)
        self._stop(run, quick=False, kind="deactivated", reason="deactivated")

    def switch(self, old, new) -> None:
        """Hand `old`'s commands to `new` without a bump: `new.on_activate` gets the measured
        state and, for each channel it takes over, the last command `old` wrote on it.
        `old`'s channels that `new` does not take get a zero command. If anything refuses
        (wiring, fault, stability, a third owner, `new.on_activate` raising), `old` keeps
        running and nothing changes."""
        old_run = self._lookup(old)
        decl = declaration_of(new)
        if decl.name in self._active and decl.name != old_run.decl.name:
            raise ControlLoopError(f"controller '{decl.name}' is already active")
        run = self._prepare(new, decl)
        problems = self._ownership.conflicts(decl.name, decl.writes, except_from=old_run.decl.name)
        if problems:
            raise OwnershipError(f"controller '{decl.name}' cannot take over from "
                                 f"'{old_run.decl.name}': " + "; ".join(problems))
        handover = {dev: old_run.last[dev] for dev, ch in decl.writes.items()
                    if old_run.decl.writes.get(dev) == ch and dev in old_run.last}
        new.on_activate(self._read_for(run), dict(handover))
        dropped = self._ownership.transfer(old_run.decl.name, decl.name, decl.writes)
        del self._active[old_run.decl.name]
        self._call_deactivate(old_run)
        stops = [self._bring_to_stop(c.device, c.channel, quick=False) for c in dropped]
        run.last.update(handover)
        self._start(run, "switched", f"from '{old_run.decl.name}', handed over "
                    + (", ".join(f"{d}={v:g}" for d, v in handover.items()) or "nothing")
                    + (f"; released {', '.join(stops)}" if stops else ""))

    def _prepare(self, controller, decl: Declaration) -> _Running:
        """Check `decl` against the devices, the faults and the stability hook."""
        missing = sorted(decl.devices - self._devices.keys())
        if missing:
            raise DeclarationError(f"controller '{decl.name}' uses {', '.join(map(repr, missing))}, not "
                                   f"among this loop's devices ({', '.join(self._devices)})")
        readers: dict[tuple[str, str], Reader] = {}
        for dev, signals in decl.reads.items():
            available = readers_of(self._devices[dev])
            for sig in signals:
                if sig not in available:
                    raise DeclarationError(
                        f"controller '{decl.name}' reads '{dev}.{sig}', but {dev} "
                        f"({'/'.join(interfaces_of(self._devices[dev])) or type(self._devices[dev]).__name__}) "
                        f"offers: {', '.join(available) or 'no signals'}")
                readers[(dev, sig)] = available[sig]
        writers: dict[str, Callable[[float], Any]] = {}
        for dev, ch in decl.writes.items():
            method = command_method(self._devices[dev], ch)
            if method is None:
                raise DeclarationError(f"controller '{decl.name}' writes '{dev}.{ch}', but {dev} takes "
                                       f"commands on: {', '.join(channels_of(self._devices[dev])) or 'none'}")
            writers[dev] = method
        faulted = [f"{d} ({self._devices[d].fault or 'faulted'})" for d in sorted(decl.devices)
                   if self._devices[d].faulted]
        if faulted:
            raise ControlLoopError(f"controller '{decl.name}' not started: faulted device(s) "
                                   f"{', '.join(faulted)}; reset them first")
        self._check_stability(controller, decl.name)
        return _Running(controller, decl, readers, writers)

    def _check_stability(self, controller, name: str) -> None:
        check = getattr(controller, "check_stability", None)
        if check is None:
            return
        # Either form refuses: a returned reason, or a ValueError (the laws' stability checks
        # raise UnstableGainsError, a ValueError, with the poles in the message).
        cause: ValueError | None = None
        try:
            verdict = check(self.period_s)
        except ValueError as exc:
            verdict, cause = str(exc) or type(exc).__name__, exc
        if verdict:
            raise StabilityError(f"controller '{name}' refuses the loop period "
                                 f"{self.period_s * 1e3:g} ms: {verdict}") from cause

    def _start(self, run: _Running, kind: str, detail: str) -> None:
        self._active[run.decl.name] = run
        # Its devices' faults count from now: the activation itself checked `faulted`.
        self._fault_reports = [r for r in self._fault_reports if r[0] not in run.decl.devices]
        self._listen(run.decl.devices)
        self._replan()
        self._event(kind, run.decl.name, detail)

    def _lookup(self, controller) -> _Running:
        name = controller if isinstance(controller, str) else declaration_of(controller).name
        run = self._active.get(name)
        if run is None or (not isinstance(controller, str) and run.controller is not controller):
            raise ControlLoopError(f"controller '{name}' is not active (active: "
                                   f"{', '.join(self._active) or 'none'})")
        return run

    # -- the period ----------------------------------------------------------------------
    async def run(self, cycles: int | None = None) -> None:
        """Run periods until `stop()` (or `cycles` of them). If the loop ends by an error
        (a tick that times out, a cancellation), every controller is stopped and its axes
        quick-stopped before the error goes on."""
        if cycles is not None:
            cycles = params.count(cycles, "cycles")
        if self._running:
            raise ControlLoopError("the control loop is already running")
        for run in self._active.values():
            self._check_stability(run.controller, run.decl.name)
        self._running, self._stop_requested = True, False
        try:
            done = 0
            while not self._stop_requested and (cycles is None or done < cycles):
                await self.cycle()
                done += 1
        except BaseException as exc:
            self.stop_all(reason=f"loop ended by {type(exc).__name__}: {exc}", quick=True)
            raise
        finally:
            self._running = False

    def stop(self) -> None:
        """End `run()` after the period in progress (controllers stay active)."""
        self._stop_requested = True

    async def cycle(self) -> None:
        """One period: faults, read, update, write, tick. `dt` is the period, or as many
        periods as the ticker says passed since its last tick (free-running, after an
        overrun made it skip slots)."""
        if self._in_cycle:
            raise ControlLoopError("cycle() called while a period is in progress")
        self._in_cycle = True
        try:
            started = self._clock()
            self._handle_faults()
            values, failed = self._read_all()
            dt = self.period_s * self._periods_elapsed
            outputs = [(run, out) for run in list(self._active.values())
                       if (out := self._update(run, values, failed, dt)) is not None]
            for run, commands in outputs:
                self._write(run, commands)
            self._stats.record_work(self._clock() - started)
            self._iteration += 1
            elapsed = await self._ticker.tick()
            self._periods_elapsed = elapsed if isinstance(elapsed, int) and elapsed >= 1 else 1
        finally:
            self._in_cycle = False

    def _read_all(self) -> tuple[dict[tuple[str, str], Any], dict[tuple[str, str], str]]:
        values: dict[tuple[str, str], Any] = {}
        failed: dict[tuple[str, str], str] = {}
        for key, reader in self._read_plan.items():
            try:
                values[key] = reader(self._devices[key[0]])
            except Exception as exc:
                failed[key] = f"reading {key[0]}.{key[1]} raised {type(exc).__name__}: {exc}"
        return values, failed

    def _read_for(self, run: _Running) -> dict[str, dict[str, Any]]:
        """Fresh reads of what `run` declared (for on_activate)."""
        out: dict[str, dict[str, Any]] = {}
        for (dev, sig), reader in run.readers.items():
            out.setdefault(dev, {})[sig] = reader(self._devices[dev])
        return out

    def _update(self, run: _Running, values, failed, dt: float) -> dict[str, float] | None:
        broken = [failed[k] for k in run.readers if k in failed]
        if broken:
            self._fail(run, "; ".join(broken))
            return None
        inputs: dict[str, dict[str, Any]] = {}
        for dev, sig in run.readers:
            value = values[(dev, sig)]
            # Each controller gets its own copy: one cannot change what another sees.
            inputs.setdefault(dev, {})[sig] = value.copy() if isinstance(value, np.ndarray) else value
        try:
            commands = run.controller.update(inputs, dt)
        except Exception as exc:
            self._fail(run, f"update raised {type(exc).__name__}: {exc}")
            return None
        try:
            return self._checked(run, commands)
        except ValueError as exc:
            self._fail(run, str(exc))
            return None

    @staticmethod
    def _checked(run: _Running, commands) -> dict[str, float]:
        writes = run.decl.writes
        if not isinstance(commands, Mapping):
            raise ValueError(f"update returned {type(commands).__name__}, not a mapping device -> "
                             f"command for {run.decl.describe_writes()}")
        extra = sorted(set(commands) - writes.keys())
        missing = sorted(writes.keys() - set(commands))
        if extra or missing:
            raise ValueError("update returned " + "; ".join(
                ([f"commands for undeclared {', '.join(map(str, extra))}"] if extra else [])
                + ([f"no command for {', '.join(missing)}"] if missing else []))
                + f" (declared writes: {run.decl.describe_writes()})")
        out = {}
        for dev, value in commands.items():
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"command {dev}.{writes[dev]} is not a number: {value!r}") from None
            if not math.isfinite(number):
                raise ValueError(f"command {dev}.{writes[dev]} = {number}: not finite; nothing written")
            out[dev] = number
        return out

    def _write(self, run: _Running, commands: dict[str, float]) -> None:
        if self._active.get(run.decl.name) is not run:
            return  # stopped during this period
        for dev, value in commands.items():
            try:
                queued = run.writers[dev](value)
            except Exception as exc:
                self._fail(run, f"writing {dev}.{run.decl.writes[dev]} = {value:g} raised "
                                f"{type(exc).__name__}: {exc}")
                return
            if queued is False:
                self._stats.commands_not_queued += 1
            run.last[dev] = value

    # -- faults and stopping -------------------------------------------------------------
    def _listen(self, devices) -> None:
        for dev in devices:
            if dev in self._listeners:
                continue
            add = getattr(self._devices[dev], "add_fault_listener", None)
            if callable(add):
                callback = functools.partial(self._on_fault_report, dev)
                add(callback)
                self._listeners[dev] = callback

    def _on_fault_report(self, device: str, _drive, reason: str) -> None:
        # Called from inside the driver's frame handling: only note it, act next period.
        self._fault_reports.append((device, str(reason)))

    def _handle_faults(self) -> None:
        reports, self._fault_reports = self._fault_reports, []
        faulted: dict[str, str] = {}
        for dev, reason in reports:
            faulted.setdefault(dev, reason)
        for dev in self._polled:
            device = self._devices[dev]
            if device.faulted:
                faulted.setdefault(dev, device.fault or "faulted")
        if not faulted:
            return
        for run in list(self._active.values()):
            hit = sorted(run.decl.devices & faulted.keys())
            if hit:
                self._stats.fault_stops += 1
                self._stop(run, quick=True, kind="fault_stop",
                           reason="; ".join(f"{d} faulted: {faulted[d]}" for d in hit))

    def _fail(self, run: _Running, reason: str) -> None:
        self._stats.controller_errors += 1
        log.warning("controller '%s' stopped: %s", run.decl.name, reason)
        self._stop(run, quick=True, kind="controller_error", reason=reason)

    def _bring_to_stop(self, dev: str, channel: str, *, quick: bool) -> str:
        try:
            return f"{dev} {bring_to_stop(self._devices[dev], channel, quick=quick)}"
        except Exception as exc:
            log.warning("stopping %s failed: %s", dev, exc)
            return f"{dev} stop failed ({type(exc).__name__}: {exc})"

    def _call_deactivate(self, run: _Running) -> None:
        hook = getattr(run.controller, "on_deactivate", None)
        if hook is None:
            return
        try:
            hook()
        except Exception:
            log.exception("controller '%s': on_deactivate failed", run.decl.name)

    def _stop(self, run: _Running, *, quick: bool, kind: str, reason: str) -> None:
        name = run.decl.name
        self._active.pop(name, None)
        self._ownership.release(name)
        stops = [self._bring_to_stop(dev, ch, quick=quick) for dev, ch in run.decl.writes.items()]
        self._call_deactivate(run)
        self._replan()
        self._event(kind, name, reason + (f" -> {', '.join(stops)}" if stops else ""))

    def stop_all(self, *, reason: str = "stopped", quick: bool = True) -> None:
        """Stop every controller (quick stop of their axes by default)."""
        for run in list(self._active.values()):
            self._stop(run, quick=quick, kind="deactivated", reason=reason)

    def close(self) -> None:
        """Deactivate every controller (zero commands) and drop the fault listeners."""
        self.stop_all(reason="loop closed", quick=False)
        for dev, callback in self._listeners.items():
            remove = getattr(self._devices[dev], "remove_fault_listener", None)
            if callable(remove):
                try:
                    remove(callback)
                except ValueError:
                    pass
        self._listeners.clear()

    # -- bookkeeping ---------------------------------------------------------------------
    def _replan(self) -> None:
        plan: dict[tuple[str, str], Reader] = {}
        used: set[str] = set()
        for run in self._active.values():
            plan.update(run.readers)
            used |= run.decl.devices
        self._read_plan = plan
        self._polled = sorted(d for d in used if d not in self._listeners)

    def _event(self, kind: str, controller: str, detail: str) -> None:
        self.events.append(LoopEvent(self._iteration, kind, controller, detail))
        log.info("iteration %d: %s %s: %s", self._iteration, controller, kind, detail)
