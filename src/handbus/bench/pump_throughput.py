"""How many F/T sample frames per second the FramePump receives, dispatches and decodes.

Compared against the naive python-can way: a ``can.Notifier`` thread calling a listener
that decodes every frame with cantools ``db.decode_message`` from ``hand.dbc``.

Three pairs of figures, each frames/s on one core:

- ``dispatch``: the pump's dispatch path fed directly in a tight loop (frame-bit
  counting, counters, O(1) dispatch, precompiled ``struct`` decode in the subscriber),
  against cantools ``decode_message`` alone in the same loop. This is the per-core cost
  of handling a frame, without any interface. Both are timed in CPU time of the thread
  (``time.thread_time``), so a preemption by another process on the shared machine does
  not count against either, and they are measured alternately, best of at least three
  runs each, so a slow patch of the machine hits both.
- ``virtual``: end to end on python-can's virtual bus, the receive queue pre-filled with
  ``n_frames`` frames, timed from start until the last one is decoded: FramePump (reader
  thread + batches to the loop) against ``can.Notifier`` + cantools listener. Here
  python-can's own ``recv`` cost is part of both figures.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import struct
import threading
import time

import can
import cantools

from handbus.bus import FramePump

__all__ = ["measure_pump_throughput"]

# Used only if the shipped hand.dbc is missing: the F/T sample A layout of protocol.md.
_FALLBACK_DBC = """VERSION ""
NS_ :
BS_:
BU_: FtBoard Host
BO_ 256 FT_SAMPLE_A: 8 FtBoard
 SG_ Gauge0 : 0|12@1+ (1,0) [0|4095] "counts" Host
 SG_ Gauge1 : 16|12@1+ (1,0) [0|4095] "counts" Host
 SG_ Gauge2 : 32|12@1+ (1,0) [0|4095] "counts" Host
 SG_ Sequence : 48|8@1+ (1,0) [0|255] "" Host
 SG_ Status : 56|8@1+ (1,0) [0|255] "" Host
