"""An existing BLF + Parquet recording turned into one MCAP file (``handctl convert``).

Frames go to /can/frames at their BLF timestamps (and the tactile images they carry to
/<array>/image); each device's Parquet rows to its channels (mcap_schemas) with the log
time ``started_unix + (t - t_first)``: the rows carry the rig's clock only, so the first
row of the recording is put at the time the recorder started and the rest keep their
spacing in rig time. Null cells (a reading that was missing) stay null. With the rig file
(``spec``) the array images get their device names and the rig file and calibrations go in
as attachments; the manifest goes in as metadata either way.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from .mcap_file import McapFile, rig_attachments, rig_metadata
from .reader import read_recording


@dataclass(frozen=True)
class ConvertSummary:
    path: Path
    frames: int
    rows: dict[str, int]
    topics: dict[str, int]


def _rows(table):
    columns = [c for c in table.column_names]
    data = {c: table.column(c).to_pylist() for c in columns}
    for i in range(table.num_rows):
        values = {}
        for c in columns:
            if c in ("seq", "t"):
                continue
            v = data[c][i]
            if isinstance(v, float) and math.isnan(v):
                v = None
            values[c] = v
        yield data["seq"][i], data["t"][i], values


def convert_recording(directory: Path | str, out: Path | str, *, spec=None) -> ConvertSummary:
    rec = read_recording(directory)
    if rec.manifest.get("format") == "mcap":
        raise ValueError(f"{directory}: already an MCAP recording ({rec.raw_path})")
    out = Path(out)
    names = {n.node_id: n.name for n in spec.nodes} if spec is not None else {}
    mcap = McapFile(out, node_names=names)
    frames = 0
    rows: dict[str, int] = {}
    try:
        mcap.metadata("handbus", {"rig": rec.manifest.get("rig"), "started_unix": rec.manifest.get("started_unix"),
                                  "converted_from": str(rec.directory)})
        mcap.attach("manifest.json", json.dumps(rec.manifest, indent=1).encode(), "application/json")
        if spec is not None:
            mcap.metadata("rig", rig_metadata(spec))
            for name, data, media in rig_attachments(spec):
                mcap.attach(name, data, media)
        if rec.raw_path.is_file():
            for msg in rec.frames():
                if msg.channel is not None:
                    msg.channel = None
                mcap.frame(msg)
                frames += 1
        tables = {d: rec.telemetry(d) for d in rec.devices}
        firsts = [t.column("t")[0].as_py() for t in tables.values() if t.num_rows]
        t0 = min(firsts) if firsts else 0.0
        start_ns = int((rec.manifest.get("started_unix") or 0.0) * 1e9)
        for device, table in tables.items():
            n = 0
            for seq, t, values in _rows(table):
                mcap.row(device, seq, t, values, start_ns + int(round((t - t0) * 1e9)))
                n += 1
            rows[device] = n
    finally:
        mcap.close()
    return ConvertSummary(out, frames, rows, dict(mcap.counts))
