"""MCAP recordings: the emulated rig recorded as `handctl record --direct --format mcap` makes
it, next to a BLF recorder on the same pump; the MCAP file reads back with the mcap reader,
holds every frame and every telemetry row, every message validates against its channel's
JSON Schema; a BLF + Parquet recording converts with the same content; replay of an MCAP
recording puts the recorded frames back on a bus; daemon-shaped telemetry (wrench, drive,
tactile) lands on its Foxglove-shaped channels."""

from __future__ import annotations

import asyncio
import base64
import json
from collections import Counter

import can
import pytest

mcap = pytest.importorskip("mcap")
jsonschema = pytest.importorskip("jsonschema")

from mcap.reader import make_reader  # noqa: E402

from handbus.bus import FramePump  # noqa: E402
from handbus.experiments.runner import open_rig  # noqa: E402
from handbus.handctl.main import main as handctl_main  # noqa: E402
from handbus.handctl.tools.passive_telemetry import PassiveTelemetry  # noqa: E402
from handbus.recording import McapRecorder, Recorder, read_recording  # noqa: E402
from handbus.recording.mcap_convert import convert_recording  # noqa: E402
from handbus.recording.mcap_reader import mcap_frames, mcap_messages  # noqa: E402
from handbus.recording.mcap_schemas import SCHEMAS  # noqa: E402
from tools_fixtures import Stepper, listener_bus  # noqa: E402


def _key(msg):
    return msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data)


async def _record_both(blf_dir, mcap_dir, steps: int = 150):
    """One pump, two recorders: what the MCAP file holds can be compared with the BLF one."""
    emu = await open_rig(link="virtual")      # the listener bus hears its virtual channel
    try:
        pump = FramePump(listener_bus(emu.spec.bus["channel"]), owns_bus=True)
        pump.start()
        blf = Recorder(blf_dir, rig_name="reference")
        mc = McapRecorder(mcap_dir, rig_name="reference", spec=emu.spec)
        rows = []

        def sink(device, seq, t, values):
            rows.append((device, seq))
            blf.telemetry(device, seq, t, values)
            mc.telemetry(device, seq, t, values)

        decoder = PassiveTelemetry(sink, emu.spec)
        blf.start(pump)
        mc.start(pump)
        untap = pump.subscribe_all(decoder.on_frame)
        async with Stepper(emu.rig) as stepper:
            await stepper.until(steps)
        untap()
        await pump.stop()               # no frame after this: both recorders saw the same ones
        await blf.stop()
        summary = await mc.stop()
        return emu.spec, rows, summary
    finally:
        await emu.close()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    base = tmp_path_factory.mktemp("mcap")
    spec, rows, summary = asyncio.run(_record_both(base / "blf", base / "mcap"))
    return {"blf": base / "blf", "mcap": base / "mcap", "spec": spec, "rows": rows, "summary": summary}


@pytest.fixture(autouse=True)
def _lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path / "locks"))


def _check_file(path):
    """Every channel has a valid JSON Schema and every message validates against it."""
    counts = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "the file has no summary: the writer did not finish it"
        validators = {}
        for sid, schema in summary.schemas.items():
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(doc)
            assert doc == SCHEMAS[schema.name]
            validators[sid] = jsonschema.Draft202012Validator(doc)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            validators[schema.id].validate(json.loads(message.data))
            counts[channel.topic] += 1
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts == Counter({c.topic: summary.statistics.channel_message_counts[cid]
                              for cid, c in summary.channels.items()})
    return counts, attachments, metadata


