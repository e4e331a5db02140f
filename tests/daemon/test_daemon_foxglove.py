"""hand-daemon --foxglove: a WebSocket client (the Foxglove protocol, as the app speaks it)
sees every channel of the rig advertised with its JSON Schema, subscribes, and receives
messages on each that validate against the advertised schema; the server offers no
capability (read-only). The same daemon records with record_start format "mcap": the file
reads back with the mcap reader, with the grasp force against its reference and every
message valid."""

from __future__ import annotations

import asyncio
import json
import struct
from collections import Counter

import pytest

foxglove = pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
jsonschema = pytest.importorskip("jsonschema")
pytest.importorskip("mcap")

from daemon_fixtures import REFERENCE_RIG, Api, DaemonProcess  # noqa: E402
from mosquitto import Mosquitto, free_tcp_port  # noqa: E402

from handbus.daemon.live_view import expected_topics  # noqa: E402
from handbus.recording import read_recording  # noqa: E402
from handbus.recording.mcap_reader import mcap_messages  # noqa: E402
from handbus.recording.mcap_schemas import SCHEMAS, schema_bytes  # noqa: E402
from handbus.rig_file import load_rig  # noqa: E402

OP_MESSAGE_DATA = 0x01


@pytest.fixture
def own_broker(tmp_path):
    m = Mosquitto(tmp_path / "mosquitto").start()
    yield m
    m.stop()


class Viewer:
    """A Foxglove WebSocket client: advertisements by topic, messages by topic."""

    def __init__(self, port: int):
        self.port = port
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}
        self.by_id: dict[int, str] = {}
        self.messages: dict[str, list[dict]] = {}
        self._subs: dict[int, str] = {}

    async def run(self, ws) -> None:
        async for raw in ws:
            if isinstance(raw, bytes):
                if raw[0] == OP_MESSAGE_DATA:
                    sub, _ts = struct.unpack_from("<IQ", raw, 1)
                    self.messages.setdefault(self._subs[sub], []).append(json.loads(raw[13:]))
                continue
            msg = json.loads(raw)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
                    self.by_id[ch["id"]] = ch["topic"]

    async def subscribe_all(self, ws) -> None:
        subs = []
        for i, (topic, ch) in enumerate(sorted(self.channels.items()), start=1):
            self._subs[i] = topic
            subs.append({"id": i, "channelId": ch["id"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


async def _until(pred, timeout_s: float, what: str):
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not pred():
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.1)


async def test_live_view_serves_every_channel_with_its_schema_and_mcap_records(own_broker, tmp_path):
    broker = own_broker
    port = free_tcp_port()
    daemon = DaemonProcess(broker, "fx1", tmp_path, "--foxglove", str(port),
                           "--recordings-dir", str(tmp_path / "recordings"))
    rec_dir = tmp_path / "recordings" / "rec"
    expected = expected_topics(load_rig(REFERENCE_RIG))
    try:
        await asyncio.get_running_loop().run_in_executor(None, daemon.wait_ready)
        assert f"ws://127.0.0.1:{port}" in daemon.log()
        async with Api(broker, "fx1") as api:
            started = await api.ok("record_start", {"dir": "rec", "format": "mcap"})
            assert started["format"] == "mcap"
            viewer = Viewer(port)
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                          max_size=None) as ws:
                reader = asyncio.create_task(viewer.run(ws))
                await _until(lambda: viewer.server_info and set(expected) <= set(viewer.channels), 30,
                             "every channel advertised")
                assert viewer.server_info["capabilities"] == []     # no publishing, services, parameters
                for topic, schema in expected.items():
                    ch = viewer.channels[topic]
                    assert (ch["schemaName"], ch["schemaEncoding"], ch["encoding"]) == (schema, "jsonschema", "json")
                    assert ch["schema"].encode() == schema_bytes(schema)
                await viewer.subscribe_all(ws)

                await api.ok("arm")
                await api.ok("enable", {"device": "gripper"})
                await api.ok("select_controller", {"name": "force_servo"})
                await api.ok("set_params", {"close_timeout": 60.0})
                await api.ok("grasp", {"force": 2.0}, timeout_s=120)
                await _until(lambda: all(viewer.messages.get(t) for t in expected), 60,
                             f"a message on every channel (missing: "
                             f"{sorted(t for t in expected if not viewer.messages.get(t))})")
                reader.cancel()
            for topic, schema in expected.items():
                validator = jsonschema.Draft202012Validator(json.loads(viewer.channels[topic]["schema"]))
                for body in viewer.messages[topic]:
                    validator.validate(body)
            grasp = viewer.messages["/grasp"][-1]
            assert grasp["controller"] == "force_servo" and grasp["reference"] == 2.0
            await api.ok("release")
            stopped = await api.ok("record_stop")
            assert stopped["dropped"] == 0
    finally:
        assert daemon.terminate() == 0, daemon.log()

    rec = read_recording(rec_dir)
    assert rec.format == "mcap" and rec.manifest["complete"] is True
    counts = Counter()
    validators = {name: jsonschema.Draft202012Validator(s) for name, s in SCHEMAS.items()}
    for topic, schema, body, _ns in mcap_messages(rec.raw_path):
        validators[schema].validate(body)
        counts[topic] += 1
    assert set(expected) <= set(counts), sorted(set(expected) - set(counts))
    motor = [b for _t, _s, b, _n in mcap_messages(rec.raw_path, ["/gripper/motor"])]
    assert {"OPERATION_ENABLED"} <= {m["state"] for m in motor}          # the CiA 402 state, as over MQTT
    bus = [b for _t, _s, b, _n in mcap_messages(rec.raw_path, ["/bus/telemetry"])]
    assert bus and all(isinstance(b["frames_per_s"], dict) for b in bus)
    assert counts["/can/frames"] == rec.manifest["raw"]["frames"] > 1000
    assert sum(n for t, n in counts.items() if t.split("/")[-1] not in ("frames", "image", "joint_states")
               and t != "/grasp") == rec.manifest["telemetry_rows"]


@pytest.mark.parametrize("argv, said", [(["--foxglove", "70000"], "0..65535"),
                                        (["--foxglove", "--foxglove-rate", "0"], "0 < HZ")])
def test_bad_foxglove_options_are_refused_before_anything_starts(argv, said, capsys):
    from handbus.daemon.main import main
    with pytest.raises(SystemExit) as exc:
        main(["--sim", *argv])
    assert exc.value.code == 2 and said in capsys.readouterr().err
