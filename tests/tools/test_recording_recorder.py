"""The recorder on the emulated rig and under load: every frame in the BLF, telemetry in
Parquet with contiguous sequence numbers, a recorder that falls behind says so and counts
exactly what it dropped, and a killed recorder leaves readable files."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import uuid

import can
import numpy as np
import pyarrow as pa
import pytest

from handbus.bus import FramePump
from handbus.protocol.cob_id import SYNC_ID
from handbus.experiments.runner import open_rig
from handbus.recording import Recorder, read_recording
from handbus.handctl.tools.passive_telemetry import PassiveTelemetry


async def test_recording_a_running_rig_keeps_every_frame_and_every_row(tmp_path):
    emu = await open_rig()
    try:
        pump = emu.rig.pump
        rec = Recorder(tmp_path / "rec", rig_name=emu.spec.name)
        rec.start(pump)                       # what hand-daemon does: the rig's own pump
        decoder = PassiveTelemetry(rec.telemetry, emu.spec)
        untaps = [pump.subscribe_all(decoder.on_frame), pump.subscribe_sent(decoder.on_frame)]   # SYNC is sent
        servo = emu.rig.servo()
        syncs_before = emu.rig.sync_stats.syncs
        for seq in range(300):
            await emu.step()
            rec.telemetry("gripper_driver", seq, emu.time, {"position_raw": servo.position_raw,
                                                           "velocity_raw": servo.velocity_raw,
                                                           "statusword": servo.statusword})
        for untap in untaps:
            untap()
        syncs = emu.rig.sync_stats.syncs - syncs_before
        summary = await rec.stop()
    finally:
        await emu.close()

    recording = read_recording(tmp_path / "rec")
    m = recording.manifest
    assert m["complete"] is True and summary.dropped == 0 and m["dropped"] == 0
    frames = list(recording.frames())
    # every frame the pump received and sent while recording, nothing more
    assert len(frames) == summary.frames == m["raw"]["pump_frames_in"] + m["raw"]["pump_frames_out"]
    assert m["raw"]["pump_frames_in"] > 3000
    sent_syncs = [f for f in frames if f.arbitration_id == SYNC_ID and not f.is_rx]
    assert len(sent_syncs) == syncs == 300
    counters = [f.data[0] for f in sent_syncs]
    assert all((b - a) % 240 == 1 for a, b in zip(counters, counters[1:])), "a SYNC is missing or out of order"
    # the F/T boards answer each SYNC with an A and a B frame
    assert sum(1 for f in frames if f.arbitration_id == 0x103) >= 299

    driver = recording.telemetry("gripper_driver")
    assert driver.column("seq").to_pylist() == list(range(300))
    assert driver.schema.field("position_raw").type == pa.int64()
    for device in ("ft_left", "ft_right", "gripper", "table", "tactile_left"):
        table = recording.telemetry(device)
        seq = np.asarray(table.column("seq"))
        assert seq[0] == 0 and np.all(np.diff(seq) == 1), f"{device}: seq not contiguous"
        assert m["telemetry"][device]["rows"] == table.num_rows
    assert recording.telemetry("ft_left").num_rows >= 299
    # the passive decoder's time is rig time: one period per SYNC
    t = np.asarray(recording.telemetry("gripper").column("t"))
    assert np.allclose(np.diff(t), emu.spec.clock.period_s)
    assert summary.telemetry_rows == m["telemetry_rows"] == sum(summary.telemetry.values())


async def test_a_recorder_that_falls_behind_says_so_and_counts_every_drop(tmp_path):
    channel = f"rec-{uuid.uuid4()}"
    sender = can.Bus(interface="virtual", channel=channel)
    pump = FramePump(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    pump.start()
    calls = []
    # 16 frames of queue, and a writer that needs 50 ms per frame: it must fall behind
    rec = Recorder(tmp_path / "slow", rig_name="test", queue_limit=16, behind_fraction=0.5, writer_delay_s=0.05)
    rec.on_behind = calls.append
    rec.start(pump)
    n = 400
    for i in range(n):
        sender.send(can.Message(arbitration_id=0x181, data=i.to_bytes(4, "little"), is_extended_id=False))
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 120          # a safety net on a loaded machine, not a speed check
    while pump.counters.frames_in < n and loop.time() < deadline:
        await asyncio.sleep(0.01)
    assert pump.counters.frames_in == n
    stats = rec.stats()
    assert stats.behind and stats.dropped > 0
    assert calls and calls[0].behind
    summary = await rec.stop()
    await pump.stop()
    sender.shutdown()

    assert summary.frames + summary.dropped_frames == n            # nothing unaccounted for
    assert summary.dropped == summary.dropped_frames > 0
    recording = read_recording(tmp_path / "slow")
    frames = list(recording.frames())
    assert len(frames) == summary.frames
    values = [int.from_bytes(f.data, "little") for f in frames]
    assert values == sorted(values) and len(set(values)) == len(values)   # in order, no duplicates
    m = recording.manifest
    assert m["raw"]["dropped"] == summary.dropped_frames and m["raw"]["frames_seen"] == n
    assert m["behind_events"] >= 1


async def test_telemetry_rows_dropped_when_the_row_queue_is_full_are_counted(tmp_path):
    # the writer is busy for a second with 20 slow frames while 100 rows arrive at once:
    # 10 fit the row queue, 90 are dropped, and each is counted
    rec = Recorder(tmp_path / "rows", rig_name="test", queue_limit=10, writer_delay_s=0.05)
    calls = []
    rec.on_behind = calls.append
    rec.start(None)
    for i in range(10):
        rec.frame(can.Message(arbitration_id=0x103, data=bytes(8), is_extended_id=False))
    for i in range(100):
        rec.telemetry("ft", i, i * 0.001, {"fx": float(i)})
    stats = rec.stats()
    assert stats.behind and stats.dropped_rows == 90
    assert calls and calls[-1].dropped_rows >= 1
    summary = await rec.stop()
    table = read_recording(tmp_path / "rows").telemetry("ft")
    assert table.column("seq").to_pylist() == list(range(10))
    assert summary.telemetry_rows == 10 and summary.dropped_rows == 90 and summary.dropped == 90


async def test_columns_keep_their_types_and_widen_int_to_float(tmp_path):
    rec = Recorder(tmp_path / "types", rig_name="test", group_rows=3)
    rec.start(None)
    rows = [
        {"n": 1, "x": 1.5, "ok": True, "state": "ready", "rates": {"SYNC": 500.0}},
        {"n": 2, "x": 2.5, "ok": False, "state": "armed", "rates": {"SYNC": 499.0}},
        {"n": 3, "x": 3.5, "ok": True, "state": "armed", "rates": {}},
        {"n": 4.25, "x": 4.5, "ok": True, "state": "running", "extra": 7},     # n widens, extra appears
    ]
    for seq, values in enumerate(rows):
        rec.telemetry("dev", seq, seq * 0.1, values)
    await rec.stop()
    table = read_recording(tmp_path / "types").telemetry("dev")
    assert table.column("seq").to_pylist() == [0, 1, 2, 3]
    assert table.column("n").to_pylist() == [1.0, 2.0, 3.0, 4.25]
    assert table.column("ok").to_pylist() == [True, False, True, True]
    assert table.column("state").to_pylist() == ["ready", "armed", "armed", "running"]
    assert json.loads(table.column("rates").to_pylist()[0]) == {"SYNC": 500.0}
    assert table.column("extra").to_pylist() == [None, None, None, 7]


_KILLED_WRITER = r"""
import os, sys, time, signal
from pathlib import Path
import can
from handbus.recording import Recorder
rec = Recorder(Path(sys.argv[1]), rig_name="doomed", group_rows=100)
rec.start(None)
for i in range(1050):
    rec.telemetry("ft", i, i * 0.002, {"fx": i * 0.5})
