"""Decoded telemetry of one device as Parquet, written one row group per file as it goes.

A Parquet file is readable only once its footer is written, so a single file written for
the whole recording would be lost whole by a kill. Each group of rows is therefore its own
small Parquet file, ``telemetry/<device>/part-NNNNNN.parquet``, written to a temporary name
and renamed into place: a killed recorder loses at most the group it was still collecting,
and a clean stop writes the last, partial group. pyarrow, pandas and DuckDB read the
directory as one table (``pyarrow.parquet.read_table(dir)``); ``read_recording`` does it in
part order.

Columns: ``seq`` (int64), ``t`` (float64, the rig's sample time), then the device's fields
typed by the first value seen: bool -> bool, int -> int64, float -> float64, str -> string,
anything else (the bus device's per-message rates) -> its JSON text. A field that is a float
where the column is int64 widens the column to float64 from that group on (readers promote);
a value that fits no type is stored as null and counted.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def device_dir_name(device: str) -> str:
    """A file-name-safe directory name for a device (rig-file names already are)."""
    name = _SAFE.sub("_", device).strip(".")
    return name or "_"


def _type_of(value) -> pa.DataType:
    if isinstance(value, bool):
        return pa.bool_()
    if isinstance(value, int):
        return pa.int64()
    if isinstance(value, float):
        return pa.float64()
    if isinstance(value, str):
        return pa.string()
    return pa.string()      # stored as JSON text


def _cell(value, typ: pa.DataType):
    if value is None:
        return None
    if typ == pa.string() and not isinstance(value, str):
        try:
            return json.dumps(value, separators=(",", ":"), default=str)
        except (TypeError, ValueError):
            return None
    return value


class TelemetryTable:
    """The Parquet parts of one device. Used only by the recorder's writer thread."""

    def __init__(self, directory: Path, device: str, *, group_rows: int):
        self.device = device
        self.directory = directory / device_dir_name(device)
        self.group_rows = group_rows
        self.types: dict[str, pa.DataType] = {}
        self.rows_written = 0
        self.parts = 0
        self.bad_values = 0
        self._pending: list[tuple[int, float, dict]] = []
        self.first_pending_at: float | None = None   # monotonic time of the oldest pending row

    @property
    def pending(self) -> int:
        return len(self._pending)

    def add(self, seq: int, t: float, values: dict, now: float) -> None:
        if not self._pending:
            self.first_pending_at = now
        self._pending.append((seq, t, values))
        if len(self._pending) >= self.group_rows:
            self.flush()

    def _column_types(self, rows) -> dict[str, pa.DataType]:
        types = dict(self.types)
        for _seq, _t, values in rows:
            for key, value in values.items():
                if value is None:
                    continue
                typ = _type_of(value)
                known = types.get(key)
                if known is None:
                    types[key] = typ
                elif known == pa.int64() and typ == pa.float64():
                    types[key] = pa.float64()   # widen: readers promote int64 parts to float64
        return types

    def flush(self) -> Path | None:
        """Write the pending rows as the next part; None if there were none."""
        rows, self._pending = self._pending, []
        self.first_pending_at = None
        if not rows:
            return None
        self.types = types = self._column_types(rows)
        columns = {"seq": pa.array([r[0] for r in rows], pa.int64()),
                   "t": pa.array([r[1] for r in rows], pa.float64())}
        for key, typ in types.items():
            if key in ("seq", "t"):
                continue
            cells = [_cell(r[2].get(key), typ) for r in rows]
            try:
                columns[key] = pa.array(cells, typ)
            except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
                columns[key] = pa.array([self._coerce(c, typ) for c in cells], typ)
        table = pa.table(columns)
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"part-{self.parts:06d}.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self.parts += 1
        self.rows_written += len(rows)
        return path

    def _coerce(self, value, typ: pa.DataType):
        try:
            pa.array([value], typ)
            return value
        except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
            self.bad_values += 1
            return None
