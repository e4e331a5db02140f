"""McapRecorder: the Recorder's queues and threads, writing one MCAP file instead of BLF + Parquet.

    rec = McapRecorder(Path("out/rec-1"), rig_name="reference", spec=spec)
    rec.start(pump)
    rec.telemetry("ft_left", seq, t, {"fx": ...})
    rec.add_source(grasp_probe, period_s=0.02)     # polled by the writer thread (daemon: /grasp)
    summary = await rec.stop()

The directory gets ``recording.mcap`` (channels: mcap_schemas) and ``manifest.json`` (the
same manifest as a BLF recording, ``format: "mcap"``), so ``handctl replay DIR`` and
``read_recording`` know what they hold. The loop side is the Recorder's (two bounded deques,
drops counted, ``on_behind``); the writer thread encodes JSON and writes the chunks.

Times: a frame's log time is its own timestamp; a telemetry row's is the wall clock when
the loop queued it (its ``t`` stays the rig's clock).
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Callable

from .mcap_file import MCAP_FILE, McapFile, rig_attachments, rig_metadata
from .recorder import _IDLE_WAIT_S, _WRITE_BATCH, Recorder

__all__ = ["McapRecorder"]

#: A polled source: returns messages (mcap_schemas.Message) to write now, or nothing.
Source = Callable[[int], list]


class McapRecorder(Recorder):
    format = "mcap"
    #: JSON keeps what Parquet columns cannot: a drive's CiA 402 state name, the bus's
    #: per-message rates. The daemon hands such a recorder its telemetry messages whole.
    takes_whole_messages = True

    def __init__(self, directory: Path, *, rig_name: str, spec=None, **kw):
        super().__init__(directory, rig_name=rig_name, **kw)
        self.spec = spec
        self._node_names = {n.node_id: n.name for n in spec.nodes} if spec is not None else {}
        self._out: McapFile | None = None
        self._row_counts: Counter[str] = Counter()
        self._sources: list[list] = []          # [callable, period_ns, next_ns]

    def add_source(self, source: Source, period_s: float) -> None:
        """Poll ``source(now_ns)`` every ``period_s`` in the writer thread (never on the loop)."""
        self._sources.append([source, int(period_s * 1e9), 0])

    @property
    def path(self) -> Path:
        return self.directory / MCAP_FILE

    # -- loop side ----------------------------------------------------------------------
    def start(self, pump) -> None:
        if self._thread is not None:
            raise RuntimeError("this recorder was already started; make a new one per recording")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._out = McapFile(self.path, node_names=self._node_names)
        self._started_unix = time.time()
        self._out.metadata("handbus", {"rig": self.rig_name, "started_unix": self._started_unix})
        if self.spec is not None:
            self._out.metadata("rig", rig_metadata(self.spec))
            for name, data, media in rig_attachments(self.spec):
                self._out.attach(name, data, media)
        self._run_writer(pump, f"mcap-recorder-{self.rig_name}")

    def _telemetry_row(self, device: str, seq: int, t: float, values: dict) -> tuple:
        return device, seq, t, values, time.time_ns()       # MCAP's log time: when it was queued

    # -- writer thread ------------------------------------------------------------------
    def _writer_main(self) -> None:
        try:
            self._write_loop()
        except BaseException as exc:  # noqa: BLE001 - reported by stop()
            self._writer_error = exc
        finally:
            out, self._out = self._out, None
            if out is not None:
                try:
                    out.metadata("handbus.stop", {"stopped_unix": time.time(), "frames": self._written_frames,
                                                  "dropped": self._dropped_frames + self._dropped_rows})
                    out.close()
                    self._topic_counts = dict(out.counts)
                except Exception as exc:  # noqa: BLE001
                    self._writer_error = self._writer_error or exc

    def _write_loop(self) -> None:
        frames, rows, out = self._frames, self._rows, self._out
        while True:
            n = 0
            while frames and n < _WRITE_BATCH:
                out.frame(frames.popleft())
                n += 1
                self._written_frames += 1
            m = 0
            while rows and m < _WRITE_BATCH:
                device, seq, t, values, log_ns = rows.popleft()
                out.row(device, seq, t, values, log_ns)
                self._row_counts[device] += 1
                m += 1
            now = time.time_ns()
            for entry in self._sources:
                if now >= entry[2]:
                    entry[2] = now + entry[1]
                    try:
                        for message in entry[0](now) or ():
                            out.write(message, now)
                    except Exception:  # noqa: BLE001 - a probe must not end the recording
                        import logging
                        logging.getLogger(__name__).exception("recording source %r failed", entry[0])
            if n or m:
                continue
            if self._stopping.is_set() and not frames and not rows:
                return
            self._wake.wait(_IDLE_WAIT_S)
            self._wake.clear()

    # -- results ------------------------------------------------------------------------
    def _data_files(self) -> list[Path]:
        return [self.path]

    def _rows_written(self) -> dict[str, int]:
        return dict(self._row_counts)

    def _manifest(self, *, complete: bool) -> dict:
        s = self.stats()
        return {
            "rig": self.rig_name, "complete": complete, "format": "mcap",
            "started_unix": self._started_unix, "stopped_unix": time.time() if complete else None,
            "mcap": {"file": MCAP_FILE, "topics": getattr(self, "_topic_counts", None)},
            "raw": {"file": MCAP_FILE, "format": "mcap", "frames": s.frames, "frames_seen": s.frames_seen,
                    "dropped": s.dropped_frames,
                    "pump_frames_in": self._pump_delta[0] if self._pump_delta else None,
                    "pump_frames_out": self._pump_delta[1] if self._pump_delta else None},
            "telemetry_rows": sum(self._row_counts.values()),
            "telemetry_devices": dict(sorted(self._row_counts.items())),
            "dropped": s.dropped, "dropped_rows": s.dropped_rows, "behind_events": s.behind_events,
            "queue_limit": self.queue_limit, "behind_at": self.behind_at,
            **self.manifest_extra,
        }
