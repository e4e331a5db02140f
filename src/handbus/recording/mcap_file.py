"""One MCAP file being written: channels made on first use, frames, telemetry, attachments.

    out = McapFile(path, node_names={0x30: "tactile_left"})
    out.frame(msg)                                   # /can/frames (+ /<array>/image when one completes)
    out.row("ft_left", seq, t, values, log_ns)       # /ft_left/wrench, ...
    out.attach("rig.toml", data, "application/toml")
    out.metadata("handbus", {"rig": "reference"})
    out.close()                                      # summary + footer: the file is then indexed

Chunks are zstd-compressed and at most ``CHUNK_BYTES`` long: a killed writer leaves a file
without summary whose complete chunks a streaming reader (``mcap.stream_reader``) still
reads, so a kill loses at most one chunk (about a quarter of a second at the reference
rig's ~5 000 frames/s). Used by one thread at a time (the recorder's writer, the converter).
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from mcap.writer import CompressionType, Writer

from handbus import __version__

from . import mcap_schemas as ms
from .tactile_frames import TactileFrames

PROFILE = ""                 # no ROS profile: plain JSON channels
CHUNK_BYTES = 256 * 1024
MCAP_FILE = "recording.mcap"


class McapFile:
    def __init__(self, path: Path, *, node_names: dict[int, str] | None = None, chunk_bytes: int = CHUNK_BYTES):
        self.path = Path(path)
        self._stream = open(self.path, "wb")
        self._writer = Writer(self._stream, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"handbus {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: Counter[str] = Counter()
        self._names = dict(node_names or {})
        self._tactile = TactileFrames()
        self.counts: Counter[str] = Counter()      # messages per topic
        self._closed = False

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self._writer.register_schema(schema, "jsonschema", ms.schema_bytes(schema))
            cid = self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        return cid

    def write(self, message: ms.Message, log_ns: int) -> None:
        cid = self._channel(message.topic, message.schema)
        seq = self._seq[message.topic]
        self._seq[message.topic] = seq + 1
        self._writer.add_message(cid, log_time=log_ns, data=ms.encode(message), publish_time=log_ns, sequence=seq)
        self.counts[message.topic] += 1

    def frame(self, msg) -> None:
        """One CAN frame at its own timestamp (s since the epoch), and the image it completes."""
        log_ns = int(round((msg.timestamp or time.time()) * 1e9))
        self.write(ms.can_frame(msg, log_ns), log_ns)
        done = self._tactile.feed(msg)
        if done is not None:
            node, codes = done
            self.write(ms.tactile_image(self._names.get(node, f"node{node}"), codes, log_ns), log_ns)

    def row(self, device: str, seq: int, t: float, values: dict, log_ns: int) -> None:
        for message in ms.telemetry_messages(device, seq, t, values, log_ns):
            self.write(message, log_ns)

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)

    def metadata(self, name: str, values: dict) -> None:
        self._writer.add_metadata(name, {str(k): "" if v is None else str(v) for k, v in values.items()})

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._stream.close()


def rig_attachments(spec) -> list[tuple[str, bytes, str]]:
    """The rig file and every F/T calibration file it uses, as (name, data, media type)."""
    from handbus.ft_calibration import calibration_path

    out = [(f"rig/{Path(spec.source).name}", Path(spec.source).read_bytes(), "application/toml")]
    for node in spec.nodes:
        if node.kind != "ft_board":
            continue
        path = node.calibration or (calibration_path(spec.calibration_dir, node.serial)
                                    if node.serial is not None else None)
        if path is not None and Path(path).is_file():
            out.append((f"calibration/{node.name}/{Path(path).name}", Path(path).read_bytes(), "application/toml"))
    return out


def rig_metadata(spec) -> dict:
    return {"rig": spec.name, "rig_file": str(spec.source), "clock": spec.clock.mode,
            "period_s": spec.clock.period_s,
            "nodes": ", ".join(f"{n.name}={n.kind}@{n.node_id}" for n in spec.nodes)}
