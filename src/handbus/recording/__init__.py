"""Recording a rig: the raw bus as a python-can BLF log and the decoded telemetry as Parquet
(one table per device), with a manifest; and reading recordings back.

- ``Recorder`` (recorder): the writer, tapped onto a FramePump, fed telemetry rows.
- ``read_recording`` (reader): a recording's manifest, frames and telemetry tables.
"""

from .reader import Recording, read_recording, read_telemetry_dir
from .recorder import Recorder, RecorderStats, RecordingSummary

__all__ = ["Recorder", "RecorderStats", "RecordingSummary", "Recording", "read_recording", "read_telemetry_dir"]
