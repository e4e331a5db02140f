"""Recorder: the raw bus and the decoded telemetry of a running rig, written to a directory.

    rec = Recorder(Path("out/rec-1"), rig_name="reference")
    rec.on_behind = lambda stats: log.warning("recorder behind: %s", stats)
    rec.start(pump)                               # taps every frame received and sent
    rec.telemetry("ft_left", seq, t, {"fx": ..., "fy": ...})
    summary = await rec.stop()                    # everything queued is written first

The directory gets ``raw.blf`` (every frame, python-can BLF; raw_log says why BLF),
``telemetry/<device>/part-*.parquet`` (one table per device: seq, t, fields; written in row
groups as it goes, telemetry_table says how) and ``manifest.json`` (manifest).

Frames. ``start(pump)`` taps ``pump.subscribe_all`` (every frame the pump receives) and,
where the pump has it, ``pump.subscribe_sent`` (its own frames, copied and stamped with the
time they went out, marked as transmitted in the BLF), so a daemon's recording has its SYNCs
and setpoints too. The pump's counters at start and stop go in the manifest
(``raw.pump_frames_in`` / ``raw.pump_frames_out``): a complete raw log holds exactly their sum.

Threads. The event loop only appends to two deques (frames, telemetry rows): no I/O, no
lock, one length check per item. A writer thread empties them into the files. The deques
are bounded by ``queue_limit`` items each: a full queue drops the new item and counts it
(``dropped``) rather than growing memory or blocking the loop, and a queue filling past
``behind_fraction`` of its limit, or any drop, makes the recorder *behind*: ``stats().behind``
is True, ``on_behind(stats)`` is called from the event loop when it falls behind (and again
at most once a second while it keeps dropping), and the manifest and the summary carry the
counts. It never drops silently. The recorder is behind while the backlog is over the
threshold and from the first drop on (a recording that lost frames stays marked).

``writer_delay_s`` is a test hook: the writer sleeps that long per frame, to make a recorder
fall behind on purpose.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import can

from handbus.realtime import as_ordinary_thread

from .manifest import write_manifest
from .raw_log import RAW_FILE, RAW_FORMAT, open_raw_log
from .telemetry_table import TelemetryTable

__all__ = ["Recorder", "RecorderStats", "RecordingSummary"]

log = logging.getLogger(__name__)

#: Rows per Parquet part (one row group each); a part is also closed after GROUP_SECONDS.
GROUP_ROWS = 2000
GROUP_SECONDS = 1.0
_IDLE_WAIT_S = 0.02         # writer's sleep when both queues are empty
_WRITE_BATCH = 4096         # frames written between looks at the telemetry queue


def _on_log_channel(msg: can.Message) -> can.Message:
    """The frame without its interface's channel name. BLF numbers channels, and python-can's
    writer digs digits out of a name (a virtual bus's uuid, the pump's echo tag) into a
    number that overflows the format; a recording is of one bus, logged as channel 1."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, dlc=msg.dlc, data=msg.data,
                       is_rx=msg.is_rx, check=False)


@dataclass(frozen=True)
class RecorderStats:
    frames: int                 # frames written to the raw log
    telemetry_rows: int         # telemetry rows written or collected for the next group
    dropped: int                # frames + rows dropped because a queue was full
    backlog: int                # frames + rows waiting for the writer now
    behind: bool
    dropped_frames: int = 0
    dropped_rows: int = 0
    frames_seen: int = 0        # frames the tap received (= frames + dropped_frames + backlog)
    behind_events: int = 0      # times the recorder fell behind

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RecordingSummary:
    files: list[Path]
    frames: int
    telemetry_rows: int
    dropped: int
    directory: Path | None = None
    dropped_frames: int = 0
    dropped_rows: int = 0
    behind_events: int = 0
    telemetry: dict[str, int] = field(default_factory=dict)   # rows per device


