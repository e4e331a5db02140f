"""Telemetry: per-device samples decimated from the control period, each with its own
``seq`` (0, 1, 2, ... per device) and ``t``, the rig's clock (the loop's periods x period, s).

Sampling rides on the loop's tick (``on_period`` is called once per control period after
the tick), so a device at R Hz is sampled every round(1 / (R T)) periods: the rate is exact
in rig time, never bursty, and costs nothing between samples. Besides one message per rig
node (fields by kind, docs/mqtt_api.md) there are two synthetic devices at 1 Hz by default:

- ``bus``: load (fraction of the bit rate over the last 1 s), frames_per_s per message
  (received frames by CANopen function and node, plus ``sent``), errors by kind.
- ``loop``: rate_hz achieved, overruns, period_error_p99_s (how late ticks came).

Rates: ``--telemetry-rate NAME=HZ`` where NAME is a device, a kind (servo_amp,
ball_screw_table, ft_board, tactile_array) or bus/loop; 0 turns a stream off.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import Counter
from typing import Callable

import numpy as np

from handbus.protocol.cob_id import describe

#: Default rates (Hz) by node kind and for the synthetic devices.
DEFAULT_RATES = {"servo_amp": 50.0, "ball_screw_table": 20.0, "ft_board": 50.0, "tactile_array": 10.0,
                 "bus": 1.0, "loop": 1.0}
MAX_RATE_HZ = 500.0
WRENCH_FIELDS = ("fx", "fy", "fz", "mx", "my", "mz")


def parse_rates(items: list[str], device_kinds: dict[str, str]) -> dict[str, float]:
    """``["gripper=100", "ft_board=20"]`` -> Hz per device (kinds expanded), checked."""
    rates = {name: DEFAULT_RATES[kind] for name, kind in device_kinds.items()}
    rates["bus"], rates["loop"] = DEFAULT_RATES["bus"], DEFAULT_RATES["loop"]
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--telemetry-rate {item!r}: write NAME=HZ, e.g. gripper=100 or ft_board=20")
        try:
            hz = float(value)
        except ValueError:
            raise ValueError(f"--telemetry-rate {item!r}: {value!r} is not a number of Hz") from None
        if not math.isfinite(hz) or not 0.0 <= hz <= MAX_RATE_HZ:
            raise ValueError(f"--telemetry-rate {item!r}: the rate must be 0 (off) .. {MAX_RATE_HZ:g} Hz")
        targets = [n for n, k in device_kinds.items() if k == name] or ([name] if name in rates else [])
        if not targets:
            raise ValueError(f"--telemetry-rate {item!r}: no device or kind '{name}' (devices: "
                             f"{', '.join(rates)}; kinds: {', '.join(sorted(set(device_kinds.values())))})")
        for target in targets:
            rates[target] = hz
    return rates


def _num(value: float) -> float | None:
    """JSON has no NaN: a missing reading is null."""
    return None if value is None or not math.isfinite(value) else round(float(value), 9)


def drive_fields(drv) -> dict:
    state = drv.power_state.name if drv.power_state is not None else None
    out = {"position": _num(drv.position), "velocity": _num(drv.velocity), "current": _num(drv.current),
           "statusword": drv.statusword, "state": state, "fault": drv.fault}
    torque = getattr(drv, "torque", None)
    if torque is not None:
        out["torque"] = _num(torque)
    return out


def ft_fields(board) -> dict:
    sample = board.latest
    if sample is None:
        return {**{k: None for k in WRENCH_FIELDS}, "saturated": False, "valid": False}
    w = sample.wrench
    return {**{k: _num(w[i]) for i, k in enumerate(WRENCH_FIELDS)},
            "saturated": bool(any(sample.saturated)), "valid": bool(sample.valid)}


def tactile_fields(array) -> dict:
    image = array.latest
    if image is None:
        return {"total_force": None, "cop_x": None, "cop_y": None}
    cop = image.centre_of_pressure
    return {"total_force": _num(image.total_force), "cop_x": None if cop is None else _num(cop[0]),
            "cop_y": None if cop is None else _num(cop[1])}


_FIELDS_BY_KIND = {"servo_amp": drive_fields, "ball_screw_table": drive_fields,
                   "ft_board": ft_fields, "tactile_array": tactile_fields}


class BusRates:
    """Received frames per message (a pump tap) and sent frames, turned into rates."""

    def __init__(self, pump):
        self._pump = pump
        self._counts: Counter[int] = Counter()
        self._unsubscribe = pump.subscribe_all(self._on_frame)
        self._last_t = time.monotonic()
        self._last_sent = pump.counters.frames_out
        self._names: dict[int, str] = {}
        self._last: dict[int, bytes] = {}

    def _on_frame(self, msg) -> None:
        self._counts[msg.arbitration_id] += 1
        self._last[msg.arbitration_id] = msg.data

    def last_frames(self) -> dict:
        """{message name: {"id": identifier, "data": hex}} of the last frame of each message
        heard: what `handctl monitor` decodes for its id and last columns through a daemon."""
        return {self._names.get(arb) or describe(arb): {"id": arb, "data": bytes(data).hex()}
                for arb, data in sorted(self._last.items())}

    def take(self) -> dict:
        now = time.monotonic()
        span = max(1e-6, now - self._last_t)
        counts, self._counts = self._counts, Counter()
        sent = self._pump.counters.frames_out
        rates = {}
        for arb, n in sorted(counts.items()):
            name = self._names.get(arb)
            if name is None:
                name = self._names[arb] = describe(arb)
            rates[name] = round(n / span, 1)
        rates["sent"] = round((sent - self._last_sent) / span, 1)
        self._last_t, self._last_sent = now, sent
        return rates

    def close(self) -> None:
        self._unsubscribe()


class TelemetrySampler:
    """Builds the telemetry messages; ``emit(device, message)`` gets each one."""

    def __init__(self, rig, loop_stats: Callable[[], object], ticker, rates: dict[str, float],
                 emit: Callable[[str, dict], None]):
        self._rig = rig
        self._loop_stats = loop_stats
        self._ticker = ticker
        self._emit = emit
        self._period = rig.period_s
        self._kinds = {n.name: n.kind for n in rig.spec.nodes}
        self.seq: dict[str, int] = {}
        self._every: dict[str, int] = {}
        self.set_rates(rates)
        self._cycle = 0
        self._bus = BusRates(rig.pump)
        self._loop_mark = (time.monotonic(), 0)

    def set_rates(self, rates: dict[str, float]) -> None:
        self.rates = dict(rates)
        self._every = {d: max(1, round(1.0 / (hz * self._period))) for d, hz in rates.items() if hz > 0}

    def decimations(self) -> list[int]:
        """Every stream's sampling interval in periods (idle_clock.py keeps them exact)."""
        return list(self._every.values())

    def effective_rates(self) -> dict[str, float]:
        return {d: round(1.0 / (n * self._period), 3) for d, n in self._every.items()}

    @property
    def rig_time(self) -> float:
        """The loop's periods so far x the period: one a lock-step step, and free-running the
        periods each tick covered (an idle tick covers several; idle_clock.py)."""
        return self._cycle * self._period

    def on_period(self, periods: int = 1) -> None:
        """Called after each tick with the periods it covered (more than one when the loop
        ran late and the ticker skipped slots): a device is sampled when its period count
        crosses a multiple of its decimation, so the rates hold in time even then."""
        before = self._cycle
        self._cycle = cycle = before + max(1, periods)
        t = None
        for device, every in self._every.items():
            if cycle // every == before // every:
                continue
            if t is None:
                t = round(self.rig_time, 6)
            self._sample(device, t)

    def _sample(self, device: str, t: float) -> None:
        kind = self._kinds.get(device)
        if kind is not None:
            fields = _FIELDS_BY_KIND[kind](self._rig.drivers[device])
        elif device == "bus":
            fields = self._bus_fields()
        elif device == "loop":
            fields = self._loop_fields()
        else:
            return
        seq = self.seq.get(device, 0)
        self.seq[device] = seq + 1
        self._emit(device, {"seq": seq, "t": t, **fields})

    def _bus_fields(self) -> dict:
        c = self._rig.pump.counters
        errors = {k.value: n for k, n in c.errors.items()}
        errors.update({"tx_dropped": c.tx_dropped, "tx_errors": c.tx_errors, "malformed": c.malformed,
                       "callback_errors": c.callback_errors})
        return {"load": round(c.bus_load(), 4), "frames_per_s": self._bus.take(), "errors": errors,
                "last_frames": self._bus.last_frames()}

    def _loop_fields(self) -> dict:
        stats = self._loop_stats()
        now = time.monotonic()
        last_t, last_iter = self._loop_mark
        self._loop_mark = (now, stats.iterations)
        rate = (stats.iterations - last_iter) / max(1e-6, now - last_t)
        lateness = getattr(getattr(self._ticker, "stats", None), "lateness_s", None)
        # The last second's ticks only (the deque keeps 100k).
        stride = getattr(self._ticker, "stride", 1)
        recent = list(itertools.islice(reversed(lateness), max(1, round(1.0 / (self._period * stride))))) if lateness else []
        p99 = float(np.percentile(np.asarray(recent), 99)) if recent else None
        return {"rate_hz": round(rate, 1), "overruns": stats.overruns, "iterations": stats.iterations,
                "period_error_p99_s": None if p99 is None else round(p99, 6),
                "late_ticks": getattr(getattr(self._ticker, "stats", None), "late_ticks", 0),
                "stride": stride}

    def close(self) -> None:
        self._bus.close()
