"""What a control loop reports: counters, work-time percentiles and an event log."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from handbus.controllers.runtime.ticker import percentiles_us


@dataclass(frozen=True)
class LoopEvent:
    iteration: int
    kind: str          # activated, deactivated, switched, fault_stop, controller_error
    controller: str
    detail: str


@dataclass
class LoopStats:
    period_s: float
    iterations: int = 0
    # An overrun: the iteration's own work (read, update, write) took longer than the
    # period, so the next tick could not come on time (free-running), or the host could not
    # keep this rate on a real bus (lock-step, where wall time is otherwise free).
    overruns: int = 0
    fault_stops: int = 0
    controller_errors: int = 0
    commands_not_queued: int = 0   # a device said False: its frame did not go out now
    work_s: deque = field(default_factory=lambda: deque(maxlen=10_000))
    ticker: dict = field(default_factory=dict)

    def record_work(self, seconds: float) -> None:
        self.iterations += 1
        self.work_s.append(seconds)
        if seconds > self.period_s:
            self.overruns += 1

    def as_dict(self) -> dict:
        return {"period_s": self.period_s, "iterations": self.iterations, "overruns": self.overruns,
                "fault_stops": self.fault_stops, "controller_errors": self.controller_errors,
                "commands_not_queued": self.commands_not_queued,
                **percentiles_us(self.work_s, prefix="work"), "ticker": dict(self.ticker)}
