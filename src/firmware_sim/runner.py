"""NodeHost: runs emulated nodes and their world against a python-can bus.

The simulation thread owns the world and every node (so node code is single-threaded)
and runs the clock's loop. Where the bus has a pollable file descriptor (socketcan,
udp_multicast) that thread also reads the bus itself, select() then drain: no thread
hand-off per frame, which is what bounds the lock-step cycle time. Elsewhere (virtual,
slcan) a receiver thread moves frames into ``inbox``. Frames leave through the fault
injector; on udp_multicast the bus hands our own frames back, and those echoes are dropped.
"""

from __future__ import annotations

import collections
import errno
import logging
import queue
import select
import threading
import time
from collections import Counter
from typing import Iterable

import can

from handbus.protocol.cob_id import SYNC_ID
from handbus.protocol.nmt import decode_sync

log = logging.getLogger(__name__)


def _pollable_fd(bus: can.BusABC) -> int | None:
    """A file descriptor select() can wait on, for the interfaces whose recv(0) is cheap."""
    if type(bus).__name__ not in ("SocketcanBus", "UdpMulticastBus"):
        return None
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


class EchoFilter:
    """Drops frames this process sent when the interface loops them back (udp_multicast).

    CAN gives every identifier one sender, so a frame whose (id, data) we sent and have not
    yet seen back is our own echo: a multiset of pending sends decides exactly, without
    relying on timestamps (python-can replaces them with the receive time).
    """

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._pending: Counter[tuple[int, bytes]] = Counter()
        self._lock = threading.Lock()
        self.dropped = 0

    def sent(self, arbitration_id: int, data: bytes) -> None:
        if self.enabled:
            with self._lock:
                self._pending[(arbitration_id, data)] += 1

    def is_echo(self, msg: can.Message) -> bool:
        if not self.enabled:
            return False
        key = (msg.arbitration_id, bytes(msg.data))
        with self._lock:
            if self._pending.get(key, 0) > 0:
                self._pending[key] -= 1
                if not self._pending[key]:
                    del self._pending[key]
                self.dropped += 1
                return True
        return False


class PassThroughFaults:
    """Used when no fault injector is attached: every frame goes through unchanged."""

    def egress(self, arbitration_id, data, now):
        return [(arbitration_id, data)]

    def ingress(self, msg, now):
        return msg

    def due(self, now):
        return []

    def due_ingress(self, now):
        return []