def test_mcap_recording_holds_every_frame_and_row_and_validates(recorded):
    blf = read_recording(recorded["blf"])
    rec = read_recording(recorded["mcap"])
    assert rec.format == "mcap" and rec.manifest["complete"] is True
    counts, attachments, metadata = _check_file(rec.raw_path)

    blf_frames = [_key(m) for m in blf.frames()]
    assert len(blf_frames) > 1500
    assert sorted(_key(m) for m in rec.frames()) == sorted(blf_frames)
    assert counts["/can/frames"] == len(blf_frames) == rec.manifest["raw"]["frames"]

    rows = Counter(d for d, _ in recorded["rows"])
    assert recorded["summary"].telemetry == dict(rows)
    by_device = Counter()
    for topic, n in counts.items():
        parts = topic.strip("/").split("/")
        if parts[0] != "can" and parts[-1] != "image":
            by_device[parts[0]] += n
    assert by_device == rows
    # the passive decoder's tactile rows are TactileContact; its images come from the frames
    spec = recorded["spec"]
    arrays = [n.name for n in spec.nodes if n.kind == "tactile_array"]
    assert arrays
    for name in arrays:
        assert counts[f"/{name}/tactile"] == rows[name]
        assert counts[f"/{name}/image"] >= rows[name] - 1 > 0
    for _t, _s, body, _ns in mcap_messages(rec.raw_path, [f"/{arrays[0]}/image"]):
        assert len(base64.b64decode(body["data"])) == body["width"] * body["height"] == 90
    assert f"rig/{spec.source.name}" in attachments
    assert attachments[f"rig/{spec.source.name}"] == spec.source.read_bytes()
    assert any(name.startswith("calibration/") for name in attachments)
    assert metadata["handbus"]["rig"] == "reference" and "nodes" in metadata["rig"]


def test_blf_parquet_recording_converts_with_every_frame_and_row(recorded, tmp_path, capsys):
    out = tmp_path / "converted.mcap"
    rc = handctl_main(["convert", str(recorded["blf"]), "--out", str(out), "--rig", str(recorded["spec"].source)])
    assert rc == 0, capsys.readouterr().err
    counts, attachments, _ = _check_file(out)
    blf = read_recording(recorded["blf"])
    assert counts["/can/frames"] == sum(1 for _ in blf.frames())
    for device in blf.devices:
        n = blf.telemetry(device).num_rows
        assert sum(c for t, c in counts.items() if t.startswith(f"/{device}/") and not t.endswith("/image")) == n
    assert "manifest.json" in attachments
    # the same channels as a recording made as MCAP
    direct, _, _ = _check_file(read_recording(recorded["mcap"]).raw_path)
    assert set(counts) == set(direct)
    assert handctl_main(["convert", str(recorded["blf"]), "--out", str(out)]) == 2     # exists: refused


def test_replay_of_an_mcap_recording_reproduces_its_frames(recorded, capsys):
    rec = read_recording(recorded["mcap"])
    recorded_frames = [_key(m) for m in mcap_frames(rec.raw_path)]
    for source in (recorded["mcap"], rec.raw_path):       # the directory and the file
        channel = f"replay-mcap-{source.name}"
        listener = listener_bus(channel)
        try:
            rc = handctl_main(["replay", str(source), "--interface", "virtual", "--channel", channel,
                               "--speed", "0", "--no-progress"])
            assert rc == 0, capsys.readouterr().err
            replayed = []
            while (msg := listener.recv(0.2)) is not None:
                replayed.append(_key(msg))
        finally:
            listener.shutdown()
        assert replayed == recorded_frames


