"""handctl convert: a BLF + Parquet recording turned into one MCAP file.

    handctl convert rec/run1                              # -> rec/run1/recording.mcap
    handctl convert rec/run1 --rig rigs/reference.toml --out run1.mcap

The raw frames go to /can/frames (and the tactile images they carry to /<array>/image),
each device's telemetry to its channels (handbus/recording/mcap_schemas.py), the manifest
as an attachment. --rig names the arrays' images by device and attaches the rig file and
its F/T calibrations; without it images are named by node id (node48/image). The telemetry
rows get log times from the recorder's start time and their rig time
(handbus/recording/mcap_convert.py).
"""

from __future__ import annotations

from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput

NAME = "convert"
HELP = "turn a BLF + Parquet recording into an MCAP file (Foxglove, PlotJuggler)"
ORDER = 35


def add_arguments(parser) -> None:
    parser.add_argument("recording", type=Path, metavar="DIR", help="a recording directory (manifest.json, raw.blf)")
    parser.add_argument("--out", type=Path, metavar="FILE.mcap", help="where to write (default DIR/recording.mcap)")
    parser.add_argument("--rig", type=Path, metavar="RIG.toml", help="the rig file: device names, attachments")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")


def run(args) -> int:
    try:
        from handbus.recording.mcap_convert import convert_recording
    except ImportError:
        raise BadInput("handctl convert needs the mcap package: pip install 'handbus[live]'") from None
    from handbus.handctl.tools.direct_bus import load_rig_file

    if not (args.recording / "manifest.json").is_file():
        raise BadInput(f"{args.recording}: not a recording directory (no manifest.json)")
    out = args.out or args.recording / "recording.mcap"
    if out.exists() and not args.force:
        raise BadInput(f"{out}: exists; give another --out or --force")
    spec = load_rig_file(args.rig) if args.rig is not None else None
    try:
        summary = convert_recording(args.recording, out, spec=spec)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        raise BadInput(f"{args.recording}: {exc}") from None
    print(f"wrote {summary.path}: {summary.frames} frames, "
          f"{sum(summary.rows.values())} telemetry rows, {len(summary.topics)} channels")
    for topic, n in sorted(summary.topics.items()):
        print(f"  {topic}: {n}")
    return EXIT_PASSED if summary.frames or summary.rows else EXIT_FAILED
