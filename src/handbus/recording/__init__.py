"""Recording a rig: the raw bus as a python-can BLF log and the decoded telemetry as Parquet
(one table per device), with a manifest; and reading recordings back.

- ``Recorder`` (recorder): the writer, tapped onto a FramePump, fed telemetry rows.
- ``McapRecorder`` (mcap_recorder): the same, writing one MCAP file (channels: mcap_schemas).
- ``read_recording`` (reader): a recording's manifest, frames and telemetry tables.
- ``convert_recording`` (mcap_convert): a BLF + Parquet recording turned into MCAP.

The MCAP modules import the ``mcap`` package (the ``live`` extra) when they are first used.
"""

from .reader import Recording, read_recording, read_telemetry_dir
from .recorder import Recorder, RecorderStats, RecordingSummary


def __getattr__(name):
    # imported on first use: mcap is an optional dependency (the "live" extra)
    if name == "McapRecorder":
        from .mcap_recorder import McapRecorder
        return McapRecorder
    if name == "convert_recording":
        from .mcap_convert import convert_recording
        return convert_recording
    raise AttributeError(name)


__all__ = ["Recorder", "McapRecorder", "convert_recording", "RecorderStats", "RecordingSummary", "Recording", "read_recording", "read_telemetry_dir"]
