"""Heartbeat consumer of an emulated drive (CiA 301 7.2.8.3.2.2, object 0x1016).

Each sub-index 1..n of 0x1016 (UNSIGNED32) names one producer to watch: bits 16-23 its node
id, bits 0-15 the consumer heartbeat time in ms, bits 24-31 reserved (0). A time of 0 or a
node id of 0 leaves the entry unused. Two entries for one node id are refused (SDO abort
0x06040043), as CiA 301 requires.

Monitoring of a producer starts with the first heartbeat received from it after the entry
was written (CiA 301: a consumer does not time out a producer it has never heard), and a
heartbeat event fires once when the next one is not in within the consumer time; the
producer is then watched again from its next heartbeat (which ends the event).

Timing runs on the node's wall-time ticks (``tick``, about every millisecond, node.py):
the event fires at the first tick past ``last heartbeat + consumer time``. Two exceptions
keep an emulator from tripping on its own lateness, both cases where the producer's
heartbeat may be on the bus but not yet handled by this node:
- the tick came more than ``SELF_STALL_S`` after the previous one (the node itself was not
  running): the event waits one tick;
- frames wait unread (``frames_waiting()``, the runner's receive backlog: in lock-step it
  hands the node one frame between ticks, so a burst of 300 frames can hold a heartbeat for
  tens of milliseconds): the event waits until they are handled, at most one more consumer
  time, so a bus flooded for ever still cannot keep a drive running without its host.
A real node's comms stack handles a frame in microseconds and never stalls like that; both
only remove false events, and an event that waited says so (``deferred``).

Every event is kept in ``events`` (a ``HeartbeatEvent`` with the node's own timestamps) so
that tests can measure the reaction on the emulator's clock, not on the machine's speed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

from handbus.firmware_sim.cia402.object_dictionary import RuntimeObjectDictionary, SdoAbort
from handbus.protocol import od_index as odi
from handbus.protocol.sdo import AbortCode

#: A gap between two wall ticks longer than this means the node itself stalled (s).
SELF_STALL_S = 0.01


def decode_entry(value: int) -> tuple[int, int]:
    """(producer node id, consumer time ms) of one 0x1016 sub-index value."""
    return (value >> 16) & 0xFF, value & 0xFFFF


def encode_entry(node_id: int, time_ms: int) -> int:
    return (node_id & 0xFF) << 16 | (time_ms & 0xFFFF)


@dataclass
class HeartbeatEvent:
    """One heartbeat loss, on the node's wall clock (time.monotonic in the emulator, s)."""

    producer: int
    consumer_time_s: float
    last_seen: float            # when the producer's last heartbeat was handled
    deadline: float             # last_seen + consumer time
    detected: float             # the tick that fired the event
    previous_tick: float        # the tick before it
    deferred: bool              # it waited for the node's own stall or receive backlog (module doc)
    overdue_seen: float         # the first tick that found it overdue (= detected unless deferred)
    state_after: str = ""       # the drive's power state once it reacted (filled by the drive)

    @property
    def latency_s(self) -> float:
        """Last heartbeat to reaction."""
        return self.detected - self.last_seen

    @property
    def on_first_tick(self) -> bool:
        """The node saw the deadline pass at its first tick after it, and reacted then, or
        as soon as it had handled the frames it had not got to (``deferred``, at most one
        consumer time later): as early as it could."""
        first = self.previous_tick < self.deadline <= self.detected
        return first or (self.deferred and self.detected - self.overdue_seen <= self.consumer_time_s + 0.01)

    def as_dict(self) -> dict:
        return {**asdict(self), "latency_s": self.latency_s, "on_first_tick": self.on_first_tick}


class _Watch:
    __slots__ = ("time_s", "last_seen", "active", "deferred", "deferred_since")

    def __init__(self, time_s: float):
        self.time_s = time_s
        self.last_seen = 0.0
        self.active = False          # a heartbeat was seen and no event fired since
        self.deferred = False        # overdue, but its heartbeat may wait unread (module doc)
        self.deferred_since = 0.0    # the first tick that found it overdue and waited