class NodeHost:
    def __init__(self, bus: can.BusABC, world, nodes: Iterable, clock, *, faults=None,
                 drop_own_echoes: bool | None = None):
        self.bus = bus
        self.world = world
        self.nodes = list(nodes)
        self.clock = clock
        self.faults = faults if faults is not None else PassThroughFaults()
        if drop_own_echoes is None:
            drop_own_echoes = type(bus).__name__ == "UdpMulticastBus"
        self.echoes = EchoFilter(drop_own_echoes)
        self.inbox: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._fd = _pollable_fd(bus)
        self._ready: collections.deque[can.Message] = collections.deque()
        self.frames_in = 0
        self.frames_out = 0
        self.tx_errors = 0
        self.node_errors = 0
        self._routes: dict[int, list] = {}
        for node in self.nodes:
            node.attach(self._transmitter(node), world)
            for arb_id in node.rx_ids():
                self._routes.setdefault(arb_id, []).append(node)
            if world is not None:
                world.add_pre_step(node.pre_step)
        self._sync_order = sorted(self.nodes, key=lambda n: n.sync_order)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- bus side -----------------------------------------------------------------------
    def _transmitter(self, node):
        def transmit(arbitration_id: int, data: bytes) -> None:
            for arb, payload in self.faults.egress(arbitration_id, bytes(data), time.monotonic()):
                self._send(arb, payload)
        return transmit

    def _send(self, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        self.echoes.sent(arbitration_id, bytes(data))
        for attempt in range(50):
            try:
                self.bus.send(msg)
                self.frames_out += 1
                return
            except can.CanOperationError as exc:
                # A full socketcan tx queue (ENOBUFS) drains in microseconds: retry briefly.
                if getattr(exc, "error_code", None) == errno.ENOBUFS or "No buffer space" in str(exc):
                    time.sleep(0.0002)
                    continue
                break
            except OSError:
                break
        self.tx_errors += 1
        self.echoes.is_echo(msg)  # it was never sent: forget it

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except (can.CanError, OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                log.warning("receive error: %s", exc)
                time.sleep(0.01)
                continue
            if msg is None or self.echoes.is_echo(msg):
                continue
            self.inbox.put(msg)

    def next_frame(self, timeout: float) -> can.Message | None:
        """The next received frame (own echoes dropped), waiting at most ``timeout`` s."""
        if self._fd is None:
            try:
                return self.inbox.get(timeout=timeout)
            except queue.Empty:
                return None
        if not self._ready:
            try:
                readable, _, _ = select.select([self._fd], [], [], max(0.0, timeout))
            except (OSError, ValueError):
                return None
            if readable:
                self._drain()
        return self._ready.popleft() if self._ready else None

    def _drain(self) -> None:
        for _ in range(512):
            try:
                msg = self.bus.recv(0)
            except (can.CanError, OSError, ValueError) as exc:
                log.warning("receive error: %s", exc)
                return
            if msg is None:
                return
            if not self.echoes.is_echo(msg):
                self._ready.append(msg)

    # -- called by the clock on the simulation thread ----------------------------------
    def deliver(self, msg: can.Message) -> None:
        now = time.monotonic()
        msg = self.faults.ingress(msg, now)
        if msg is not None:
            self._route(msg, now)

    def _route(self, msg: can.Message, now: float) -> None:
        self.frames_in += 1
        for node in self._routes.get(msg.arbitration_id, ()):
            if not node.powered:
                continue
            try:
                node.on_frame(msg, now)
            except Exception:  # a node bug must not take the rig down: count and log it
                self.node_errors += 1
                log.exception("%s failed on frame 0x%03x", node.name, msg.arbitration_id)

    def substep(self) -> None:
        self.world.step(1)
        t = self.world.time
        for node in self.nodes:
            if node.powered:
                node.on_sim_step(t)

    def answer_sync(self, msg: can.Message) -> None:
        try:
            counter = decode_sync(bytes(msg.data))
        except Exception:
            counter = None
        t = self.world.time if self.world is not None else 0.0
        for node in self._sync_order:
            if node.powered:
                try:
                    node.on_sync(counter, t)
                except Exception:
                    self.node_errors += 1
                    log.exception("%s failed answering SYNC", node.name)

    def wall_tick(self, now: float) -> None:
        for node in self.nodes:
            node.on_wall_tick(now)
        for arb, payload in self.faults.due(now):
            self._send(arb, payload)
        for msg in self.faults.due_ingress(now):
            self._route(msg, now)

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._threads:
            return
        self._stop.clear()
        sim = threading.Thread(target=self._sim_loop, name="hand-sim-physics", daemon=True)
        self._threads = [sim]
        if self._fd is None:
            self._threads.append(threading.Thread(target=self._receive_loop, name="hand-sim-rx", daemon=True))
        for t in self._threads:
            t.start()

    def _sim_loop(self) -> None:
        try:
            self.clock.run(self, self._stop)
        except Exception:
            log.exception("simulation thread died")
            raise

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []

    def run_forever(self) -> None:
        """Run on the calling thread (hand-sim); a receiver thread only where the bus has no fd."""
        self._threads = []
        if self._fd is None:
            self._threads.append(threading.Thread(target=self._receive_loop, name="hand-sim-rx", daemon=True))
        for t in self._threads:
            t.start()
        try:
            self.clock.run(self, self._stop)
        finally:
            self._stop.set()
            for t in self._threads:
                t.join(timeout=2.0)
            self._threads = []

    @property
    def stop_event(self) -> threading.Event:
        """Set it (e.g. from a signal handler) to make run_forever() return."""
        return self._stop

    def node(self, name: str):
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"no emulated node '{name}'")

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
