"""Bus-level fault injection between the emulated nodes and the bus.

The runner passes every frame a node transmits through ``egress`` before it reaches the
bus, every frame from the bus through ``ingress`` before a node sees it, and calls ``due``
(and ``due_ingress`` if it uses ingress delays) to release frames whose delay ran out::

    for arbitration_id, data in injector.egress(arbitration_id, data, now): bus.send(...)
    msg = injector.ingress(msg, now)          # None: dropped (or held back by a delay)
    for arbitration_id, data in injector.due(now): bus.send(...)

Rules (``drop``, ``delay``, ``corrupt``, ``duplicate``) are tried in the order they were
added; a drop or a delay ends a frame's path through the rules, a corruption passes the
altered frame on to the later rules. ``match`` selects frames by

- an arbitration id, or a collection of ids: ``0x181``, ``{0x181, 0x281}``;
- a function of the protocol, for every node or for one: ``Function.SYNC``,
  ``(3, Function.TPDO1)`` (node id, function) or ``(Function.TPDO1, 3)``;
- a predicate ``f(arbitration_id, data) -> bool``.

``count`` limits how many frames a rule affects (None: no limit), ``probability`` makes it
fire at random with the injector's seeded RNG, so a run is reproducible by its seed.
Node-level faults (reboot, power, a stuck sensor) are methods of the nodes themselves.
Node behaviour (heartbeat period, sample rates) is not the injector's business: it only
ever sees frames. All times are in seconds on whatever clock the runner passes as ``now``.
"""

from __future__ import annotations

import heapq
import itertools
import threading
from dataclasses import dataclass, field
from typing import Callable, Collection, Literal, NamedTuple, Union

import can
import numpy as np

from handbus.protocol.cob_id import FUNCTION_OF, Function, cob_id

Frame = tuple[int, bytes]
Predicate = Callable[[int, bytes], bool]
Match = Union[int, Collection[int], Function, tuple[int, Function], tuple[Function, int], Predicate]
Direction = Literal["egress", "ingress", "both"]
CorruptMode = Literal["flip_bit", "truncate", "random"]
CORRUPT_MODES = ("flip_bit", "truncate", "random")
DIRECTIONS = ("egress", "ingress", "both")


def matcher(match: Match) -> Predicate:
    """Turn any accepted ``match`` into a predicate over (arbitration id, data)."""
    if callable(match) and not isinstance(match, Function):
        return match
    if isinstance(match, Function):
        return lambda arbitration_id, data: FUNCTION_OF.get(arbitration_id, (None, 0))[0] is match
    if isinstance(match, tuple) and len(match) == 2 and any(isinstance(m, Function) for m in match):
        function, node_id = match if isinstance(match[0], Function) else match[::-1]
        target = cob_id(function, node_id)
        return lambda arbitration_id, data: arbitration_id == target
    if isinstance(match, int) and not isinstance(match, bool):
        return lambda arbitration_id, data: arbitration_id == match
    try:
        ids = frozenset(int(i) for i in match)
    except TypeError:
        raise TypeError(
            f"fault rule match {match!r} is not an arbitration id, a collection of ids, a Function, "
            "a (node id, Function) pair or a predicate f(arbitration_id, data) -> bool"
        ) from None
    return lambda arbitration_id, data: arbitration_id in ids


@dataclass
class FaultCounters:
    """What the injector did, summed over all rules."""

    dropped: int = 0
    delayed: int = 0
    corrupted: int = 0
    duplicated: int = 0
    passed: int = 0  # frames that left egress/ingress unchanged and on time


@dataclass
class Rule:
    """One fault rule; ``fired`` counts the frames it affected. ``injector.remove(rule)`` ends it."""

    kind: str
    predicate: Predicate = field(repr=False)
    direction: Direction
    count: int | None
    probability: float
    seconds: float = 0.0
    mode: CorruptMode = "flip_bit"
    copies: int = 1
    fired: int = 0

    @property
    def exhausted(self) -> bool:
        return self.count is not None and self.fired >= self.count

    def applies(self, direction: str) -> bool:
        return self.direction == "both" or self.direction == direction


