"""handctl replay: send a recorded python-can log back onto a bus, at its own pace.

    handctl replay rec/run1 --rig rigs/reference.toml              # a recording directory
    handctl replay trace.blf --interface socketcan --channel vcan0 --speed 2
    handctl replay trace.asc --rig rigs/reference.toml --speed 0     # as fast as the bus takes

FILE is a recording directory (its raw.blf) or any log can.LogReader reads (.blf, .asc,
.csv, .log, .trc, .mf4 ...). Frames go out in their recorded order with their recorded
spacing divided by --speed (python-can's MessageSync; 0 sends back to back). Error frames
in the log are skipped (a bus cannot send them) and counted. The bus lock is taken first,
so replay refuses a bus that a hand-daemon or another tool owns.
"""

from __future__ import annotations

import sys
from pathlib import Path

from handbus.errors import HandbusError
from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput
from handbus.handctl.tools.direct_bus import add_bus_arguments

NAME = "replay"
HELP = "send a recorded log back onto a bus (refuses a bus a daemon owns)"
ORDER = 33

_LOG_SUFFIXES = (".blf", ".asc", ".csv", ".log", ".trc", ".mf4", ".db")


def add_arguments(parser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE", help="a recording directory or a python-can log file")
    add_bus_arguments(parser, direct_flag=False)
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="time scale: 2 plays twice as fast, 0 sends back to back (default 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def log_path(path: Path) -> tuple[Path, int | None]:
    """The log file to read for ``path`` (a file, or a recording's raw log) and its frame count if known."""
    if not path.exists():
        raise BadInput(f"{path}: no such file or directory")
    if path.is_dir():
        from handbus.recording import read_recording
        try:
            rec = read_recording(path)
        except (FileNotFoundError, ValueError) as exc:
            raise BadInput(str(exc)) from None
        if not rec.raw_path.is_file():
            raise BadInput(f"{path}: the recording has no raw log ({rec.raw_path.name} missing)")
        return rec.raw_path, rec.manifest.get("raw", {}).get("frames")
    if path.suffix.lower() not in _LOG_SUFFIXES and not path.name.lower().endswith((".gz",)):
        raise BadInput(f"{path}: not a log format python-can reads (use one of {', '.join(_LOG_SUFFIXES)})")
    return path, None


def read_log(path: Path):
    import can

    try:
        return can.LogReader(str(path))
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise struct.error, ValueError, their own
        raise BadInput(f"{path}: cannot read it as a CAN log: {exc or type(exc).__name__}") from None


class CorruptLog(HandbusError):
    """The log stops being readable part-way through (a truncated or damaged file)."""


def checked_frames(reader, path: Path):
    """The reader's frames; a read failure part-way through becomes CorruptLog naming the file."""
    n = 0
    try:
        for msg in reader:
            n += 1
            yield msg
    except Exception as exc:  # noqa: BLE001 - see read_log
        raise CorruptLog(f"{path}: unreadable after frame {n}: {exc or type(exc).__name__}") from None


def replay_messages(messages, bus, *, speed: float = 1.0, progress=None) -> tuple[int, int]:
    """Send ``messages`` on ``bus`` with their recorded spacing / ``speed``. (sent, skipped)."""
    import can

    def frames():
        t0 = None
        for msg in messages:
            if msg.is_error_frame:
                frames.skipped += 1
                continue
            if speed > 0:
                if t0 is None:
                    t0 = msg.timestamp
                msg.timestamp = t0 + (msg.timestamp - t0) / speed
            yield msg
    frames.skipped = 0

    source = can.MessageSync(frames(), timestamps=True, skip=60.0 / speed) if speed > 0 else frames()
    sent = 0
    for msg in source:
        msg.channel = None          # the recorded channel is not this bus's (socketcan reads it as a target)
        _send(bus, msg)
        sent += 1
        if progress is not None:
            progress.update(1)
    return sent, frames.skipped


def _send(bus, msg) -> None:
    """bus.send, waiting out a full transmit queue (ENOBUFS drains in microseconds)."""
    import time

    import can

    for attempt in range(200):
        try:
            bus.send(msg, timeout=0.05)
            return
        except can.CanOperationError as exc:
            if attempt == 199 or "buffer" not in str(exc).lower():
                raise
            time.sleep(0.001)


def run(args) -> int:
    from handbus.handctl.tools.direct_bus import resolve_bus

    if args.speed < 0:
        raise BadInput(f"--speed {args.speed:g}: give 0 (as fast as possible) or a positive factor")
    path, count = log_path(args.file)
    reader = read_log(path)
    target = resolve_bus(args)
    from handbus.bus import open_bus
    from handbus.bus.bus_lock import BusLock
    from handbus.errors import ConfigError

    with BusLock(target.lock_key, f"handctl replay {path.name}"):
        try:
            bus = open_bus(target.config)
        except ConfigError as exc:
            raise BadInput(str(exc)) from None
        progress = None
        if not args.no_progress:
            from tqdm import tqdm
            progress = tqdm(total=count, unit="frame", file=sys.stderr, desc=f"replay {path.name}")
        try:
            sent, skipped = replay_messages(checked_frames(reader, path), bus, speed=args.speed, progress=progress)
        finally:
            if progress is not None:
                progress.close()
            bus.shutdown()
            reader.stop()
    print(f"replayed {sent} frames from {path}" + (f" ({skipped} error frames skipped)" if skipped else ""))
    return EXIT_PASSED if sent else EXIT_FAILED
