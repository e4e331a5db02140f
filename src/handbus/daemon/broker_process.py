"""The daemon's embedded broker in a child process (handbus.mqtt_broker.serve).

Why a process and not a task on the daemon's event loop, nor a thread: a broker routing a
flood spends all of a core in Python. On the daemon's loop it starved the 500 Hz control
loop to 11-28 Hz (issue 12); in a thread it would hold the GIL the control thread needs
every 2 ms. In its own process it has its own core and its own GIL, and the daemon sees
only the messages addressed to it (its own commands), which its MQTT link receives on the
main thread, away from the control thread (service/control_thread.py).

The child is handbus.daemon.broker_child: the security set-up of embedded_setup.py (local
operator credential, default rules or the given files, the daemon's own fixed account), with
the daemon's password for this run passed on its stdin (``daemon``, a Credential).

Same face as EmbeddedBroker for the daemon: ``await start()`` (returns once it listens;
RuntimeError with the child's message when it cannot), ``port``, ``await stop()``. The
child dies with the daemon (PR_SET_PDEATHSIG) and its stderr goes to the daemon's log.
If it dies while the daemon runs, the MQTT link reconnects in vain: ``exited`` is set and
the daemon stops with a non-zero exit code so the service manager restarts both.
"""

from __future__ import annotations

import asyncio
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from handbus.daemon.child_stop import terminate_child
from handbus.realtime import release_child

if TYPE_CHECKING:
    from handbus.daemon.credentials import Credential

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 30.0


class BrokerProcess:
    def __init__(self, daemon: "Credential", port: int = 1883, *, password_file: Path | None = None,
                 acl_file: Path | None = None, verbose: int = 0):
        self.daemon = daemon
        self.host, self.requested_port = "127.0.0.1", port
        self.password_file, self.acl_file = password_file, acl_file
        self.verbose = verbose
        self.proc: asyncio.subprocess.Process | None = None
        self._port: int | None = None
        self._stderr: asyncio.Task | None = None
        self._last_lines: list[str] = []
        self.exited = asyncio.Event()

    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("the broker has no port until 'await broker.start()'")
        return self._port

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _argv(self) -> list[str]:
        argv = [sys.executable, "-m", "handbus.daemon.broker_child",
                "--port", str(self.requested_port), "--parent-pid", str(os.getpid())]
        if self.password_file is not None:
            argv += ["--password-file", str(self.password_file)]
        if self.acl_file is not None:
            argv += ["--acl-file", str(self.acl_file)]
        return argv + ["-v"] * self.verbose

    async def start(self) -> "BrokerProcess":
        self.proc = await asyncio.create_subprocess_exec(
            *self._argv(), stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            start_new_session=True)     # Ctrl-C reaches the daemon, which stops the broker last
        release_child(self.proc.pid)     # off the reserved core (realtime.py)
        self.proc.stdin.write(self.daemon.password.encode() + b"\n")   # never in argv or the environment
        await self.proc.stdin.drain()
        self.proc.stdin.close()
        self._stderr = asyncio.create_task(self._log_stderr())
        try:
            line = await asyncio.wait_for(self.proc.stdout.readline(), READY_TIMEOUT_S)
        except asyncio.TimeoutError:
            await self.stop()
            raise RuntimeError(f"embedded broker: not listening within {READY_TIMEOUT_S:g} s") from None
        word, _, port = line.decode(errors="replace").strip().partition(" ")
        if word != "ready" or not port.isdigit():
            code = await self.proc.wait()
            await asyncio.wait({self._stderr}, timeout=2.0)
            why = "; ".join(self._last_lines) or f"exit status {code}"
            raise RuntimeError(f"embedded broker: {why.removeprefix('hand-daemon broker: ')}")
        self._port = int(port)
        asyncio.create_task(self._watch())
        log.info("embedded broker pid %d on %s:%d", self.proc.pid, self.host, self._port)
        return self

    async def _log_stderr(self) -> None:
        while line := await self.proc.stderr.readline():
            text = line.decode(errors="replace").rstrip()
            self._last_lines = (self._last_lines + [text])[-5:]
            log.warning("%s", text) if " INFO " not in text and " DEBUG " not in text else log.info("%s", text)

    async def _watch(self) -> None:
        code = await self.proc.wait()
        self.exited.set()
        if not self._stopping:
            log.error("the embedded broker (pid %d) exited unexpectedly (return code %s)", self.proc.pid, code)

    _stopping = False

    async def stop(self, timeout_s: float = 5.0) -> None:
        self._stopping = True
        proc = self.proc
        if proc is None:
            return
        await terminate_child(proc, "embedded broker", timeout_s)
        if self._stderr is not None:
            await asyncio.wait({self._stderr}, timeout=2.0)
