"""The daemon's recorder for a ``record_start`` format: "blf" (raw.blf + Parquet, the
default) or "mcap" (one recording.mcap: handbus/recording/mcap_recorder.py), the MCAP one
with the rig file and calibrations attached and the grasp force against its reference
(/grasp) polled at 50 Hz by its writer thread."""

from __future__ import annotations

from pathlib import Path

FORMATS = ("blf", "mcap")
GRASP_PERIOD_S = 0.02


def make_recorder(daemon, fmt: str, directory: Path, blf_class):
    if fmt == "blf":
        return blf_class(directory, rig_name=daemon.rig_id)
    if fmt != "mcap":
        raise ValueError(f"record_start: format {fmt!r} is not one of {', '.join(FORMATS)}")
    try:
        from handbus.recording.mcap_recorder import McapRecorder
    except ImportError as exc:
        raise ImportError(f"format mcap needs the mcap package (pip install 'handbus[live]'): {exc}") from None
    from handbus.daemon.grasp_probe import grasp_messages

    rec = McapRecorder(directory, rig_name=daemon.rig_id, spec=daemon.spec)
    rec.add_source(lambda now_ns: grasp_messages(daemon, now_ns), GRASP_PERIOD_S)
    return rec