"""

_channel_ids = itertools.count()


def _load_db():
    try:
        from handbus.protocol import definition_path

        path = definition_path("hand.dbc")
        if path.is_file():
            db = cantools.database.load_string(path.read_text(), database_format="dbc")
            return db, db.get_message_by_name("FT_SAMPLE_A"), "hand.dbc"
    except Exception:  # noqa: BLE001 - benchmark falls back to its own definition
        pass
    db = cantools.database.load_string(_FALLBACK_DBC, database_format="dbc")
    return db, db.get_message_by_name("FT_SAMPLE_A"), "built-in DBC"


def _fast_decoder():
    try:
        from handbus.protocol.ft_board import decode_sample_half

        return decode_sample_half, "handbus.protocol.ft_board.decode_sample_half"
    except Exception:  # noqa: BLE001
        unpack = struct.Struct("<HHHBB").unpack_from
        return unpack, "struct <HHHBB"


def _frames(frame_id: int, n: int) -> list[can.Message]:
    out = []
    for i in range(n):
        raw = os.urandom(6)
        c0, c1, c2 = (v & 0x0FFF for v in struct.unpack("<HHH", raw))
        data = struct.pack("<HHHBB", c0, c1, c2, i & 0xFF, 0)
        out.append(
            can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=1000.0 + i * 1e-4)
        )
    return out


def _dispatch_rate(frames, frame_id, decode, clock=time.perf_counter) -> float:
    bus = can.Bus(interface="virtual", channel=f"bench-dispatch-{next(_channel_ids)}")
    try:
        pump = FramePump(bus)
        count = [0]

        def on_sample(msg, decode=decode, count=count):
            decode(msg.data)
            count[0] += 1

        pump.subscribe(frame_id, on_sample, node="ft0")
        batch_size = 512
        batches = [frames[i : i + batch_size] for i in range(0, len(frames), batch_size)]
        t0 = clock()
        for batch in batches:
            pump._dispatch_batch(batch)
        dt = clock() - t0
        assert count[0] == len(frames)
        pump.close()
        return len(frames) / dt
    finally:
        bus.shutdown()


def _cantools_rate(frames, db, clock=time.perf_counter) -> float:
    decode = db.decode_message
    t0 = clock()
    for msg in frames:
        decode(msg.arbitration_id, msg.data)
    return len(frames) / (clock() - t0)


def _prefilled_virtual(frames):
    name = f"bench-virtual-{next(_channel_ids)}"
    rx = can.Bus(interface="virtual", channel=name, preserve_timestamps=True)
    tx = can.Bus(interface="virtual", channel=name, preserve_timestamps=True)
    for msg in frames:
        tx.send(msg)
    return rx, tx


def _pump_virtual_rate(frames, frame_id, decode) -> float:
    rx, tx = _prefilled_virtual(frames)
    n = len(frames)

    async def run() -> float:
        done = asyncio.Event()
        count = [0]

        def on_sample(msg):
            decode(msg.data)
            count[0] += 1
            if count[0] == n:
                done.set()

        pump = FramePump(rx)
        pump.subscribe(frame_id, on_sample, node="ft0")
        t0 = time.perf_counter()
        pump.start()
        await asyncio.wait_for(done.wait(), timeout=600)
        dt = time.perf_counter() - t0
        await pump.stop()
        return n / dt

    try:
        return asyncio.run(run())
    finally:
        rx.shutdown()
        tx.shutdown()


def _notifier_rate(frames, db) -> float:
    rx, tx = _prefilled_virtual(frames)
    n = len(frames)
    done = threading.Event()
    count = [0]

    class DecodeListener(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            db.decode_message(msg.arbitration_id, msg.data)
            count[0] += 1
            if count[0] == n:
                done.set()

    try:
        t0 = time.perf_counter()
        notifier = can.Notifier(rx, [DecodeListener()], timeout=0.05)
        if not done.wait(timeout=600):
            raise RuntimeError("baseline did not receive all frames")
        dt = time.perf_counter() - t0
        notifier.stop()
        return n / dt
    finally:
        rx.shutdown()
        tx.shutdown()


def measure_pump_throughput(n_frames: int = 50000, repeats: int = 3) -> dict:
    """Frames/s of FramePump vs can.Notifier + cantools, per core. See the module docstring.

    Each figure is the best of ``repeats`` runs (the least disturbed by other load).
    """
    db, message, dbc_source = _load_db()
    decode, decoder_name = _fast_decoder()
    frames = _frames(message.frame_id, n_frames)
    # warm-up (header caches, imports) on a slice, not timed
    _dispatch_rate(frames[:1000], message.frame_id, decode)

    def best(fn, *args) -> float:
        return max(fn(*args) for _ in range(max(1, repeats)))

    dispatch = cantools_only = 0.0
    for _ in range(max(3, repeats)):  # alternately, CPU time: see the module docstring
        dispatch = max(dispatch, _dispatch_rate(frames, message.frame_id, decode, time.thread_time))
        cantools_only = max(cantools_only, _cantools_rate(frames, db, time.thread_time))
    pump_virtual = best(_pump_virtual_rate, frames, message.frame_id, decode)
    notifier = best(_notifier_rate, frames, db)
    return {
        "n_frames": n_frames,
        "message": f"{message.name} 0x{message.frame_id:03X} ({dbc_source})",
        "pump_decoder": decoder_name,
        "dispatch_frames_per_s": round(dispatch),
        "dispatch_us_per_frame": round(1e6 / dispatch, 3),
        "cantools_decode_frames_per_s": round(cantools_only),
        "cantools_us_per_frame": round(1e6 / cantools_only, 3),
        "dispatch_speedup": round(dispatch / cantools_only, 2),
        "pump_virtual_frames_per_s": round(pump_virtual),
        "notifier_cantools_virtual_frames_per_s": round(notifier),
        "virtual_speedup": round(pump_virtual / notifier, 2),
    }


if __name__ == "__main__":  # pragma: no cover
    for key, value in measure_pump_throughput().items():
        print(f"{key}: {value}")