class HeartbeatConsumer:
    """The 0x1016 entries of ``od`` and the producers they watch.

    ``on_lost(event)`` runs when a producer's heartbeat is late; ``on_back(node_id)`` when a
    producer whose loss was signalled beats again."""

    def __init__(self, od: RuntimeObjectDictionary, on_lost: Callable[[HeartbeatEvent], None],
                 on_back: Callable[[int], None], frames_waiting: Callable[[], bool] = lambda: False):
        self.od = od
        self.on_lost = on_lost
        self.on_back = on_back
        self.frames_waiting = frames_waiting
        self.subs = tuple(range(1, od[odi.CONSUMER_HEARTBEAT, 0] + 1)) if od.has_index(odi.CONSUMER_HEARTBEAT) else ()
        self.events: list[HeartbeatEvent] = []
        self.heartbeats_seen = 0              # from watched producers
        self.heard: dict[int, int] = {}       # node id -> heartbeats received, watched or not
        self._watches: dict[int, _Watch] = {}
        self._lost: set[int] = set()
        self._previous_tick: float | None = None
        for sub in self.subs:
            od.on_write(odi.CONSUMER_HEARTBEAT, sub, validate=self._validator(sub), action=lambda _v: self.reload())
        self.reload()

    # -- configuration -------------------------------------------------------------------
    def _validator(self, sub: int):
        def check(value: int) -> None:
            if value >> 24:
                raise SdoAbort(AbortCode.INVALID_VALUE,
                               f"0x1016:{sub} = 0x{value:08X}: bits 24-31 are reserved and must be 0")
            node_id, time_ms = decode_entry(value)
            if not (node_id and time_ms):
                return  # an unused entry
            if node_id > 127:
                raise SdoAbort(AbortCode.INVALID_VALUE, f"0x1016:{sub}: node id {node_id} is not 1..127")
            for other in self.subs:
                if other != sub:
                    other_id, other_ms = decode_entry(self.od[odi.CONSUMER_HEARTBEAT, other])
                    if other_id == node_id and other_ms:
                        raise SdoAbort(AbortCode.PARAMETER_INCOMPATIBILITY,
                                       f"0x1016:{sub}: node {node_id} is already watched by 0x1016:{other}")
        return check

    def reload(self) -> None:
        """Re-read 0x1016 (after a write or a reset): every entry starts over, waiting for
        its producer's first heartbeat; a pending loss of a producer no longer watched ends."""
        watches: dict[int, _Watch] = {}
        for sub in self.subs:
            node_id, time_ms = decode_entry(self.od[odi.CONSUMER_HEARTBEAT, sub])
            if node_id and time_ms:
                watches[node_id] = _Watch(time_ms / 1000.0)
        self._watches = watches
        for node_id in [n for n in self._lost if n not in watches]:
            self._lost.discard(node_id)
            self.on_back(node_id)

    @property
    def watched(self) -> dict[int, float]:
        """{producer node id: consumer time s} of the entries in use."""
        return {node_id: w.time_s for node_id, w in self._watches.items()}

    # -- frames and ticks ----------------------------------------------------------------
    def heartbeat(self, node_id: int, wall_time: float) -> None:
        self.heard[node_id] = self.heard.get(node_id, 0) + 1
        watch = self._watches.get(node_id)
        if watch is None:
            return
        self.heartbeats_seen += 1
        watch.last_seen = wall_time
        watch.active = True
        watch.deferred = False
        if node_id in self._lost:
            self._lost.discard(node_id)
            self.on_back(node_id)

    def tick(self, wall_time: float) -> None:
        previous, self._previous_tick = self._previous_tick, wall_time
        if not self._watches:
            return
        stalled = previous is not None and wall_time - previous > SELF_STALL_S
        for node_id, watch in self._watches.items():
            deadline = watch.last_seen + watch.time_s
            if not watch.active or wall_time < deadline:
                continue
            if not watch.deferred:
                watch.deferred_since = wall_time
            if wall_time < watch.deferred_since + watch.time_s and (stalled or self.frames_waiting()):
                watch.deferred = True            # see the module doc: handle the frames first
                continue
            watch.active = False
            self._lost.add(node_id)
            event = HeartbeatEvent(node_id, watch.time_s, watch.last_seen, deadline, wall_time,
                                   previous if previous is not None else wall_time, watch.deferred,
                                   watch.deferred_since if watch.deferred else wall_time)
            watch.deferred = False
            self.events.append(event)
            self.on_lost(event)

    def report(self) -> dict:
        """What hand-sim prints in its status: the watches, the heartbeats heard, the events."""
        # dict()/list() copy in one step under the GIL: the status thread may ask while the
        # simulation thread adds to them
        return {"watched": {str(k): w.time_s for k, w in dict(self._watches).items()},
                "heard": {str(k): v for k, v in dict(self.heard).items()},
                "events": [e.as_dict() for e in list(self.events)]}

    def reset(self) -> None:
        """Communication reset: 0x1016 is back at its power-on value (the OD did that)."""
        self._lost.clear()
        self.reload()
