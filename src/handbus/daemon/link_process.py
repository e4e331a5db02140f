"""The daemon's MQTT link in a process of its own (link_child.py), with MqttLink's face.

Why a process: the link's work is Python (paho parses every packet, JSON encodes every
reply and telemetry message), and under a client's 2,000 commands/s it kept the main
thread busy enough that the control thread, sharing the interpreter's lock with it, woke
1-2 ms late for its ticks (docs/design-decisions.md, "The control loop under a flood").
In its own process the link has its own interpreter; the daemon's main thread only moves
pickled tuples through a pipe (link_wire.py).

What stays the same for the daemon (daemon.py, lifecycle.py): ``start()``,
``reply(request, payload)``, ``publish_telemetry``, ``publish_event``,
``status_changed()`` (the snapshot goes to the child, which publishes it on every change
and reconnect), ``stats`` (the child's counters, which come with every request and every
0.2 s, carried over when a child is started again: a crash may lose its last 0.2 s), ``url``, ``await close()``. None of them blocks: a message for the child is
written to the pipe's buffer, or kept (bounded) while the child starts.

Stop first: from paho's receive callback, before anything decodes the payload, the child
writes one byte to a pipe of the e-stop's own (``StopPipe``), which the *control thread*
reads: its quick stop does not wait for the daemon's main thread, nor for the messages
queued in the main pipe. The child's ``("estop", ...)`` message follows on the main pipe (the
counters, and the stop itself should the byte not have gone: then ``on_estop`` is called for
it before the other messages of the same read).

The child answers two kinds of request itself (link_child.py): those failing the checks
that need no rig (request_check.py), and ``info``, from the snapshot ``push_info`` sends
after every command and status change. Everything else, estops, retained commands and
Response Topics outside reply/ included, comes to the daemon, which checks it again.

If the child dies while the daemon runs (a bug, the OOM killer), the daemon starts it
again (backoff 0.5 s doubling to 5 s, each attempt logged); meanwhile the daemon is
without MQTT, as when the broker is away, and the drives' own heartbeat watch and the
daemon's safe stop are unchanged.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import sys
from typing import Callable

from handbus.daemon.link_wire import FrameReader, frame
from handbus.daemon.mqtt_link import BrokerUrl, Request, TlsOptions
from handbus.realtime import release_child

log = logging.getLogger(__name__)

#: Messages kept for the child while it (re)starts; the oldest go beyond this.
PENDING_CAP = 20_000
MIN_RESTART_S, MAX_RESTART_S = 0.5, 5.0


class StopPipe:
    """The e-stop's own pipe from the link process, read on the control thread's loop.

    ``open()`` (main thread, before each child starts) makes the pipe, has the control
    thread watch its read end and returns the write end for the child. Each byte read calls
    ``on_stop()`` there; the end of file (the child gone) closes it."""

    def __init__(self, call_soon: Callable[..., None], on_stop: Callable[[], None]):
        self._call_soon = call_soon       # ControlThread.call_soon
        self._on_stop = on_stop
        self.watched: set[int] = set()    # read ends the control thread watches now

    def open(self) -> int | None:
        """The write end for the child, or None when the control thread is not running (the
        stop then goes through the main pipe)."""
        read_fd, write_fd = os.pipe()
        os.set_blocking(read_fd, False)
        try:
            self._call_soon(self._watch, read_fd)
        except RuntimeError:
            os.close(read_fd)
            os.close(write_fd)
            return None
        return write_fd

    def drain(self) -> None:
        """Control thread: read the pipe now (the estop's answer calls it first: the byte was
        written before the message that asks for the answer, so its stop goes first)."""
        for fd in list(self.watched):
            self._readable(fd)

    def _watch(self, fd: int) -> None:
        asyncio.get_running_loop().add_reader(fd, self._readable, fd)
        self.watched.add(fd)

    def _readable(self, fd: int) -> None:
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            asyncio.get_running_loop().remove_reader(fd)
            os.close(fd)
            self.watched.discard(fd)
            return
        self._on_stop()


class LinkProcess:
    def __init__(self, url: BrokerUrl, rig: str, *, on_request: Callable[[Request], None],
                 status: Callable[[], dict], on_estop: Callable[[Request], None] | None = None,
                 tls: TlsOptions | None = None, max_backoff_s: float = 5.0, verbose: int = 0,
                 stop_pipe: StopPipe | None = None, started: float | None = None):
        self.url = url
        self.rig = rig
        self._on_request = on_request
        self._on_estop = on_estop
        self._status = status
        self._config = {"url": url, "rig": rig, "tls": tls, "max_backoff_s": max_backoff_s,
                        **({"started": started} if started is not None else {})}
        self._info: dict | None = None     # the latest snapshot, for a child that (re)starts
        self.verbose = verbose
        self._stop_pipe = stop_pipe
        self.stats: dict = {"connects": 0, "disconnects": 0, "published": 0, "requests": 0,
                            "telemetry_dropped": 0, "events_dropped": 0, "replies_dropped": 0, "ignored": 0,
                            "replies_refused": 0, "estops": 0, "retained": 0}
        self._base = dict.fromkeys(self.stats, 0)      # counters of children that ended
        self._last_child: dict = {}
        self._proc: asyncio.subprocess.Process | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._pending: collections.deque[bytes] = collections.deque(maxlen=PENDING_CAP)
        self._out = bytearray()            # frames for the child, written once per loop turn
        self._flush_armed = False
        self._task: asyncio.Task | None = None
        self._closing = False
        self.restarts = 0

    # -- what the daemon calls (never blocks) -------------------------------------------------
    def _send(self, message: tuple) -> None:
        data = frame(message)
        writer = self._writer
        if writer is None or writer.is_closing():
            self._pending.append(data)
            return
        # One pipe write per turn of the main loop for everything sent in it (a burst of
        # telemetry and replies), not one system call per message.
        self._out += data
        if not self._flush_armed:
            self._flush_armed = True
            asyncio.get_running_loop().call_soon(self._flush)

    def _flush(self) -> None:
        self._flush_armed = False
        writer, data = self._writer, bytes(self._out)
        self._out.clear()
        if not data:
            return
        if writer is not None and not writer.is_closing():
            writer.write(data)
        else:
            self._pending.append(data)

    def publish_telemetry(self, device: str, message: dict) -> None:
        self._send(("telemetry", device, message))

    def publish_event(self, kind: str, message: dict) -> None:
        self._send(("event", kind, message))

    def reply(self, request: Request, payload: dict) -> None:
        if not request.response_topic:
            return   # the contract asks for a Response Topic; without one nobody listens
        self._send(("reply", request.response_topic, request.correlation_data, request.name, payload))

    def status_changed(self) -> None:
        self._send(("status", self._status()))

    def push_info(self, snapshot: dict) -> None:
        """The daemon's info snapshot: the child answers info from it (link_child.py)."""
        self._info = snapshot
        self._send(("info", snapshot))

    # -- the child ---------------------------------------------------------------------------
    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="mqtt-link-process")

    def _argv(self, stop_fd: int | None) -> list[str]:
        return [sys.executable, "-m", "handbus.daemon.link_child", "--parent-pid", str(os.getpid()),
                *(["--stop-fd", str(stop_fd)] if stop_fd is not None else []), *(["-v"] * self.verbose)]

    async def _run(self) -> None:
        delay = MIN_RESTART_S
        while not self._closing:
            try:
                code = await self._serve_child()
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("the MQTT link process failed")
                code = None
            if self._closing:
                break
            self.restarts += 1
            log.error("the MQTT link process ended (exit status %s); starting it again in %.1f s (restart %d)",
                      code, delay, self.restarts)
            await asyncio.sleep(delay)
            delay = min(2 * delay, MAX_RESTART_S)

    async def _serve_child(self) -> int | None:
        stop_fd = self._stop_pipe.open() if self._stop_pipe is not None else None
        try:
            proc = await asyncio.create_subprocess_exec(
                *self._argv(stop_fd), stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
                pass_fds=() if stop_fd is None else (stop_fd,),
                start_new_session=True)   # Ctrl-C reaches the daemon, which closes the link itself
        finally:
            if stop_fd is not None:
                os.close(stop_fd)         # the child's now: its end of file tells the control thread
        release_child(proc.pid)     # off the reserved core (realtime.py)
        self._proc = proc
        proc.stdin.write(frame(("config", {**self._config, "status": self._status(), "stats_base": dict(self._base)})))
        if self._info is not None:
            proc.stdin.write(frame(("info", self._info)))
        while self._pending:
            proc.stdin.write(self._pending.popleft())
        self._writer = proc.stdin
        log.info("MQTT link process pid %d for %s", proc.pid, self.url.redacted())
        frames = FrameReader()
        try:
            while data := await proc.stdout.read(65536):
                self._dispatch(frames.feed(data))
        finally:
            self._writer = None
            self._base = {k: self._base[k] + self._last_child.get(k, 0) for k in self._base}
            self._last_child = {}
        return await proc.wait()

    def _dispatch(self, messages: list[tuple]) -> None:
        # The e-stops of this read first, then everything in order.
        stop_failed = False
        for message in messages:
            if message[0] == "estop":
                self._take_stats(message[1])
                if self._on_estop is not None and not message[2]:     # the stop pipe did not carry it
                    try:
                        self._on_estop(Request("estop", b"", None, None))
                    except Exception:
                        stop_failed = True
                        log.exception("on_estop failed; the request handler stops the rig instead")
        for message in messages:
            kind = message[0]
            if kind == "request":
                _, name, payload, response_topic, correlation, retained, stopped, stats = message
                self._take_stats(stats)
                stopped = stopped and not stop_failed and self._on_estop is not None
                try:
                    self._on_request(Request(name, payload, response_topic, correlation, retained, stopped))
                except Exception:
                    log.exception("request handler failed for %s", str(name)[:64])
            elif kind == "stats":
                self._take_stats(message[1])
            elif kind != "estop":
                log.error("link pipe: unknown message %r from the link process", kind)

    def _take_stats(self, child: dict) -> None:
        self._last_child = child
        for k in self.stats:
            self.stats[k] = self._base[k] + child.get(k, 0)

    async def close(self, timeout_s: float = 2.0) -> None:
        """The child publishes offline and disconnects, then ends (killed after ``timeout_s``
        more)."""
        self._closing = True
        proc = self._proc
        if proc is not None and proc.returncode is None:
            try:
                proc.stdin.write(frame(("close",)))
                await asyncio.wait_for(proc.stdin.drain(), timeout_s)
            except (ConnectionError, asyncio.TimeoutError, RuntimeError):
                pass
            try:
                await asyncio.wait_for(proc.wait(), timeout_s + 2.0)
            except asyncio.TimeoutError:
                log.warning("the MQTT link process (pid %d) did not end: killing it", proc.pid)
                proc.kill()
                await proc.wait()
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
