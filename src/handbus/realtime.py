"""Real-time scheduling for the stack's timed threads: hand-daemon's control thread and
hand-sim's simulation thread.

``HANDBUS_RT_PRIORITY=N`` (deploy/systemd sets it) asks for SCHED_FIFO priority N on those
threads only. Why the emulator too: it stands in for the drives' and sensors' own
microcontrollers, which answer a SYNC within microseconds whatever the host does. On a
shared machine a Python emulator at normal priority answers late whenever another process
holds the CPU, and a controller clocked by the wall then acts on a world that runs behind
it (docs/design-decisions.md, "The hand through a free-running daemon").

Refused (no root, no CAP_SYS_NICE): a warning, and the thread runs at normal priority.

``HANDBUS_RT_CPUS=LIST`` (e.g. ``1`` or ``2-3``) pins the same threads to those CPUs. It
is for a machine with a core reserved for them (the kernel's ``isolcpus=``, or systemd's
``CPUAffinity=`` keeping everything else off it): there nothing but the timed threads runs
on that core, so a busy network, broker or recorder on the other cores cannot delay a tick
(docs/design-decisions.md, "The control loop under a flood"). Pinning alone, without the
rest kept off, only narrows where the thread may run.
"""

from __future__ import annotations

import logging
import os

__all__ = ["CPUS_ENV", "ENV", "enter_fifo", "env_cpus", "env_priority", "parse_cpus", "pin_main_thread", "pin_thread",
           "release_child", "as_ordinary_thread"]

log = logging.getLogger(__name__)

ENV = "HANDBUS_RT_PRIORITY"
CPUS_ENV = "HANDBUS_RT_CPUS"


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


def parse_cpus(text: str) -> frozenset[int]:
    """``"1"``, ``"0,2"``, ``"2-3"`` -> the CPU numbers; ValueError saying what to write."""
    cpus: set[int] = set()
    for part in text.replace(" ", "").split(","):
        first, dash, last = part.partition("-")
        if not first.isdigit() or (dash and not last.isdigit()):
            raise ValueError(f"{text!r}: write CPU numbers and ranges, e.g. 1 or 0,2 or 2-3")
        low, high = int(first), int(last) if dash else int(first)
        if high < low:
            raise ValueError(f"{text!r}: the range {part} runs backwards")
        cpus.update(range(low, high + 1))
    return frozenset(cpus)


def env_cpus() -> frozenset[int] | None:
    """HANDBUS_RT_CPUS as a set of this machine's CPUs, or None (unset, or none of them here:
    a warning, not a refusal to start)."""
    value = os.environ.get(CPUS_ENV, "").strip()
    if not value:
        return None
    try:
        cpus = parse_cpus(value)
    except ValueError as exc:
        log.warning("%s ignored: %s", CPUS_ENV, exc)
        return None
    present = cpus & set(range(os.cpu_count() or 1))
    if not present:
        log.warning("%s=%r ignored: this machine has CPUs 0-%d", CPUS_ENV, value, (os.cpu_count() or 1) - 1)
        return None
    return frozenset(present)


def pin_thread(cpus: frozenset[int] | None, what: str) -> bool:
    """Pin the calling thread (only; threads it starts later inherit it) to ``cpus``; None
    does nothing. True when it took effect; refused, logged as a warning."""
    if cpus is None:
        return False
    try:
        os.sched_setaffinity(0, cpus)
    except (OSError, AttributeError) as exc:
        log.warning("%s is not pinned to CPUs %s (%s)", what, sorted(cpus), exc)
        return False
    log.info("%s runs on CPU(s) %s", what, ",".join(map(str, sorted(cpus))))
    return True


#: Where the process was started, once its main thread was pinned (pin_main_thread): where
#: the processes it starts go (release_child), never onto the reserved core.
_launch_cpus: frozenset[int] | None = None


def pin_main_thread(cpus: frozenset[int] | None, what: str) -> bool:
    """``pin_thread`` for the thread that starts the process's children: they are put back
    on the CPUs the process was started on by ``release_child``."""
    global _launch_cpus
    before = frozenset(os.sched_getaffinity(0))
    if not pin_thread(cpus, what):
        return False
    _launch_cpus = before
    return True


def release_child(pid: int) -> None:
    """A child just started by a pinned main thread: back to the CPUs the process was
    started on (it inherited the reserved core). Nothing when nothing was pinned."""
    if _launch_cpus is None:
        return
    try:
        os.sched_setaffinity(pid, _launch_cpus)
    except OSError as exc:          # it exited already, or the kernel refused: it stays pinned
        log.warning("child %d stays on the reserved CPUs (%s)", pid, exc)


def as_ordinary_thread() -> None:
    """The calling thread back to normal scheduling and, when the main thread was pinned, to
    the CPUs the process was started on. For a helper thread that a timed thread starts (a
    recorder's writer, the live view's publisher): threads inherit their creator's SCHED_FIFO
    and affinity, and a writer at the control thread's priority on its core would delay the
    loop's ticks for as long as it writes. Refused or not available: it stays as it is."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if _launch_cpus is not None:
            os.sched_setaffinity(0, _launch_cpus)
    except (OSError, AttributeError) as exc:
        log.warning("a helper thread keeps its real-time scheduling (%s)", exc)
