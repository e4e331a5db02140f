"""Rates per message, bus load and error counts of a bus, refreshed for a live view.

``BusMonitor`` taps a FramePump (every received frame), counts frames per identifier and
turns the counts into a snapshot every refresh: each message's rate, the bus load, the
errors (error frames by kind, EMCY frames per node, frames the pump could not read, and on
udp_multicast the datagrams the kernel dropped before the pump saw them). The
snapshot has the shape of hand-daemon's ``bus`` telemetry (``load``, ``frames_per_s``,
``errors``), so the monitor's renderer draws either.

Time base. On a free-running rig, rates are per wall second. On a lock-step rig (the rig
file says so, and SYNCs are on the bus; ``time_base="auto"`` falls back to wall time for an
interval without SYNCs) the world advances one period per SYNC whatever the
wall clock does, so rates and load are per second *of rig time*: frames per SYNC divided by
the period. That is what the same traffic would be on the real rig; a wall-time rate of a
lock-step emulator only says how fast this machine is.
"""

from __future__ import annotations

import time

from handbus.protocol.cob_id import SYNC_ID
from handbus.handctl.tools.bus_dictionary import BusDictionary

__all__ = ["BusMonitor", "render_text"]


class BusMonitor:
    def __init__(self, pump, spec=None, *, dictionary: BusDictionary | None = None,
                 time_base: str = "auto"):
        if time_base not in ("auto", "wall", "rig"):
            raise ValueError(f"time_base must be auto, wall or rig, got {time_base!r}")
        self.pump = pump
        self.spec = spec
        self.names = dictionary or BusDictionary(spec)
        self.lock_step = spec is not None and spec.clock.mode == "lock-step"
        self.period_s = spec.clock.period_s if spec is not None else None
        self.time_base = time_base
        if time_base == "rig" and self.period_s is None:
            raise ValueError("a rig time base needs the rig file (its [clock] period_s)")
        self._counts: dict[int, int] = {}
        self._last: dict[int, object] = {}
        self._emcy: dict[int, int] = {}
        self._prev_counts: dict[int, int] = {}
        self._prev_wall = time.monotonic()
        self._prev_bits = 0
        self._started_wall = self._prev_wall
        self._untap = None

    def start(self) -> "BusMonitor":
        self._prev_bits = self._bits()
        self._prev_wall = self._started_wall = time.monotonic()
        self._untap = self.pump.subscribe_all(self._on_frame)
        return self

    def stop(self) -> None:
        if self._untap is not None:
            self._untap()
            self._untap = None

    def _on_frame(self, msg) -> None:
        aid = msg.arbitration_id
        counts = self._counts
        counts[aid] = counts.get(aid, 0) + 1
        self._last[aid] = msg
        if aid != SYNC_ID and 0x081 <= aid <= 0x0FF:
            self._emcy[aid - 0x080] = self._emcy.get(aid - 0x080, 0) + 1

    def _bits(self) -> int:
        c = self.pump.counters
        return c.bits_in + c.bits_out

    def snapshot(self) -> dict:
        """Rates since the previous snapshot; load over the same interval."""
        now = time.monotonic()
        counts = dict(self._counts)
        deltas = {aid: n - self._prev_counts.get(aid, 0) for aid, n in counts.items()}
        wall = max(now - self._prev_wall, 1e-9)
        bits = self._bits() - self._prev_bits
        c = self.pump.counters
        syncs = deltas.get(SYNC_ID, 0)
        # auto: rig time on a lock-step rig while SYNCs flow; wall time when the bus is idle
        base = self.time_base if self.time_base != "auto" else ("rig" if self.lock_step and syncs else "wall")
        seconds = syncs * self.period_s if base == "rig" else wall
        self._prev_counts, self._prev_wall, self._prev_bits = counts, now, self._bits()
        messages = []
        for aid in sorted(counts):
            rate = deltas[aid] / seconds if seconds > 0 else 0.0
            msg = self._last.get(aid)
            messages.append({"id": aid, "name": self.names.name(aid), "count": counts[aid],
                             "rate_hz": rate, "last": self.names.decode(msg) if msg is not None else {}})
        errors = {f"error_frames.{kind.value}": n for kind, n in sorted(c.errors.items(), key=lambda kv: kv[0].value)}
        errors.update({f"emcy {self.names.node_name(node)}": n for node, n in sorted(self._emcy.items())})
        if c.malformed:
            errors["malformed"] = c.malformed
        if c.callback_errors:
            errors["callback_errors"] = c.callback_errors
        from handbus.handctl.tools.direct_bus import udp_kernel_drops
        drops = udp_kernel_drops(self.pump.bus)
        if drops:                   # lost in the kernel before the pump could count them
            errors["udp_kernel_drops"] = drops
        load = bits / (seconds * c.bitrate) if seconds > 0 else 0.0
        return {"time_base": base, "interval_s": seconds, "wall_s": wall,
                "elapsed_wall_s": now - self._started_wall, "load": load,
                "frames_per_s": {m["name"]: m["rate_hz"] for m in messages},
                "frames_total": sum(counts.values()), "errors": errors, "messages": messages}


def _fields_text(fields: dict, width: int) -> str:
    text = " ".join(f"{k.replace(' ', '_')}={v:g}" if isinstance(v, float) else f"{k.replace(' ', '_')}={v}"
                    for k, v in fields.items())
    return text if len(text) <= width else text[: max(0, width - 1)] + "…"


def render_text(snapshot: dict, *, title: str = "", width: int = 120) -> str:
    """The snapshot as a block of lines: header, one line per message, errors."""
    base = snapshot.get("time_base", "wall")
    unit = "Hz (rig time)" if base == "rig" else "Hz"
    total_rate = sum(snapshot.get("frames_per_s", {}).values())
    lines = [f"{title}  load {100 * snapshot.get('load', 0.0):.1f} %  {total_rate:.0f} frames/s"
             + (" of rig time" if base == "rig" else "")]
    messages = snapshot.get("messages")
    if messages is None:        # a daemon's bus telemetry: names and rates only
        messages = [{"name": n, "id": None, "rate_hz": r, "last": {}} for n, r in
                    sorted(snapshot.get("frames_per_s", {}).items())]
    nw = max([len("message")] + [len(m["name"]) for m in messages])
    lines.append(f"  {'message':<{nw}}  {'id':>5}  {unit:>13}  last")
    for m in messages:
        ident = f"0x{m['id']:03X}" if m.get("id") is not None else ""
        rest = width - nw - 30
        lines.append(f"  {m['name']:<{nw}}  {ident:>5}  {m['rate_hz']:>13.1f}  {_fields_text(m.get('last') or {}, rest)}")
    errors = {k: v for k, v in (snapshot.get("errors") or {}).items() if v}
    lines.append("errors: " + (", ".join(f"{k} {v}" for k, v in errors.items()) if errors else "none"))
    return "\n".join(lines)