def test_daemon_shaped_rows_land_on_foxglove_shaped_channels(tmp_path):
    from handbus.recording.mcap_schemas import grasp_force
    rec = McapRecorder(tmp_path / "d", rig_name="t")
    rec.add_source(lambda now: [grasp_force(0.5, 1.9, 2.0, "force_servo", now)], period_s=0.01)
    rec.start(None)
    for i in range(20):
        rec.telemetry("ft_left", i, i * 0.02, {"fx": 0.1, "fy": None, "fz": 2.0 + i, "mx": 0.0, "my": 0.0,
                                              "mz": 0.0, "saturated": False, "valid": True})
        rec.telemetry("gripper", i, i * 0.02, {"position": 0.01, "velocity": float("nan"), "current": 0.3,
                                              "statusword": 0x637, "state": "OPERATION_ENABLED", "fault": None,
                                              "torque": 0.02})
        rec.telemetry("loop", i, i * 0.02, {"rate_hz": 500.0, "overruns": 0})
        rec.frame(can.Message(timestamp=1.0 + i, arbitration_id=0x80, data=b"", is_rx=True))
    summary = rec.stop_sync()
    assert summary.telemetry == {"ft_left": 20, "gripper": 20, "loop": 20} and summary.frames == 20
    counts, _, _ = _check_file(rec.path)
    assert counts["/ft_left/wrench"] == counts["/gripper/motor"] == counts["/gripper/joint_states"] == 20
    assert counts["/loop/telemetry"] == 20 and counts["/grasp"] >= 1
    wrench = [b for _t, _s, b, _n in mcap_messages(rec.path, ["/ft_left/wrench"])]
    assert [w["force"]["z"] for w in wrench] == [2.0 + i for i in range(20)] and wrench[0]["force"]["y"] is None
    joint = next(b for _t, _s, b, _n in mcap_messages(rec.path, ["/gripper/joint_states"]))
    assert joint["joints"] == [{"name": "gripper", "position": 0.01, "effort": 0.02}]


def test_a_killed_writers_file_reads_up_to_its_last_complete_chunk(tmp_path):
    """No summary, no footer, a torn last chunk: the frames before it read back in order."""
    import os
    rec = McapRecorder(tmp_path / "k", rig_name="t")
    rec.start(None)
    sent = []
    for i in range(30_000):
        msg = can.Message(timestamp=1.0 + i * 1e-4, arbitration_id=0x180 + i % 5, data=os.urandom(8), is_rx=True)
        sent.append(_key(msg))
        rec.frame(msg)
    rec.stop_sync()
    data = rec.path.read_bytes()
    rec.path.write_bytes(data[:len(data) * 2 // 3])
    got = [_key(m) for m in mcap_frames(rec.path)]
    assert 0 < len(got) < len(sent)
    assert got == sent[:len(got)]


async def test_handctl_record_direct_format_mcap_in_its_own_process(tmp_path):
    """The CLI path: hand-sim in one process, the host rig stepping it here, `handctl record
    --direct --format mcap` in a third; the file holds every frame its pump counted."""
    import os
    import subprocess
    import sys

    from handbus.devices.rig import Rig
    from handbus.rig_file import load_rig
    from tools_fixtures import REFERENCE_RIG, free_udp_port, start_hand_sim, stop_process

    port = free_udp_port()
    sim = start_hand_sim(REFERENCE_RIG, port)
    out = tmp_path / "rec"
    try:
        rig = await Rig.open(load_rig(REFERENCE_RIG).with_bus(interface="udp_multicast", options={"port": port}))
        try:
            await rig.bring_up(presence_timeout_s=10.0)
            async with Stepper(rig):
                proc = await asyncio.create_subprocess_exec(
                    sys.executable, "-m", "handbus.handctl.main", "record", "--direct", "--rig", str(REFERENCE_RIG),
                    "--port", str(port), "--out", str(out), "--for", "3", "--format", "mcap",
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                    env={**os.environ, "HANDBUS_LOCK_DIR": str(tmp_path / "locks")})
                stdout, stderr = await asyncio.wait_for(proc.communicate(), 120)
        finally:
            await rig.close()
    finally:
        stop_process(sim)
    rec = read_recording(out)
    m = rec.manifest
    kernel_drops = m["transport"]["udp_kernel_drops"]
    assert proc.returncode == (1 if kernel_drops else 0), stderr.decode()
    assert "recording.mcap" in stdout.decode()
    assert rec.format == "mcap" and m["complete"] and m["dropped"] == 0
    counts, attachments, _ = _check_file(rec.raw_path)
    assert counts["/can/frames"] == m["raw"]["frames"] == m["raw"]["pump_frames_in"] > 0
    assert f"rig/{REFERENCE_RIG.name}" in attachments
    assert sum(n for t, n in counts.items() if t.split("/")[-1] not in ("frames", "image")) == m["telemetry_rows"] > 0