for i in range(6000):
    rec.frame(can.Message(timestamp=1000.0 + i * 1e-4, arbitration_id=0x103, is_extended_id=False,
                          data=i.to_bytes(4, "little") + bytes(4)))
parts = Path(sys.argv[1]) / "telemetry" / "ft"
while len(list(parts.glob("part-*.parquet"))) < 10 or rec.stats().frames < 6000:
    time.sleep(0.01)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_recorder_loses_at_most_the_group_in_progress(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    recording = read_recording(out)
    assert recording.manifest["complete"] is False
    table = recording.telemetry("ft")
    # ten whole groups of 100 made it; the last 50 rows were still being collected
    assert table.column("seq").to_pylist() == list(range(1000))
    assert not list((out / "telemetry" / "ft").glob("*.tmp"))
    frames = list(recording.frames())
    # BLF: every complete container is readable (one container holds ~2 700 classic frames)
    assert 2000 <= len(frames) <= 6000
    assert [int.from_bytes(f.data[:4], "little") for f in frames] == list(range(len(frames)))


def test_bad_recorder_parameters_are_refused(tmp_path):
    with pytest.raises(ValueError, match="queue_limit"):
        Recorder(tmp_path, rig_name="x", queue_limit=0)
    with pytest.raises(ValueError, match="behind_fraction"):
        Recorder(tmp_path, rig_name="x", behind_fraction=0)
    with pytest.raises(FileNotFoundError, match="not a recording"):
        read_recording(tmp_path / "nothing-here")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        read_recording(tmp_path / "empty")
