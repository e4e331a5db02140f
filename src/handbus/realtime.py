"""Real-time scheduling for the stack's timed threads: hand-daemon's control thread and
hand-sim's simulation thread.

``HANDBUS_RT_PRIORITY=N`` (deploy/systemd sets it) asks for SCHED_FIFO priority N on those
threads only. Why the emulator too: it stands in for the drives' and sensors' own
microcontrollers, which answer a SYNC within microseconds whatever the host does. On a
shared machine a Python emulator at normal priority answers late whenever another process
holds the CPU, and a controller clocked by the wall then acts on a world that runs behind
it (docs/design-decisions.md, "The hand through a free-running daemon").

Refused (no root, no CAP_SYS_NICE): a warning, and the thread runs at normal priority.
"""

from __future__ import annotations

import logging
import os

__all__ = ["ENV", "env_priority", "enter_fifo"]

log = logging.getLogger(__name__)

ENV = "HANDBUS_RT_PRIORITY"


def env_priority() -> int | None:
    """HANDBUS_RT_PRIORITY as a SCHED_FIFO priority 1..99, or None (unset or not one)."""
    value = os.environ.get(ENV, "").strip()
    if not value:
        return None
    try:
        priority = int(value)
    except ValueError:
        priority = 0
    if not 1 <= priority <= 99:     # a warning, not a refusal to start: it runs, only less on time
        log.warning("%s=%r ignored: give a SCHED_FIFO priority 1..99", ENV, value)
        return None
    return priority


def enter_fifo(priority: int | None, what: str) -> bool:
    """Put the calling thread (only; threads it starts later inherit it) under SCHED_FIFO at
    ``priority``; None does nothing. True when it took effect; refused, logged as a warning."""
    if priority is None:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        log.warning("%s stays at normal priority: SCHED_FIFO %d refused (%s); run with CAP_SYS_NICE for it",
                    what, priority, exc)
        return False
    log.info("%s runs under SCHED_FIFO priority %d", what, priority)
    return True
