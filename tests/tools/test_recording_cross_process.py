"""handctl record --direct as its own process, listening to a rig that runs across processes:
hand-sim (the emulated nodes) in one, the host rig stepping it in this one, over a private
udp_multicast port. The recording must hold every frame its pump counted, and the decoded
telemetry must have no gaps."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import os

import numpy as np
import pytest

from handbus.devices.rig import Rig
from handbus.protocol.cob_id import SYNC_ID
from handbus.rig_file import load_rig
from handbus.recording import read_recording
from tools_fixtures import REFERENCE_RIG, Stepper, free_udp_port, start_hand_sim, stop_process


@pytest.fixture
async def udp_rig():
    port = free_udp_port()
    proc = start_hand_sim(REFERENCE_RIG, port)
    spec = load_rig(REFERENCE_RIG).with_bus(interface="udp_multicast", options={"port": port})
    rig = await Rig.open(spec)
    try:
        await rig.bring_up(presence_timeout_s=10.0)
        yield rig, port
    finally:
        await rig.close()
        stop_process(proc)


async def test_record_direct_in_its_own_process_has_every_frame(udp_rig, tmp_path):
    rig, port = udp_rig
    out = tmp_path / "rec"
    env = {**os.environ, "HANDBUS_LOCK_DIR": str(tmp_path / "locks")}
    async with Stepper(rig) as stepper:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "handbus.handctl.main", "record", "--direct", "--rig", str(REFERENCE_RIG),
            "--port", str(port), "--out", str(out), "--for", "3",
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        stdout, stderr = await asyncio.wait_for(proc.communicate(), 120)
    recording = read_recording(out)
    m = recording.manifest
    # datagrams the kernel dropped before the recorder's socket read them (a CPU-starved
    # process on a shared machine): counted and reported, never silent
    kernel_drops = m["transport"]["udp_kernel_drops"]
    assert proc.returncode == (1 if kernel_drops else 0), stderr.decode()
    assert "recorded" in stdout.decode() and "DROPPED" not in stdout.decode()
    assert ("the kernel dropped" in stderr.decode()) == bool(kernel_drops)

    frames = list(recording.frames())
    assert m["complete"] and m["dropped"] == 0
    # the recorder's own promise, exactly: every frame its pump received is in the log
    assert len(frames) == m["raw"]["frames"] == m["raw"]["pump_frames_in"] > 0
    syncs = [f.data[0] for f in frames if f.arbitration_id == SYNC_ID]
    assert len(syncs) > 50, f"only {len(syncs)} SYNCs in 3 s (stepped {stepper.steps})"
    missing_syncs = sum((b - a) % 240 - 1 for a, b in zip(syncs, syncs[1:]))
    assert missing_syncs <= kernel_drops, f"{missing_syncs} SYNCs missing, only {kernel_drops} datagrams dropped"
    if kernel_drops:
        return          # the decoded rows below would have gaps where datagrams were lost
    for device in ("ft_left", "ft_right", "gripper", "table"):
        table = recording.telemetry(device)
        seq = np.asarray(table.column("seq"))
        assert seq.size > 0 and seq[0] == 0 and np.all(np.diff(seq) == 1)
        t = np.asarray(table.column("t"))
        assert np.all(np.diff(t) > 0)
    # F/T sample counters on the wire step by one per SYNC: the decoded rows have them all
    ft_seq = np.asarray(recording.telemetry("ft_left").column("sequence"))
    assert np.all(np.diff(ft_seq) % 256 == 1)
