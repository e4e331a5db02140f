"""Does a loop rate fit the bus? Frames per control period against the bit rate.

Each period carries the SYNC and what answers or follows it (drives: TPDO1 + TPDO2, the
commanded drives' RPDO1; F/T boards in sync mode: sample A + B); other traffic has a rate of
its own (tactile arrays: 15 segments per 1/38.8 s; heartbeats; F/T boards free-running).
So bits per period = A + B*T, and the highest loop rate that fits ``max_utilisation`` of
bit rate C is (u*C - B) / A.

Frame lengths are inputs (the runtime imports no frame code). `worst_case_frame_bits` is
the standard bound for an 11-bit-id data frame with n bytes, every stuff bit included:
47 + 8n + floor((34 + 8n - 1) / 4) (SOF to intermission, 3-bit intermission included).
Real frames are shorter (the host's exact count found 1258 bits per 1 ms on the reference
rig where the bound says 1415), so a rate refused on the bound may fit in practice: pass
measured lengths to decide on those instead. `minimum_frame_bits` (no stuffing) is the
other end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from handbus.controllers.runtime import params
from handbus.controllers.runtime.errors import BusBudgetError


def _data_bytes(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 8:
        raise ValueError(f"data bytes of a classic CAN frame must be a whole number 0..8, got {n!r}")
    return n


def worst_case_frame_bits(data_bytes: int) -> int:
    """Longest 11-bit-id classic data frame with ``data_bytes`` bytes (135 bits for 8)."""
    n = _data_bytes(data_bytes)
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def minimum_frame_bits(data_bytes: int) -> int:
    """The same frame without a single stuff bit (111 bits for 8)."""
    return 47 + 8 * _data_bytes(data_bytes)


@dataclass(frozen=True)
class FrameBits:
    """Bits on the wire per frame of each kind (DLCs from docs/protocol.md)."""

    sync: float = worst_case_frame_bits(1)
    rpdo1: float = worst_case_frame_bits(7)
    rpdo2: float = worst_case_frame_bits(6)
    tpdo1: float = worst_case_frame_bits(7)
    tpdo2: float = worst_case_frame_bits(8)
    ft_sample: float = worst_case_frame_bits(8)
    tactile_segment: float = worst_case_frame_bits(8)
    heartbeat: float = worst_case_frame_bits(1)

    @classmethod
    def unstuffed(cls) -> "FrameBits":
        return cls(sync=minimum_frame_bits(1), rpdo1=minimum_frame_bits(7), rpdo2=minimum_frame_bits(6),
                   tpdo1=minimum_frame_bits(7), tpdo2=minimum_frame_bits(8), ft_sample=minimum_frame_bits(8),
                   tactile_segment=minimum_frame_bits(8), heartbeat=minimum_frame_bits(1))

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            params.positive(getattr(self, name), f"FrameBits.{name}", "bits")


@dataclass(frozen=True)
class FrameStream:
    """One kind of frame from one node: so many every control period and/or per second."""

    what: str
    bits: float
    per_period: float = 0.0
    per_second: float = 0.0

    def __post_init__(self):
        params.positive(self.bits, f"{self.what}: bits", "bits")
        params.non_negative(self.per_period, f"{self.what}: per_period")
        params.non_negative(self.per_second, f"{self.what}: per_second", "1/s")


@dataclass(frozen=True)
class NodeTraffic:
    name: str
    kind: str
    streams: tuple[FrameStream, ...]


#: heartbeats are their own row in a budget: every kind of node sends them.
HEARTBEAT = "heartbeat"


def _heartbeat(bits: FrameBits, heartbeat_s: float | None, name: str) -> tuple[FrameStream, ...]:
    if heartbeat_s is None or heartbeat_s == 0:
        return ()
    return (FrameStream(HEARTBEAT, bits.heartbeat,
                        per_second=1.0 / params.positive(heartbeat_s, f"{name}: heartbeat_s", "s")),)


def sync_traffic(bits: FrameBits = FrameBits()) -> NodeTraffic:
    return NodeTraffic("SYNC", "sync", (FrameStream("SYNC", bits.sync, per_period=1),))


def drive_traffic(name: str, *, commanded: bool = True, torque_commands: bool = False,
                  heartbeat_s: float | None = 0.05, bits: FrameBits = FrameBits()) -> NodeTraffic:
    """A CiA 402 drive: TPDO1 + TPDO2 every SYNC; RPDO1 every period if the loop commands
    it (velocity, or the controlword), RPDO2 too for torque commands."""
    streams = [FrameStream("TPDO1", bits.tpdo1, per_period=1), FrameStream("TPDO2", bits.tpdo2, per_period=1)]
    if commanded:
        streams.append(FrameStream("RPDO1", bits.rpdo1, per_period=1))
    if torque_commands:
        streams.append(FrameStream("RPDO2", bits.rpdo2, per_period=1))
    return NodeTraffic(name, "drive", tuple(streams) + _heartbeat(bits, heartbeat_s, name))


def ft_board_traffic(name: str, *, sync: bool = True, rate_hz: float | None = None,
                     heartbeat_s: float | None = 0.05, bits: FrameBits = FrameBits()) -> NodeTraffic:
    """An F/T board: sample A + B per SYNC (sync mode) or at ``rate_hz`` (free-running)."""
    if sync:
        stream = FrameStream("F/T sample", bits.ft_sample, per_period=2)
    else:
        if rate_hz is None:
            raise ValueError(f"{name}: a free-running F/T board needs rate_hz")
        stream = FrameStream("F/T sample", bits.ft_sample,
                             per_second=2 * params.positive(rate_hz, f"{name}: rate_hz", "Hz"))
    return NodeTraffic(name, "ft_board", (stream,) + _heartbeat(bits, heartbeat_s, name))


def tactile_traffic(name: str, *, image_rate_hz: float = 38.8, segments: int = 15,
                    heartbeat_s: float | None = 0.05, bits: FrameBits = FrameBits()) -> NodeTraffic:
    """A tactile array: ``segments`` frames per image, images at their own rate."""
    rate = params.positive(image_rate_hz, f"{name}: image_rate_hz", "Hz")
    segs = params.count(segments, f"{name}: segments")
    return NodeTraffic(name, "tactile_array",
                       (FrameStream("tactile segment", bits.tactile_segment, per_second=segs * rate),)
                       + _heartbeat(bits, heartbeat_s, name))


@dataclass(frozen=True)
class BudgetRow:
    group: str
    nodes: int
    bits_per_period: float


@dataclass(frozen=True)
class BudgetReport:
    period_s: float
    bitrate: float
    max_utilisation: float
    rows: tuple[BudgetRow, ...]
    total_bits: float
    capacity_bits: float
    max_rate_hz: float

    @property
    def utilisation(self) -> float:
        return self.total_bits / self.capacity_bits

    @property
    def fits(self) -> bool:
        return self.utilisation <= self.max_utilisation

    def describe(self) -> str:
        rows = ", ".join(f"{r.group} {r.bits_per_period:.1f}"
                         + ("" if r.group == "sync" else f" ({r.nodes} node{'s' if r.nodes != 1 else ''})")
                         for r in self.rows)
        return (f"{self.total_bits:.1f} bits per {_ms(self.period_s)} period [{rows}] against "
                f"{self.capacity_bits:.0f} bits per period at {self.bitrate:.0f} bit/s: "
                f"{100 * self.utilisation:.1f} % of the bus ({100 * self.max_utilisation:.0f} % allowed)")


def _ms(period_s: float) -> str:
    return f"{period_s * 1e3:.4g} ms"


class BusBudget:
    """The traffic of one bus and its bit rate; `check(period_s)` refuses a loop period
    whose frames do not fit ``max_utilisation`` of the bit rate."""

    def __init__(self, nodes: Iterable[NodeTraffic], bitrate: float, *, max_utilisation: float = 0.9):
        self.nodes: tuple[NodeTraffic, ...] = tuple(nodes)
        self.bitrate = params.positive(bitrate, "bitrate", "bit/s")
        self.max_utilisation = params.fraction(max_utilisation, "max_utilisation")
        # bits/period = per_period_bits + per_second_bits * T
        self._per_period = sum(s.bits * s.per_period for n in self.nodes for s in n.streams)
        self._per_second = sum(s.bits * s.per_second for n in self.nodes for s in n.streams)

    def max_rate_hz(self) -> float:
        """The highest loop rate whose frames fit (inf if nothing is sent per period; 0 if
        the traffic that does not depend on the loop alone is over the limit)."""
        headroom = self.max_utilisation * self.bitrate - self._per_second
        if headroom <= 0:
            return 0.0
        if self._per_period == 0:
            return math.inf
        return headroom / self._per_period

    def report(self, period_s: float) -> BudgetReport:
        period = params.positive(period_s, "period_s", "s")
        groups: dict[str, tuple[set[str], float]] = {}
        for node in self.nodes:
            for s in node.streams:
                group = HEARTBEAT if s.what == HEARTBEAT else node.kind
                names, bits = groups.get(group, (set(), 0.0))
                names.add(node.name)
                groups[group] = (names, bits + s.bits * (s.per_period + s.per_second * period))
        # heartbeats last: every kind of node sends them, they read best as a footnote
        order = sorted(groups, key=lambda g: g == HEARTBEAT)
        rows = tuple(BudgetRow(g, len(groups[g][0]), groups[g][1]) for g in order)
        return BudgetReport(period_s=period, bitrate=self.bitrate, max_utilisation=self.max_utilisation,
                            rows=rows, total_bits=sum(r.bits_per_period for r in rows),
                            capacity_bits=self.bitrate * period, max_rate_hz=self.max_rate_hz())

    def check(self, period_s: float) -> BudgetReport:
        """The report if the period fits; BusBudgetError with the numbers otherwise."""
        rep = self.report(period_s)
        if rep.fits:
            return rep
        best = rep.max_rate_hz
        advice = (f"the highest loop rate that fits is {best:.0f} Hz (period >= {_ms(1 / best)})"
                  if best > 0 else "even with no loop traffic the other frames exceed the limit: "
                                   "slow the tactile/heartbeat/F-T rates or raise the bit rate")
        raise BusBudgetError(f"loop rate {1 / rep.period_s:g} Hz does not fit the bus: "
                             f"{rep.describe()}; {advice}")

