"""--sim: the emulated rig as a `hand-sim` child process, behind the same drivers.

The child runs the rig file's nodes on udp_multicast on a private port (free, chosen here,
so two daemons or a test run never share a bus) with the free-running clock: its physics
paces itself to wall time, as hardware would, and the daemon talks to it over a real socket
exactly as to hardware. The child's output goes to the daemon's log. ``stop()`` sends
SIGTERM and, if it does not end in time, SIGKILL; the child is also asked to die with the
daemon (PR_SET_PDEATHSIG) so a daemon killed with -9 leaves no emulator behind.

A child that exits while starting (a rig file it rejects) ends ``start()`` at once with
SimChildExited: its exit status and its stderr. ``start()`` may be called again after the
child died (the daemon restarts a killed emulator, service/sim_recovery.py): same port,
same control socket.

The child also serves its control socket (handbus.firmware_sim.control_socket; a Unix socket in a
private temporary directory): ``await control({"op": "ft_load", ...})`` puts a known test
load on an emulated F/T sensor, how the daemon's ``sim_load`` command calibrates over MQTT.
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
from collections import deque
from pathlib import Path

from handbus.bus.config import free_udp_port
from handbus.daemon.child_stop import terminate_child
from handbus.realtime import CPUS_ENV, release_child

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
#: Host-side communication timers on the emulated rig: the emulator is a Python process on
#: a possibly shared machine, not real-time hardware, and a 0.5 s heartbeat timeout trips on
#: a scheduling stall there. Both timers are the host's (it writes the producer heartbeat and
#: the drive watchdog over SDO at bring-up), so the relaxed values stay consistent.
SIM_HEARTBEAT_TIMEOUT_S = 2.0
SIM_WATCHDOG_MS = 2000


def relaxed_timers(spec):
    """``spec`` with heartbeat timeouts and drive watchdogs of at least the SIM_ values."""
    return spec.with_comm_timeouts(heartbeat_timeout_s=SIM_HEARTBEAT_TIMEOUT_S, watchdog_ms=SIM_WATCHDOG_MS)


def _die_with_parent() -> None:   # runs in the child between fork and exec
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:
        pass


class SimControlError(Exception):
    """The child refused a control request or could not be reached; the message says why."""


def describe_exit(code: int | None) -> str:
    """``exit status 2`` or ``killed by SIGKILL``: how a child ended, for a person."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _sim_environment() -> dict[str, str]:
    """hand-sim's environment: the daemon's, HANDBUS_RT_PRIORITY included (it answers SYNCs
    for microcontrollers), but not the core reserved for the loop (HANDBUS_RT_CPUS). Sharing
    it was measured: one priority below the control thread, the loop starved the emulator
    into heartbeat faults under a flood (docs/design-decisions.md)."""
    return {k: v for k, v in os.environ.items() if k != CPUS_ENV}


class SimChildExited(RuntimeError):
    """The hand-sim child exited; ``code`` is its return code, ``stderr`` its last words."""

    def __init__(self, code: int | None, stderr: str = ""):
        self.code, self.stderr = code, stderr
        super().__init__(f"hand-sim exited during start-up ({describe_exit(code)})"
                         + (f": {stderr}" if stderr else " without a message on stderr"))


#: The clocks the child can run (hand-daemon --sim-clock): its own time, or stepped by the daemon.
SIM_CLOCKS = ("free-running", "lock-step")


