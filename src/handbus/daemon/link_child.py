"""hand-daemon's MQTT link process: ``python -m handbus.daemon.link_child`` (started by
link_process.py, never by hand).

It runs the daemon's MqttLink (mqtt_link.py: the session, the stop-first receive path,
the bounded outgoing queues, JSON encoding) in a process of its own and talks to the
daemon over its stdin/stdout (link_wire.py). Its first message on stdin is the
configuration (the broker URL with the daemon's password: never in argv or the
environment). Logs go to stderr, which is the daemon's. It ends with the daemon
(PR_SET_PDEATHSIG), on ``("close",)`` (publishing offline first), or when stdin closes.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
import time

from handbus.daemon.api import topics
from handbus.daemon.command_replies import ok
from handbus.daemon.link_wire import FrameReader, frame
from handbus.daemon.mqtt_link import MqttLink, Request
from handbus.daemon.request_check import check_request
from handbus.mqtt_broker.serve import die_with_parent

log = logging.getLogger(__name__)

#: How often the link's counters go to the daemon when they changed (info's ``mqtt``);
#: requests carry them too, so a request's own count is never behind.
STATS_PERIOD_S = 0.2
#: Messages from the daemon handled per turn of the loop before paho gets one.
YIELD_EVERY = 16


class LinkChild:
    def __init__(self, out: asyncio.StreamWriter, stop_fd: int | None = None):
        self.out = out
        self.stop_fd = stop_fd
        self.link: MqttLink | None = None
        self.status: dict = {}
        self.info: dict | None = None         # the daemon's info snapshot, without mqtt/uptime_s
        self.started = time.time()            # the daemon's start (its config says)
        self.stats_base: dict = {}            # counters of the link processes before this one
        self.closed = asyncio.Event()
        self._sent_stats: dict | None = None

    def send(self, message: tuple) -> None:
        if not self.out.is_closing():
            self.out.write(frame(message))

    def _stats(self) -> dict:
        stats = dict(self.link.stats)
        self._sent_stats = stats
        return stats

    # -- MqttLink's callbacks ----------------------------------------------------------------
    def on_estop(self, request: Request) -> None:
        # inside paho's receive callback, before anything decodes the payload: the byte to the
        # daemon's control thread first, then the message (counters; the stop, if the byte failed)
        sent = False
        if self.stop_fd is not None:
            try:
                sent = os.write(self.stop_fd, b"!") == 1
            except OSError as exc:
                log.error("the e-stop's pipe to the daemon failed (%s): the stop goes the slow way", exc)
        self.send(("estop", self._stats(), sent))

    def on_request(self, request: Request) -> None:
        if self._answered_here(request):
            return
        self.send(("request", request.name, request.payload, request.response_topic, request.correlation_data,
                   request.retained, request.stopped, self._stats()))

    def _answered_here(self, request: Request) -> bool:
        """A request this process answers itself, so that it never reaches the daemon's
        process: one that fails the checks needing no rig (request_check.py), and ``info``,
        from the daemon's latest snapshot (pushed after every command, each status change
        and once a second). Estops, retained commands and Response Topics outside reply/
        go to the daemon, which acts on them and logs them."""
        if request.name == "estop" or request.retained or request.response_topic is None:
            return False
        if not topics.is_reply_topic(self.link.rig, request.response_topic):
            return False
        params, refusal = check_request(request.name, request.payload)
        if refusal is not None:
            self.link.reply(request, refusal)
            return True
        if request.name == "info" and self.info is not None:
            mqtt = {k: self.stats_base.get(k, 0) + v for k, v in self.link.stats.items()}
            self.link.reply(request, ok({**self.info, "mqtt": mqtt,
                                         "uptime_s": round(time.time() - self.started, 1)}))
            return True
        return False

    def status_for_link(self) -> dict:
        return {**self.status, "time": round(time.time(), 3)}

    # -- the daemon's messages ---------------------------------------------------------------
    def handle(self, message: tuple) -> None:
        kind = message[0]
        link = self.link
        if kind == "telemetry":
            link.publish_telemetry(message[1], message[2])
        elif kind == "reply":
            _, response_topic, correlation, name, payload = message
            link.reply(Request(name, b"", response_topic, correlation), payload)
        elif kind == "event":
            link.publish_event(message[1], message[2])
        elif kind == "info":
            self.info = message[1]
        elif kind == "status":
            self.status = message[1]
            link.status_changed()
        elif kind == "close":
            self.closed.set()
        else:
            log.error("link pipe: unknown message %r from the daemon", kind)

    async def report_stats(self) -> None:
        while True:
            await asyncio.sleep(STATS_PERIOD_S)
            if self.link is not None and self.link.stats != self._sent_stats:
                self.send(("stats", self._stats()))


async def _read_config(reader: asyncio.StreamReader, frames: FrameReader) -> tuple[dict, list[tuple]]:
    while True:
        data = await reader.read(65536)
        if not data:
            raise EOFError("stdin closed before the configuration came")
        messages = frames.feed(data)
        if messages:
            kind, config = messages[0][0], messages[0][1]
            if kind != "config":
                raise ValueError(f"the first message must be the configuration, not {kind!r}")
            return config, messages[1:]


async def run(stop_fd: int | None = None) -> int:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=2 ** 24)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin.buffer)
    transport, protocol = await loop.connect_write_pipe(asyncio.streams.FlowControlMixin, sys.stdout.buffer)
    out = asyncio.StreamWriter(transport, protocol, None, loop)
    frames = FrameReader()
    config, early = await _read_config(reader, frames)
    child = LinkChild(out, stop_fd)
    child.status = config.get("status", {})
    child.started = config.get("started", child.started)
    child.stats_base = config.get("stats_base", {})
    child.link = MqttLink(config["url"], config["rig"], on_request=child.on_request, status=child.status_for_link,
                          on_estop=child.on_estop, tls=config.get("tls"),
                          max_backoff_s=config.get("max_backoff_s", 5.0))
    child.link.start()
    stats = asyncio.create_task(child.report_stats())
    for message in early:
        child.handle(message)
    try:
        while not child.closed.is_set():
            data = await reader.read(65536)
            if not data:                  # the daemon is gone (or closed the pipe): end
                break
            for i, message in enumerate(frames.feed(data), 1):
                child.handle(message)
                if i % YIELD_EVERY == 0:
                    # A read can hold hundreds of telemetry messages, each JSON-encoded here:
                    # let paho read the socket between slices, or an estop waits behind them.
                    await asyncio.sleep(0)
    finally:
        stats.cancel()
        await child.link.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    # The same child preamble as handbus.mqtt_broker.serve's main and broker_child.py (flags,
    # logging to the daemon's stderr, ending with the parent), differing in what it runs; the
    # broker package knows nothing of the daemon, so they share only die_with_parent.
    p = argparse.ArgumentParser(prog="python -m handbus.daemon.link_child", description=__doc__.split("\n\n")[0])
    p.add_argument("--parent-pid", type=int, help="end with this process (set by hand-daemon)")
    p.add_argument("--stop-fd", type=int, help="the e-stop's pipe to the daemon's control thread (set by hand-daemon)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, stream=sys.stderr,
                        format="hand-daemon %(levelname)s %(name)s: %(message)s")
    die_with_parent(args.parent_pid)
    if args.stop_fd is not None:
        os.set_blocking(args.stop_fd, False)    # a full pipe (a stop already pending) never blocks paho
    try:
        return asyncio.run(run(args.stop_fd))
    except (EOFError, ValueError) as exc:
        print(f"hand-daemon link: {exc}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
