"""Reading an MCAP recording back: its messages (decoded JSON) and its CAN frames.

    for topic, schema, body, log_ns in mcap_messages("rec/run1/recording.mcap"): ...
    for msg in mcap_frames(path): ...          # can.Message from /can/frames, in log-time order

A file whose writer was killed has no summary; it is then read as a stream, up to its last
complete chunk (mcap_file says how much a kill can lose).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import can
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from .mcap_schemas import CAN_TOPIC, is_mcap  # noqa: F401 - is_mcap re-exported


def _records(path: Path, topics: list[str] | None):
    with open(path, "rb") as f:
        reader = make_reader(f)
        try:
            summary = reader.get_summary()
        except (McapError, ValueError):
            summary = None          # no footer or summary: a writer that never finished
        if summary is not None:
            yield from reader.iter_messages(topics=topics, log_time_order=True)
            return
    with open(path, "rb") as f:             # no summary (killed writer): stream what is there
        schemas: dict = {}
        channels: dict = {}
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, McapMessage):
                    channel = channels.get(record.channel_id)
                    if channel is not None and (topics is None or channel.topic in topics):
                        yield schemas.get(channel.schema_id), channel, record
        except (McapError, EOFError, ValueError):
            return          # the end of what the writer got out: a torn chunk or no footer

def mcap_messages(path: Path | str, topics: list[str] | None = None) -> Iterator[tuple[str, str, dict, int]]:
    """(topic, schema name, decoded body, log time ns) of every message (of ``topics``)."""
    for schema, channel, message in _records(Path(path), topics):
        yield channel.topic, schema.name if schema is not None else "", json.loads(message.data), message.log_time


def frame_of(body: dict) -> can.Message:
    return can.Message(timestamp=body["timestamp"]["sec"] + body["timestamp"]["nsec"] * 1e-9,
                       arbitration_id=body["id"], is_extended_id=body["extended"],
                       is_remote_frame=body["remote"], is_error_frame=body["error"], is_fd=body.get("fd", False),
                       bitrate_switch=body.get("brs", False), error_state_indicator=body.get("esi", False),
                       dlc=body["dlc"], data=bytes.fromhex(body["data"]), is_rx=body["rx"], check=False)


def mcap_frames(path: Path | str) -> Iterator[can.Message]:
    for _topic, _schema, body, _t in mcap_messages(path, [CAN_TOPIC]):
        yield frame_of(body)