class Recorder:
    def __init__(self, directory: Path, *, rig_name: str, queue_limit: int = 100_000,
                 behind_fraction: float = 0.5, group_rows: int = GROUP_ROWS,
                 group_seconds: float = GROUP_SECONDS, writer_delay_s: float = 0.0):
        if queue_limit < 1:
            raise ValueError(f"queue_limit must be at least 1, got {queue_limit}")
        if not 0 < behind_fraction <= 1:
            raise ValueError(f"behind_fraction must be in (0, 1], got {behind_fraction}")
        if group_rows < 1 or group_seconds <= 0:
            raise ValueError("group_rows must be >= 1 and group_seconds > 0")
        self.directory = Path(directory)
        self.rig_name = rig_name
        self.queue_limit = queue_limit
        self.behind_at = max(1, int(queue_limit * behind_fraction))
        self.group_rows = group_rows
        self.group_seconds = group_seconds
        self.writer_delay_s = writer_delay_s
        self.on_behind: Callable[[RecorderStats], None] | None = None
        #: more facts for the manifest, set by the owner before stop() (e.g. transport drops)
        self.manifest_extra: dict = {}

        self._frames: collections.deque = collections.deque()
        self._rows: collections.deque = collections.deque()
        self._frames_seen = 0
        self._rows_seen = 0
        self._dropped_frames = 0
        self._dropped_rows = 0
        self._over = False              # backlog over the threshold (loop-side view)
        self._behind_events = 0
        self._last_behind_call = 0.0
        self._written_frames = 0        # updated by the writer thread (int stores are atomic)
        self._tables: dict[str, TelemetryTable] = {}
        self._writer_error: BaseException | None = None
        self._untaps: list[Callable[[], None]] = []
        self._pump = None
        self._pump_start: tuple[int, int] | None = None
        self._pump_delta: tuple[int, int] | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._wake = threading.Event()
        self._raw = None
        self._started_unix: float | None = None
        self._stopped = False

    # -- loop side ----------------------------------------------------------------------
    def start(self, pump) -> None:
        """Create the directory and files, start the writer, tap every frame of ``pump``."""
        if self._thread is not None:
            raise RuntimeError("this recorder was already started; make a new one per recording")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._raw = open_raw_log(self.directory / RAW_FILE)
        self._started_unix = time.time()
        self._run_writer(pump, f"recorder-{self.rig_name}")

    def _run_writer(self, pump, thread_name: str) -> None:
        """The incomplete manifest first, then the writer thread, then the taps on ``pump``
        (every frame received and sent). Both recorders' start ends here."""
        write_manifest(self.directory, self._manifest(complete=False))
        self._thread = threading.Thread(target=self._writer_main, name=thread_name, daemon=True)
        self._thread.start()
        if pump is not None:
            self._pump = pump
            self._pump_start = (pump.counters.frames_in, pump.counters.frames_out)
            self._untaps.append(pump.subscribe_all(self.frame))
            if hasattr(pump, "subscribe_sent"):
                self._untaps.append(pump.subscribe_sent(self._sent))

    def _sent(self, msg: can.Message) -> None:
        # the sender's object: copied (never mutated), stamped now, marked as transmitted
        self.frame(can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                               is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, dlc=msg.dlc,
                               data=msg.data, is_rx=False, check=False))

    def _untap(self) -> None:
        for untap in self._untaps:
            untap()
        self._untaps = []
        if self._pump is not None and self._pump_delta is None:
            c = self._pump.counters
            self._pump_delta = (c.frames_in - self._pump_start[0], c.frames_out - self._pump_start[1])

    def frame(self, msg: can.Message) -> None:
        """Queue one frame for the raw log (the pump's tap; also usable directly)."""
        self._frames_seen += 1
        frames = self._frames
        n = len(frames) + len(self._rows)
        if len(frames) >= self.queue_limit:
            self._dropped_frames += 1
            self._fell_behind(dropping=True)
            return
        frames.append(msg)
        if n + 1 >= self.behind_at:
            if not self._over:
                self._over = True
                self._fell_behind(dropping=False)
        elif self._over and n < self.behind_at // 2:
            self._over = False          # caught up (with hysteresis, so it does not flap)

    def telemetry(self, device: str, seq: int, t: float, values: dict) -> None:
        """Queue one decoded telemetry row of ``device`` (seq, sample time ``t``, fields)."""
        self._rows_seen += 1
        rows = self._rows
        if len(rows) >= self.queue_limit:
            self._dropped_rows += 1
            self._fell_behind(dropping=True)
            return
        rows.append(self._telemetry_row(device, seq, t, values))
        if len(rows) + len(self._frames) >= self.behind_at and not self._over:
            self._over = True
            self._fell_behind(dropping=False)

    def _telemetry_row(self, device: str, seq: int, t: float, values: dict) -> tuple:
        """What the writer thread gets for one telemetry row (the MCAP recorder adds its log time)."""
        return device, seq, t, values

    def _fell_behind(self, *, dropping: bool) -> None:
        now = time.monotonic()
        if dropping:
            first_drop = self._dropped_frames + self._dropped_rows == 1
            if not first_drop and now - self._last_behind_call < 1.0:
                return                  # still dropping: remind at most once a second
            if first_drop and not self._over:
                self._behind_events += 1
        else:
            self._behind_events += 1
        self._last_behind_call = now
        callback = self.on_behind
        if callback is not None:
            try:
                callback(self.stats())
            except Exception:  # noqa: BLE001 - a monitoring hook must not stop the recording
                log.exception("recorder on_behind callback %r raised", callback)

    def stats(self) -> RecorderStats:
        backlog = len(self._frames) + len(self._rows)
        dropped = self._dropped_frames + self._dropped_rows
        return RecorderStats(
            frames=self._written_frames,
            telemetry_rows=self._rows_seen - self._dropped_rows - len(self._rows),
            dropped=dropped, backlog=backlog,
            # _over: the loop side's view (set before on_behind runs, cleared with hysteresis),
            # so a callback never sees behind=False because the writer just took one item
            behind=self._over or backlog >= self.behind_at or dropped > 0,
            dropped_frames=self._dropped_frames, dropped_rows=self._dropped_rows,
            frames_seen=self._frames_seen, behind_events=self._behind_events)

    async def stop(self) -> RecordingSummary:
        """Stop tapping, let the writer write everything queued, close the files."""
        self._untap()
        if self._thread is not None and not self._stopped:
            self._stopping.set()
            self._wake.set()
            await asyncio.to_thread(self._thread.join)
        return self._finish()

    def stop_sync(self) -> RecordingSummary:
        """``stop`` for code without an event loop (the writer is joined in this thread)."""
        self._untap()
        if self._thread is not None and not self._stopped:
            self._stopping.set()
            self._wake.set()
            self._thread.join()
        return self._finish()

    def _finish(self) -> RecordingSummary:
        if not self._stopped:
            self._stopped = True
            write_manifest(self.directory, self._manifest(complete=self._writer_error is None))
        if self._writer_error is not None:
            raise RuntimeError(f"the recorder's writer failed: {self._writer_error}") from self._writer_error
        s = self.stats()
        return RecordingSummary(files=[*self._data_files(), self.directory / "manifest.json"], frames=s.frames,
                                telemetry_rows=s.telemetry_rows, dropped=s.dropped, directory=self.directory,
                                dropped_frames=s.dropped_frames, dropped_rows=s.dropped_rows,
                                behind_events=s.behind_events, telemetry=self._rows_written())

    def _data_files(self) -> list[Path]:
        """The files this recording wrote, manifest aside (the MCAP recorder: its one file)."""
        files = [self.directory / RAW_FILE]
        for table in self._tables.values():
            files += sorted(table.directory.glob("part-*.parquet"))
        return files

    def _rows_written(self) -> dict[str, int]:
        """Telemetry rows written, per device."""
        return {d: t.rows_written for d, t in self._tables.items()}

    def _manifest(self, *, complete: bool) -> dict:
        s = self.stats()
        return {
            "rig": self.rig_name, "complete": complete,
            "started_unix": self._started_unix, "stopped_unix": time.time() if complete else None,
            "raw": {"file": RAW_FILE, "format": RAW_FORMAT, "frames": s.frames,
                    "frames_seen": s.frames_seen, "dropped": s.dropped_frames,
                    "pump_frames_in": self._pump_delta[0] if self._pump_delta else None,
                    "pump_frames_out": self._pump_delta[1] if self._pump_delta else None},
            "telemetry": {d: {"dir": str(t.directory.relative_to(self.directory)), "rows": t.rows_written,
                              "parts": t.parts, "columns": ["seq", "t", *(k for k in t.types if k not in ("seq", "t"))],
                              "bad_values": t.bad_values}
                          for d, t in sorted(self._tables.items())},
            "telemetry_rows": sum(t.rows_written for t in self._tables.values()),
            "dropped": s.dropped, "dropped_rows": s.dropped_rows, "behind_events": s.behind_events,
            "queue_limit": self.queue_limit, "behind_at": self.behind_at,
            **self.manifest_extra,
        }

    # -- writer thread ------------------------------------------------------------------
    def _writer_main(self) -> None:
        as_ordinary_thread()      # started by hand-daemon's control thread: not its priority or core
        try:
            self._write_loop()
        except BaseException as exc:  # noqa: BLE001 - reported by stop()
            self._writer_error = exc
            # the queues then fill and every further item is counted as dropped
            log.exception("recorder writer failed; the recording in %s is incomplete", self.directory)
        finally:
            raw, self._raw = self._raw, None
            if raw is not None:
                try:
                    raw.stop()
                except Exception as exc:  # noqa: BLE001
                    self._writer_error = self._writer_error or exc

    def _write_loop(self) -> None:
        frames, rows = self._frames, self._rows
        delay = self.writer_delay_s
        write = self._raw.on_message_received
        while True:
            busy = False
            n = 0
            while frames and n < _WRITE_BATCH:
                msg = frames.popleft()
                if delay:
                    time.sleep(delay)
                if msg.channel is not None and not isinstance(msg.channel, int):
                    msg = _on_log_channel(msg)
                write(msg)
                n += 1
                self._written_frames += 1
            busy |= n > 0
            now = time.monotonic()
            m = 0
            while rows and m < _WRITE_BATCH:
                device, seq, t, values = rows.popleft()
                table = self._tables.get(device)
                if table is None:
                    table = self._tables[device] = TelemetryTable(self.directory / "telemetry", device,
                                                                   group_rows=self.group_rows)
                table.add(seq, t, values, now)
                m += 1
            busy |= m > 0
            for table in self._tables.values():
                if table.first_pending_at is not None and now - table.first_pending_at >= self.group_seconds:
                    table.flush()
            if busy:
                continue
            if self._stopping.is_set() and not frames and not rows:
                for table in self._tables.values():
                    table.flush()
                return
            self._wake.wait(_IDLE_WAIT_S)
            self._wake.clear()
