"""NodeHost: runs emulated nodes and their world against a python-can bus.

The simulation thread owns the world and every node (so node code is single-threaded)
and runs the clock's loop. Where the bus has a pollable file descriptor (socketcan,
udp_multicast) that thread also reads the bus itself, select() then drain: no thread
hand-off per frame, which is what bounds the lock-step cycle time. Elsewhere (virtual,
slcan) a receiver thread moves frames into ``inbox``. Frames leave through the fault
injector; on udp_multicast the bus hands our own frames back, and those echoes are dropped.

In-process (``handbus.bus.in_process``, lock-step only): no thread owns the world. Each frame
the host sends is handled on the host's thread as it is sent (`start` sees the bus and calls
`_start_in_process`): delivered, and a SYNC steps the world a period and the nodes answer
before the host's send returns; one small thread keeps the wall-clock timers (heartbeats,
watchdogs, delayed faults) ticking, under the same lock.

On udp_multicast the host reads and writes datagrams (``handbus.bus.udp_datagrams``): all
but one of the ~12 frames that arrive per SYNC of the reference rig are our own echoes,
and dropping those by their bytes, undecoded, cut the receive work per SYNC from ~200 to
~80 us (hand-sim, thread CPU time); sending skips building a ``can.Message`` per frame.
"""

from __future__ import annotations

import collections
import errno
import logging
import queue
import select
import threading
import time
from typing import Iterable

import can

from handbus.bus.in_process import InProcessBus
from handbus.bus.udp_datagrams import UdpDatagrams
from handbus.firmware_sim.clock import WALL_TICK_S
from handbus.protocol.nmt import decode_sync

from handbus.firmware_sim.node import EmulatedNode

log = logging.getLogger(__name__)

