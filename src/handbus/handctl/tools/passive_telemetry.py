"""Telemetry rows decoded from a bus this process only listens to (``handctl record --direct``).

A direct recording has no drivers (bringing the rig up is not a recorder's business), so
the rows are decoded from the frames themselves, in the wire's own units: a listener cannot
know a drive's SDO-configured scale factors or an F/T board's tare.

- F/T board: one row per sample (frame A then B with the same sequence): ``gauge0..5``
  (ADC counts), ``saturated`` (any channel clipped), ``saturation_bits``, ``fault``, ``sequence``.
- CiA 402 drive: one row per SYNC cycle, on TPDO2 after TPDO1: ``statusword``, ``mode``,
  ``velocity_inc_s``, ``position_inc``, ``current_permille``, ``torque_permille``.
- tactile array: one row per whole image (15 segments of one counter): ``total_force`` (N,
  sum of pressure x taxel area), ``cop_x``/``cop_y`` (m, pad frame), ``peak_pa``, ``image``,
  and the scale they were computed with: ``pressure_lsb_pa`` (Pa per code) and ``lsb_source``.

An array's pressure LSB is its own (READ_SCALE, docs/protocol.md), and a listener does not
ask: it must not talk on the bus it records (its commands would be in the recording, and an
array outside pre-operational/operational would not answer anyway), and the rig file's
[sim] tables describe the emulator, not the hardware. So the decoder learns the LSB from
READ_SCALE answers it hears (a host bringing the rig up while it records: ``lsb_source``
"read_scale"), and until then takes the default 0.5 kPa (``lsb_source`` "default": the
pressure columns of such rows are right only for a 0.5 kPa array; raw.blf keeps the codes
to convert again).

``t`` is rig time where the rig has one on the wire (lock-step rig file and SYNCs seen: SYNCs
so far x the period), else the frame's receive time since the first frame. Each device's
``seq`` counts its rows from 0, as the daemon's telemetry does.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from handbus.protocol.cob_id import FUNCTION_OF, Function
from handbus.protocol.ft_board import (SATURATION_MASK, STATUS_FAULT, FtCommand, FtResult, decode_response,
                                       decode_sample_half)
from handbus.protocol.pdo import decode_tpdo1, decode_tpdo2
from handbus.protocol.tactile import decode_segment
from handbus.protocol.tactile_layout import (PRESSURE_LSB_PA, PRESSURE_LSB_RANGE_PA, SEGMENTS_PER_IMAGE, TAXEL_AREA_M2,
                                             TAXEL_COUNT, TAXEL_XY)

Sink = Callable[[str, int, float, dict], None]


class PassiveTelemetry:
    """Feed it every frame (``on_frame``); it calls ``sink(device, seq, t, values)`` per row."""

    def __init__(self, sink: Sink, spec=None):
        self.sink = sink
        self._names = {n.node_id: n.name for n in spec.nodes} if spec is not None else {}
        self._period = spec.clock.period_s if spec is not None and spec.clock.mode == "lock-step" else None
        self._syncs = 0
        self._t0: float | None = None
        self._seq: dict[str, int] = {}
        self._ft_a: dict[int, tuple] = {}
        self._tpdo1: dict[int, tuple] = {}
        self._images: dict[int, tuple[int, bytearray, set]] = {}
        self._lsb_heard: dict[int, float] = {}  # node -> Pa per code from a READ_SCALE answer
        self.malformed = 0

    def _device(self, node: int) -> str:
        return self._names.get(node, f"node{node}")

    def _time(self, msg) -> float:
        if self._period is not None and self._syncs:
            return self._syncs * self._period
        ts = msg.timestamp or 0.0
        if self._t0 is None:
            self._t0 = ts
        return ts - self._t0

    def _emit(self, node: int, t: float, values: dict) -> None:
        device = self._device(node)
        seq = self._seq.get(device, 0)
        self._seq[device] = seq + 1
        self.sink(device, seq, t, values)

    def on_frame(self, msg) -> None:
        entry = FUNCTION_OF.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_remote_frame:
            return
        fn, node = entry
        if fn is Function.SYNC:
            self._syncs += 1
            return
        try:
            if fn is Function.FT_SAMPLE_A:
                self._ft_a[node] = decode_sample_half(bytes(msg.data))
            elif fn is Function.FT_SAMPLE_B:
                self._ft_sample(node, decode_sample_half(bytes(msg.data)), msg)
            elif fn is Function.TPDO1:
                self._tpdo1[node] = decode_tpdo1(bytes(msg.data))
            elif fn is Function.TPDO2:
                self._drive_cycle(node, decode_tpdo2(bytes(msg.data)), msg)
            elif fn is Function.TACTILE_SEGMENT:
                self._segment(node, decode_segment(bytes(msg.data)), msg)
            elif fn is Function.TACTILE_RESPONSE:
                self._tactile_response(node, decode_response(bytes(msg.data)))
        except Exception:  # noqa: BLE001 - a malformed frame makes no row; it is in the raw log
            self.malformed += 1

    def _ft_sample(self, node: int, b, msg) -> None:
        a = self._ft_a.pop(node, None)
        if a is None or a.sequence != b.sequence:
            return                          # a torn sample: its A frame was lost
        status = a.status
        counts = (*a.counts, *b.counts)
        values = {f"gauge{i}": c for i, c in enumerate(counts)}
        values.update(saturated=bool(status & SATURATION_MASK), saturation_bits=status & SATURATION_MASK,
                      fault=bool(status & STATUS_FAULT), sequence=a.sequence)
        self._emit(node, self._time(msg), values)

    def _drive_cycle(self, node: int, tpdo2, msg) -> None:
        tpdo1 = self._tpdo1.pop(node, None)
        if tpdo1 is None:
            return
        self._emit(node, self._time(msg), {
            "statusword": tpdo1.statusword, "mode": tpdo1.mode_display, "velocity_inc_s": tpdo1.velocity_actual,
            "position_inc": tpdo2.position_actual, "current_permille": tpdo2.current_actual,
            "torque_permille": tpdo2.torque_actual})

    def pressure_lsb_pa(self, node: int) -> tuple[float, str]:
        """(Pa per code, where it came from: "read_scale" or "default") for the array ``node``."""
        if node in self._lsb_heard:
            return self._lsb_heard[node], "read_scale"
        return PRESSURE_LSB_PA, "default"

    def _tactile_response(self, node: int, reply) -> None:
        if reply.command == FtCommand.READ_SCALE and reply.result == FtResult.OK \
                and PRESSURE_LSB_RANGE_PA[0] <= reply.value <= PRESSURE_LSB_RANGE_PA[1]:
            self._lsb_heard[node] = float(reply.value)

    def _segment(self, node: int, seg, msg) -> None:
        image = self._images.get(node)
        if image is None or image[0] != seg.image_counter:
            image = (seg.image_counter, bytearray(SEGMENTS_PER_IMAGE * 6), set())
            self._images[node] = image
        counter, codes, seen = image
        codes[seg.index * 6:seg.index * 6 + 6] = seg.taxels
        seen.add(seg.index)
        if len(seen) == SEGMENTS_PER_IMAGE:
            del self._images[node]
            lsb, lsb_source = self.pressure_lsb_pa(node)
            pressure = np.frombuffer(bytes(codes[:TAXEL_COUNT]), dtype=np.uint8) * lsb
            total = float(pressure.sum())
            if total > 0:
                cop_x, cop_y = (float(v) for v in (pressure @ TAXEL_XY) / total)
            else:
                cop_x = cop_y = 0.0
            self._emit(node, self._time(msg), {"total_force": total * TAXEL_AREA_M2, "cop_x": cop_x,
                                               "cop_y": cop_y, "peak_pa": float(pressure.max()), "image": counter,
                                               "pressure_lsb_pa": lsb, "lsb_source": lsb_source})
