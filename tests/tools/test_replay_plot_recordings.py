"""handctl replay and plot on a recording of the emulated rig: a replay puts the recorded
frames back on a bus in the same order, byte for byte; plot draws telemetry and raw logs;
bad input is refused with exit 2 and the bus lock with exit 1."""

from __future__ import annotations

import asyncio

import can
import pytest

from handbus.bus import FramePump
from handbus.bus.bus_lock import BusLock, bus_key
from handbus.rig_file import load_rig
from handbus.handctl.main import main as handctl_main
from handbus.experiments.runner import open_rig
from handbus.recording import Recorder, read_recording
from handbus.handctl.tools.passive_telemetry import PassiveTelemetry
from handbus.handctl.tools.plot_data import raw_log_series
from tools_fixtures import REFERENCE_RIG, Stepper, listener_bus

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


async def _record_rig(directory, steps: int = 150):
    """A recording as `handctl record --direct` makes it: a listening pump next to the rig."""
    emu = await open_rig(link="virtual")      # the listener bus hears its virtual channel
    try:
        pump = FramePump(listener_bus(emu.spec.bus["channel"]), owns_bus=True)
        pump.start()
        rec = Recorder(directory, rig_name="reference")
        decoder = PassiveTelemetry(rec.telemetry, emu.spec)
        rec.start(pump)
        untap = pump.subscribe_all(decoder.on_frame)
        async with Stepper(emu.rig) as stepper:
            await stepper.until(steps)
        untap()
        await rec.stop()
        await pump.stop()
    finally:
        await emu.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    directory = tmp_path_factory.mktemp("rec") / "rig"
    asyncio.run(_record_rig(directory))
    return directory


@pytest.fixture(autouse=True)
def _lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path / "locks"))


def _drain(bus) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.2)) is not None:
        out.append(msg)
    return out


def _key(msg):
    return msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data)


@pytest.mark.parametrize("speed", ["0", "5"])
def test_replay_reproduces_the_recorded_frame_sequence(recording, speed, capsys):
    recorded = [_key(m) for m in read_recording(recording).frames()]
    assert len(recorded) > 1500
    channel = f"replay-{speed}"
    listener = listener_bus(channel)
    try:
        rc = handctl_main(["replay", str(recording), "--interface", "virtual", "--channel", channel,
                           "--speed", speed, "--no-progress"])
        assert rc == 0, capsys.readouterr().err
        replayed = [_key(m) for m in _drain(listener)]
    finally:
        listener.shutdown()
    assert replayed == recorded
    assert f"replayed {len(recorded)} frames" in capsys.readouterr().out


def test_replay_reads_any_python_can_log(recording, tmp_path, capsys):
    asc = tmp_path / "trace.asc"
    with can.ASCWriter(str(asc)) as writer:
        for msg in read_recording(recording).frames():
            writer.on_message_received(msg)
    listener = listener_bus("replay-asc")
    try:
        assert handctl_main(["replay", str(asc), "--interface", "virtual", "--channel", "replay-asc",
                             "--speed", "0", "--no-progress"]) == 0
        replayed = _drain(listener)
    finally:
        listener.shutdown()
    assert [(m.arbitration_id, bytes(m.data)) for m in replayed] == \
        [(m.arbitration_id, bytes(m.data)) for m in read_recording(recording).frames()]


def test_replay_refuses_a_bus_a_daemon_owns(recording, capsys):
    with BusLock(bus_key("virtual", "owned-bus"), "hand-daemon --rig reference"):
        rc = handctl_main(["replay", str(recording), "--interface", "virtual", "--channel", "owned-bus",
                           "--no-progress"])
    assert rc == 1
    assert "owned by hand-daemon --rig reference" in capsys.readouterr().err


@pytest.mark.parametrize("make, args, message", [
    (None, ["no/such/file.blf"], "no such file or directory"),
    ("notes.txt", [], "not a log format python-can reads"),
    ("emptydir/", [], "no manifest.json"),
    ("broken.blf", [], "cannot read it as a CAN log"),
    (None, ["{rec}", "--speed", "-1"], "--speed -1"),
    (None, ["{rec}", "--rig", "no/rig.toml"], "rig file not found"),
])
def test_replay_bad_input_exits_2(recording, tmp_path, capsys, make, args, message):
    if make is not None:
        path = tmp_path / make.rstrip("/")
        if make.endswith("/"):
            path.mkdir()
        else:
            path.write_bytes(b"this is not a log")
        args = [str(path), *args]
    args = [str(recording) if a == "{rec}" else a for a in args]
    rc = handctl_main(["replay", *args, "--interface", "virtual", "--channel", "bad-input", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err


def test_plot_a_recording_draws_its_telemetry(recording, tmp_path, capsys):
    assert handctl_main(["plot", str(recording)]) == 0
    assert (recording / "plot.png").read_bytes()[:8] == PNG_MAGIC
    out = tmp_path / "two.png"
    assert handctl_main(["plot", str(recording), "--signals", "ft_left.gauge0", "gripper.position_inc",
                         "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    rows = read_recording(recording).telemetry("ft_left").num_rows
    assert f"wrote {out} (2 signals" in capsys.readouterr().out and rows > 100


def test_plot_a_raw_log_decodes_it_with_the_dbc(recording, tmp_path, capsys):
    raw = recording / "raw.blf"
    out = tmp_path / "raw.png"
    signals = ["FT_SAMPLE_A.Gauge0", "TPDO1@gripper.Velocity actual value"]
    assert handctl_main(["plot", str(raw), "--rig", str(REFERENCE_RIG), "--signals", *signals,
                         "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    frames = list(read_recording(recording).frames())
    series = {s.name: s for s in raw_log_series(frames, signals, load_rig(REFERENCE_RIG))}
    # one series per F/T board (both send FT_SAMPLE_A), one for the gripper's TPDO1 only
    assert sorted(series) == ["FT_SAMPLE_A@ft_left.Gauge0", "FT_SAMPLE_A@ft_right.Gauge0",
                              "TPDO1@gripper.Velocity actual value"]
    assert len(series["FT_SAMPLE_A@ft_left.Gauge0"].t) == sum(1 for f in frames if f.arbitration_id == 0x103)
    assert 1500 < series["FT_SAMPLE_A@ft_right.Gauge0"].y.mean() < 2600      # counts near mid-scale at rest


@pytest.mark.parametrize("args, message", [
    (["{rec}", "--signals", "ft_left.nonesuch"], "unknown signal(s) ft_left.nonesuch; available: "),
    (["{raw}", "--signals", "FT_SAMPLE_A.Nope"], "unknown signal(s) FT_SAMPLE_A.Nope"),
    (["{raw}", "--signals", "FT_SAMPLE_A@ghost.Gauge0"], "node 'ghost'"),
    (["no/such/recording"], "no such file or directory"),
    (["{rec}", "--out", "no/such/dir/x.png"], "does not exist"),
    (["{rec}", "--out", "{tmp}/x.jpg"], "name it *.png"),
])
def test_plot_bad_input_exits_2(recording, tmp_path, capsys, args, message):
    subst = {"{rec}": str(recording), "{raw}": str(recording / "raw.blf")}
    args = [subst.get(a, a).replace("{tmp}", str(tmp_path)) for a in args]
    rc = handctl_main(["plot", *args])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err