#: In-process: the wall-clock timers' own tick when the host sends nothing (s); while it
#: sends, every frame ticks them (at most every WALL_TICK_S, as the clocks do).
IN_PROCESS_IDLE_TICK_S = 0.005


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
    relying on timestamps (python-can replaces them with the receive time). Where the host
    sends and receives datagrams (udp_multicast), the multiset holds the datagrams we sent
    instead: an echo comes back byte for byte, so it is dropped before it is decoded.
    """

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._pending: dict[tuple[int, bytes], int] = {}  # plain dict: Counter's += is slower
        self._datagrams: dict[bytes, int] = {}
        self._lock = threading.Lock()
        self.dropped = 0

    def sent_datagram(self, datagram: bytes) -> None:
        if self.enabled:
            with self._lock:
                pending = self._datagrams
                pending[datagram] = pending.get(datagram, 0) + 1

    def is_echo_datagram(self, datagram: bytes) -> bool:
        """Is this received datagram one we sent (and not yet seen back)? Consumes it."""
        if not self.enabled or not self._datagrams:  # unlocked look: see is_echo
            return False
        with self._lock:
            pending = self._datagrams
            n = pending.get(datagram)
            if not n:
                return False
            if n == 1:
                del pending[datagram]
            else:
                pending[datagram] = n - 1
            self.dropped += 1
            return True

    def sent(self, arbitration_id: int, data: bytes) -> None:
        if self.enabled:
            key = (arbitration_id, data)
            with self._lock:
                pending = self._pending
                pending[key] = pending.get(key, 0) + 1

    def is_echo(self, msg: can.Message) -> bool:
        # Unlocked look first: with nothing pending no frame can be ours (the host's SYNC,
        # most of the time). Safe, because sent() runs before the frame goes to the bus, so
        # an echo can never arrive before its entry exists.
        if not self.enabled or not self._pending:
            return False
        key = (msg.arbitration_id, bytes(msg.data))
        with self._lock:
            pending = self._pending
            count = pending.get(key)
            if count:
                if count == 1:
                    del pending[key]
                else:
                    pending[key] = count - 1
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
        # datagram I/O on udp_multicast (None elsewhere, or if python-can is not as expected)
        self._udp = UdpDatagrams.attach(bus) if self._fd is not None else None
        self._ready: collections.deque[can.Message] = collections.deque()
        self.frames_in = 0
        self.frames_out = 0
        self.tx_errors = 0
        self.node_errors = 0
        self._routes: dict[int, list] = {}
        for node in self.nodes:
            node.attach(self._transmitter(node), world, self.frames_waiting)
            for arb_id in node.rx_ids():
                self._routes.setdefault(arb_id, []).append(node)
            # a node that keeps the base class's empty pre_step (F/T boards, tactile arrays)
            # is not registered: the world calls every hook before every substep
            if world is not None and getattr(node.pre_step, "__func__", None) is not EmulatedNode.pre_step:
                world.add_pre_step(node.pre_step)
        self._sync_order = sorted(self.nodes, key=lambda n: n.sync_order)
        # like pre_step above: nodes that keep the base class's empty on_sim_step (the
        # drives) are not called after every substep
        self._sim_step_nodes = [n for n in self.nodes
                                if getattr(n.on_sim_step, "__func__", None) is not EmulatedNode.on_sim_step]
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- bus side -----------------------------------------------------------------------
    def _transmitter(self, node):
        send, monotonic = self._send, time.monotonic

        def transmit(arbitration_id: int, data: bytes) -> None:
            for arb, payload in self.faults.egress(arbitration_id, bytes(data), monotonic()):
                send(arb, payload)
        return transmit

    def _send(self, arbitration_id: int, data: bytes) -> None:
        udp = self._udp
        if udp is not None:
            payload = udp.encode_frame(arbitration_id, data)
            send = udp.send
            self.echoes.sent_datagram(payload)
        else:
            payload = msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
            send = self.bus.send
            self.echoes.sent(arbitration_id, data if type(data) is bytes else bytes(data))
        for attempt in range(50):
            try:
                send(payload)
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
        # it was never sent: forget it
        if udp is not None:
            self.echoes.is_echo_datagram(payload)
        else:
            self.echoes.is_echo(msg)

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

    def frames_waiting(self) -> bool:
        """Frames received and not yet handled: in the ready queue, the inbox, or the socket."""
        if self._ready:
            return True
        if self._fd is None:
            return not self.inbox.empty()
        try:
            readable, _, _ = select.select([self._fd], [], [], 0)
        except (OSError, ValueError):
            return False
        return bool(readable)

    def _drain(self) -> None:
        if self._udp is not None:
            self._drain_datagrams()
            return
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

    def _drain_datagrams(self) -> None:
        """``_drain`` on udp_multicast: our echoes are dropped by their bytes, undecoded."""
        udp, echoes, ready = self._udp, self.echoes, self._ready
        for _ in range(512):
            try:
                got = udp.receive()
                if got is None:
                    return
                if echoes.is_echo_datagram(got[0]):
                    continue
                msg = udp.decode(*got)
            except (can.CanError, OSError, ValueError) as exc:
                log.warning("receive error: %s", exc)
                return
            if msg is not None:
                ready.append(msg)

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
        for node in self._sim_step_nodes:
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
        if isinstance(self.bus, InProcessBus):
            self._start_in_process()
            return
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

    def _start_in_process(self) -> None:
        handle = getattr(self.clock, "handle", None)
        if handle is None:
            raise ValueError(f"an in-process bus runs the lock-step clock only, not {self.clock.mode}")
        lock = threading.Lock()
        next_tick = [0.0]

        def tick_if_due(now: float) -> None:
            if now >= next_tick[0]:
                next_tick[0] = now + WALL_TICK_S
                self.wall_tick(now)

        def on_frame(msg: can.Message) -> None:      # the host's thread, inside its send
            with lock:
                handle(self, msg)
                tick_if_due(time.monotonic())

        def idle_ticks() -> None:
            while not self._stop.wait(IN_PROCESS_IDLE_TICK_S):
                # never waits on the host: busy stepping, it ticks the timers itself
                if lock.acquire(blocking=False):
                    try:
                        tick_if_due(time.monotonic())
                    finally:
                        lock.release()

        if self.world is not None:
            self.world.steps_in_event_loop = True     # the host's send runs the step, in its loop
        self.bus.on_frame = on_frame
        self._threads = [threading.Thread(target=idle_ticks, name="hand-sim-wall-ticks", daemon=True)]
        self._threads[0].start()

    def stop(self) -> None:
        self._stop.set()
        if isinstance(self.bus, InProcessBus):
            self.bus.on_frame = None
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