class FaultInjector:
    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        self.counters = FaultCounters()
        self.rules: list[Rule] = []
        self._lock = threading.Lock()  # egress and ingress may be called from different threads
        self._order = itertools.count()  # FIFO tie-break among frames released at one instant
        self._held_egress: list[tuple[float, int, Frame]] = []
        self._held_ingress: list[tuple[float, int, can.Message]] = []

    # -- rules --------------------------------------------------------------------------
    def drop(self, match: Match, *, count: int | None = None, probability: float = 1.0,
             direction: Direction = "both") -> Rule:
        """Lose matching frames (a frame the bus never delivered)."""
        return self._add(Rule("drop", matcher(match), direction, count, probability))

    def delay(self, match: Match, seconds: float, *, count: int | None = None, probability: float = 1.0,
              direction: Direction = "egress") -> Rule:
        """Hold matching frames back for ``seconds``; other frames overtake them.

        Egress-delayed frames come out of ``due``; ingress-delayed ones out of ``due_ingress``.
        """
        if not seconds >= 0:
            raise ValueError(f"fault delay must be >= 0 s, got {seconds!r}")
        return self._add(Rule("delay", matcher(match), direction, count, probability, seconds=float(seconds)))

    def corrupt(self, match: Match, *, count: int | None = None, probability: float = 1.0,
                mode: CorruptMode = "flip_bit", direction: Direction = "both") -> Rule:
        """Alter matching payloads: flip one bit, cut the frame short, or replace every byte.

        The identifier stays (a corrupted id would just be another frame); a frame with an
        empty payload has nothing to corrupt and passes unchanged.
        """
        if mode not in CORRUPT_MODES:
            raise ValueError(f"corrupt mode {mode!r} unknown; use one of {', '.join(CORRUPT_MODES)}")
        return self._add(Rule("corrupt", matcher(match), direction, count, probability, mode=mode))

    def duplicate(self, match: Match, *, copies: int = 1, count: int | None = None,
                  probability: float = 1.0) -> Rule:
        """Send matching frames ``1 + copies`` times (egress only: ingress yields one message)."""
        if copies < 1:
            raise ValueError(f"duplicate copies must be >= 1, got {copies}")
        return self._add(Rule("duplicate", matcher(match), "egress", count, probability, copies=copies))

    def remove(self, rule: Rule) -> None:
        with self._lock:
            self.rules = [r for r in self.rules if r is not rule]

    def clear(self, *, discard_held: bool = False) -> None:
        """Remove every rule. Frames already held by a delay are still released, unless
        ``discard_held`` (then they are lost, as if the bus had dropped them)."""
        with self._lock:
            self.rules = []
            if discard_held:
                self.counters.dropped += len(self._held_egress) + len(self._held_ingress)
                self._held_egress.clear()
                self._held_ingress.clear()

    @property
    def held(self) -> int:
        """Frames currently held back by delays (both directions)."""
        return len(self._held_egress) + len(self._held_ingress)

    def _add(self, rule: Rule) -> Rule:
        if rule.direction not in DIRECTIONS:
            raise ValueError(f"fault rule direction {rule.direction!r} unknown; use one of {', '.join(DIRECTIONS)}")
        if not 0.0 <= rule.probability <= 1.0:
            raise ValueError(f"fault rule probability must be in 0..1, got {rule.probability!r}")
        if rule.count is not None and rule.count < 0:
            raise ValueError(f"fault rule count must be >= 0 or None, got {rule.count!r}")
        with self._lock:
            self.rules.append(rule)
        return rule

    # -- the runner's interface ---------------------------------------------------------
    def egress(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A node transmits: the frames to put on the bus now (none, one, or duplicates)."""
        with self._lock:
            if not self.rules:  # the common case, every frame: nothing to try
                self.counters.passed += 1
                return [(arbitration_id, bytes(data))]
            fate = self._apply(arbitration_id, bytes(data), "egress")
            if fate.kind == "drop":
                return []
            if fate.kind == "delay":
                heapq.heappush(self._held_egress, (now + fate.delay_s, next(self._order), (arbitration_id, fate.data)))
                return []
            return [(arbitration_id, fate.data)] * (1 + fate.copies)

    def ingress(self, msg: can.Message, now: float) -> can.Message | None:
        """A frame from the bus: the message to deliver to the nodes now, or None."""
        with self._lock:
            if not self.rules:
                self.counters.passed += 1
                return msg
            original = bytes(msg.data)
            fate = self._apply(msg.arbitration_id, original, "ingress")
            if fate.kind == "drop":
                return None
            if fate.data != original:
                msg = _with_data(msg, fate.data)
            if fate.kind == "delay":
                heapq.heappush(self._held_ingress, (now + fate.delay_s, next(self._order), msg))
                return None
            return msg

    def due(self, now: float) -> list[Frame]:
        """Egress frames whose delay has run out by ``now``, oldest release first."""
        # Called every wall tick (1 kHz); nothing is held almost always. The unlocked look is
        # safe: a frame being held concurrently is released at the next tick, exactly as if
        # it had been held just after this call.
        if not self._held_egress:
            return []
        with self._lock:
            return _release(self._held_egress, now)

    def due_ingress(self, now: float) -> list[can.Message]:
        """Ingress messages whose delay has run out by ``now``, to deliver to the nodes."""
        if not self._held_ingress:  # see due()
            return []
        with self._lock:
            return _release(self._held_ingress, now)

    # -- internals ----------------------------------------------------------------------
    def _apply(self, arbitration_id: int, data: bytes, direction: str) -> "_Fate":
        """Run the rules over one frame, in the order they were added."""
        changed = False
        copies = 0
        for rule in self.rules:
            if rule.exhausted or not rule.applies(direction) or not rule.predicate(arbitration_id, data):
                continue
            if rule.kind == "corrupt" and not data:
                continue
            if rule.probability < 1.0 and self.rng.random() >= rule.probability:
                continue
            rule.fired += 1
            if rule.kind == "drop":
                self.counters.dropped += 1
                return _Fate("drop", data)
            if rule.kind == "delay":
                self.counters.delayed += 1
                return _Fate("delay", data, delay_s=rule.seconds)
            if rule.kind == "corrupt":
                data = self._corrupted(data, rule.mode)
                self.counters.corrupted += 1
                changed = True
            elif rule.kind == "duplicate":
                copies += rule.copies
                self.counters.duplicated += rule.copies
        if not changed and not copies:
            self.counters.passed += 1
        return _Fate("pass", data, copies=copies)

    def _corrupted(self, data: bytes, mode: str) -> bytes:
        if mode == "flip_bit":
            bit = int(self.rng.integers(len(data) * 8))
            out = bytearray(data)
            out[bit // 8] ^= 1 << (bit % 8)
            return bytes(out)
        if mode == "truncate":
            return data[: int(self.rng.integers(len(data)))]
        while True:  # "random": new bytes, guaranteed to differ from the original
            out = self.rng.integers(0, 256, size=len(data), dtype=np.uint8).tobytes()
            if out != data:
                return out


class _Fate(NamedTuple):
    """What the rules decided for one frame."""

    kind: str  # "pass", "drop" or "delay"
    data: bytes
    copies: int = 0  # extra copies to send (duplicate rules)
    delay_s: float = 0.0


def _release(heap: list, now: float) -> list:
    out = []
    while heap and heap[0][0] <= now:
        out.append(heapq.heappop(heap)[2])
    return out


def _with_data(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, channel=msg.channel,
        dlc=len(data), data=data, is_fd=msg.is_fd, is_rx=msg.is_rx,
    )
