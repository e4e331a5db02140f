"""Reading a recording back: its manifest, its raw frames, its telemetry tables.

    rec = read_recording("out/rec-1")
    rec.manifest["complete"]            # False: the recorder was killed
    for msg in rec.frames(): ...        # can.Message, via can.LogReader
    table = rec.telemetry("ft_left")    # pyarrow.Table: seq, t, fields (rec.devices lists them)
    df = table.to_pandas()

A directory without a manifest (a recorder killed before it wrote one cannot exist: the
manifest is written first) is refused; so is a file that is not a directory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import can
import pyarrow as pa
import pyarrow.parquet as pq

from .manifest import read_manifest
from .raw_log import RAW_FILE
from .telemetry_table import device_dir_name

__all__ = ["Recording", "read_recording", "read_telemetry_dir"]


def read_telemetry_dir(directory: Path) -> pa.Table:
    """The parts of one device's table, concatenated in order (columns promoted across parts)."""
    parts = sorted(Path(directory).glob("part-*.parquet"))
    if not parts:
        raise FileNotFoundError(f"{directory}: no telemetry parts (part-*.parquet)")
    tables = [pq.read_table(p) for p in parts]
    return pa.concat_tables(tables, promote_options="permissive") if len(tables) > 1 else tables[0]


@dataclass(frozen=True)
class Recording:
    directory: Path
    manifest: dict

    @property
    def raw_path(self) -> Path:
        return self.directory / self.manifest.get("raw", {}).get("file", RAW_FILE)

    @property
    def devices(self) -> list[str]:
        """Devices with telemetry (from the manifest, else from the directory after a kill)."""
        named = list(self.manifest.get("telemetry", {}))
        if named:
            return named
        root = self.directory / "telemetry"
        return sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []

    def frames(self) -> Iterator[can.Message]:
        yield from can.LogReader(str(self.raw_path))

    def telemetry(self, device: str) -> pa.Table:
        entry = self.manifest.get("telemetry", {}).get(device)
        sub = entry["dir"] if entry else f"telemetry/{device_dir_name(device)}"
        path = self.directory / sub
        if not path.is_dir():
            raise KeyError(f"{self.directory}: no telemetry of device '{device}' "
                           f"(devices: {', '.join(self.devices) or 'none'})")
        return read_telemetry_dir(path)


def read_recording(directory: Path | str) -> Recording:
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a recording directory")
    return Recording(directory, read_manifest(directory))