class SimChild:
    def __init__(self, rig_path: Path, *, port: int | None = None, ready_timeout_s: float = 60.0,
                 clock: str = "free-running"):
        if clock not in SIM_CLOCKS:
            raise ValueError(f"clock must be one of {', '.join(SIM_CLOCKS)}, got {clock!r}")
        self.rig_path = Path(rig_path)
        self.clock = clock
        self.port = port or free_udp_port()
        self.ready_timeout_s = ready_timeout_s
        self._control_dir = Path(tempfile.mkdtemp(prefix="hand-sim-"))   # 0700: only this user
        self.control_socket = self._control_dir / "control.sock"
        self.proc: asyncio.subprocess.Process | None = None
        self.starts = 0                    # how many times a child was started (restarts: starts - 1)
        self._drain: list[asyncio.Task] = []
        self._stderr_tail: deque[str] = deque(maxlen=40)

    @property
    def bus_overrides(self) -> dict:
        """What the daemon's rig spec must use to reach the child."""
        return {"interface": "udp_multicast", "options": {"port": self.port}}

    async def start(self) -> None:
        """Start the child and return once it printed ``ready``. If it exits first (a rig
        file it rejects, a model it cannot load), SimChildExited at once with its exit
        status and the tail of what it wrote to stderr; RuntimeError if it is still not
        ready after ``ready_timeout_s``."""
        self._stderr_tail.clear()
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(self.rig_path),
            "--interface", "udp_multicast", "--port", str(self.port), "--clock", self.clock,
            "--control-socket", str(self.control_socket),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, preexec_fn=_die_with_parent,
            start_new_session=True,   # a Ctrl-C to the terminal reaches the daemon only; it stops the child
            env=_sim_environment())
        release_child(self.proc.pid)     # off the reserved core (realtime.py)
        self.starts += 1
        log.info("hand-sim pid %d on udp_multicast port %d (free-running)", self.proc.pid, self.port)
        # stderr is read from the start: its lines are the reason when the child gives up, and
        # a child that writes a lot there must never block on a full pipe while we wait for ready.
        self._drain = [asyncio.create_task(self._log_lines(self.proc.stderr, logging.WARNING, self._stderr_tail))]
        try:
            await asyncio.wait_for(self._wait_ready(), self.ready_timeout_s)
        except SimChildExited:
            await self.stop()
            raise
        except BaseException as exc:
            await self.stop()
            if isinstance(exc, asyncio.CancelledError):
                raise
            tail = self.stderr_tail()
            raise RuntimeError(f"hand-sim did not get ready within {self.ready_timeout_s:g} s"
                               + (f": {tail}" if tail else "")) from None
        self._drain.append(asyncio.create_task(self._log_lines(self.proc.stdout, logging.DEBUG)))

    async def _wait_ready(self) -> None:
        while True:
            line = await self.proc.stdout.readline()
            if not line:               # stdout closed: the child is gone (or going)
                code = await self.proc.wait()
                await asyncio.wait(self._drain, timeout=2.0)      # its last stderr lines
                raise SimChildExited(code, self.stderr_tail())
            text = line.decode(errors="replace").strip()
            log.info("hand-sim: %s", text)
            if text == "ready":
                return

    def stderr_tail(self) -> str:
        """The child's last stderr lines (its reason for exiting, when it gave one)."""
        return "\n".join(self._stderr_tail).strip()[-2000:]

    async def wait_exit(self) -> int:
        """Wait until the running child exits; its return code (negative: killed by that signal)."""
        return await self.proc.wait()

    @staticmethod
    async def _log_lines(stream, level: int, keep: deque | None = None) -> None:
        while line := await stream.readline():
            text = line.decode(errors="replace").rstrip()
            log.log(level, "hand-sim: %s", text)
            if keep is not None:
                keep.append(text)

    async def control(self, request: dict, *, timeout_s: float = 15.0) -> dict:
        """One request on the child's control socket (handbus.firmware_sim.control_socket); its reply
        without ``ok``, or SimControlError with the child's message."""
        if not self.alive:
            raise SimControlError("the hand-sim child is not running (see the daemon's log)")
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_unix_connection(str(self.control_socket)), timeout_s)
        except (OSError, asyncio.TimeoutError) as exc:
            raise SimControlError(f"cannot reach hand-sim's control socket {self.control_socket}: {exc}") from None
        try:
            writer.write(json.dumps(request).encode() + b"\n")
            await writer.drain()
            line = await asyncio.wait_for(reader.readline(), timeout_s)
        except (OSError, asyncio.TimeoutError) as exc:
            raise SimControlError(f"hand-sim's control socket did not answer {request.get('op')!r} "
                                  f"within {timeout_s:g} s: {exc or 'timeout'}") from None
        finally:
            writer.close()
        try:
            reply = json.loads(line)
        except ValueError:
            raise SimControlError(f"hand-sim's control socket answered {line[:200]!r}, not JSON") from None
        if not reply.get("ok"):
            raise SimControlError(str(reply.get("error", "refused without a reason")))
        reply.pop("ok")
        return reply

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.returncode is None

    async def stop(self, timeout_s: float = 5.0) -> int | None:
        """End the child (SIGTERM, then SIGKILL after ``timeout_s``); its return code. The
        control socket's directory stays for a restart: ``close()`` removes it."""
        proc = self.proc
        if proc is None:
            return None
        await terminate_child(proc, "hand-sim", timeout_s)
        for task in self._drain:
            task.cancel()
        await asyncio.gather(*self._drain, return_exceptions=True)
        self._drain = []
        return proc.returncode

    async def close(self) -> int | None:
        """``stop()`` and remove the control socket's directory: the child is gone for good."""
        try:
            return await self.stop()
        finally:
            shutil.rmtree(self._control_dir, ignore_errors=True)
