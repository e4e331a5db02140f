"""handctl record: record the bus (raw frames) and its decoded telemetry to a directory.

    handctl record --rig rigs/reference.toml --direct --out rec/run1 --for 10
    handctl record --rig rigs/reference.toml --out run1 --for 10        # the daemon records (under its recording dir)
    handctl record --rig rigs/reference.toml --stop                     # stop the daemon's recording
    handctl record --rig rigs/reference.toml --direct --out rec/run2 --format mcap   # one MCAP file

--direct listens on the bus itself (taking the bus lock, so not while a daemon owns it) and
writes raw.blf (every frame, python-can BLF: can.LogReader, CANalyzer, asammdf read it),
telemetry/<device>/part-*.parquet decoded from the frames in wire units (see
handbus/handctl/tools/passive_telemetry.py) and manifest.json. Through a daemon it sends
record_start (with --out as the directory, if given: a name relative to the daemon's recording
directory, its --recordings-dir; anything that leaves it is refused, forbidden_path) and, after --for seconds or on
Ctrl-C, record_stop, and prints what the daemon wrote. Ctrl-C or SIGTERM stop a recording
cleanly: everything queued is written. A recorder that fell behind says so and exits 1; so
does a --direct recording on udp_multicast whose socket the kernel dropped datagrams from
(counted in manifest.json, "transport").

--format mcap writes recording.mcap (and manifest.json) instead of raw.blf + Parquet: one
channel per device signal with its JSON Schema, the raw frames on /can/frames, the rig file
and calibrations attached (handbus/recording/mcap_schemas.py lists the channels); Foxglove
and PlotJuggler open it (docs/foxglove/reference.layout.json is a layout for it). Through a
daemon, record_start is sent with format "mcap". handctl convert turns a BLF + Parquet
recording into MCAP.

A --direct recording only listens: on a rig nothing has brought up (a bare `hand-sim`, a
powered rig with no host) the nodes are pre-operational, nothing streams and nothing sends
SYNC, so only heartbeats arrive. --bring-up makes the recording the rig's host for its
duration (presence, configuration, NMT start, streams on, SYNC; the drives stay disabled).
A recording with no telemetry rows says what is missing and how to get it, and exits 1.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput
from handbus.handctl.tools.cli_support import add_target_arguments, daemon_client, run_async

NAME = "record"
HELP = "record the raw bus and decoded telemetry (or start/stop the daemon's recorder)"
ORDER = 32


def add_arguments(parser) -> None:
    add_target_arguments(parser)
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="directory for the recording (--direct: required; through a daemon: "
                             "a name under its --recordings-dir)")
    parser.add_argument("--for", dest="duration", type=float, metavar="SECONDS",
                        help="stop after this many seconds (default: until Ctrl-C)")
    parser.add_argument("--stop", action="store_true", help="through a daemon: stop its recording and report it")
    parser.add_argument("--format", choices=("blf", "mcap"), default="blf",
                        help="blf: raw.blf + Parquet telemetry (default); mcap: one recording.mcap")
    parser.add_argument("--bring-up", action="store_true",
                        help="--direct: bring the rig up for the recording (NMT start, streams, SYNC; drives "
                             "stay disabled), for a rig no host is running (a bare hand-sim)")
    parser.add_argument("--queue-limit", type=int, default=100_000, metavar="N",
                        help="--direct: frames (and rows) the recorder may hold before it drops (default 100000)")


def _check(args) -> None:
    if args.duration is not None and args.duration <= 0:
        raise BadInput(f"--for {args.duration:g}: give a positive number of seconds")
    if args.direct:
        if args.stop:
            raise BadInput("--stop is for a daemon's recording; a --direct recording stops with --for or Ctrl-C")
        if args.out is None:
            raise BadInput("--direct needs --out DIR, the directory to record into")
    elif args.bring_up:
        raise BadInput("--bring-up is for --direct: through a daemon the rig is up already")
    if args.out is not None:
        if args.out.exists() and not args.out.is_dir():
            raise BadInput(f"--out {args.out}: exists and is not a directory")
        if args.out.is_dir() and (args.out / "manifest.json").exists():
            raise BadInput(f"--out {args.out}: already holds a recording; choose a new directory")
    if args.format == "mcap" and args.direct:      # through a daemon, the daemon writes it
        try:
            import mcap  # noqa: F401
        except ImportError:
            raise BadInput("--format mcap needs the mcap package: pip install 'handbus[live]'") from None
    if args.queue_limit < 1:
        raise BadInput(f"--queue-limit {args.queue_limit}: must be at least 1")


async def _until_stopped(duration: float | None) -> None:
    """Return after ``duration`` seconds, or at Ctrl-C / SIGTERM, whichever is first."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    try:
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(stop.wait(), duration)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def _print_summary(where: str, frames: int, rows: int | None, dropped: int, files: list) -> None:
    print(f"recorded {frames} frames" + (f", {rows} telemetry rows" if rows is not None else "")
          + f" to {where}" + (f"; DROPPED {dropped} (the recorder fell behind)" if dropped else ""))
    for f in files:
        print(f"  {f}")


async def _direct(args) -> int:
    from handbus.recording import McapRecorder, Recorder
    from handbus.handctl.tools.direct_bus import open_direct, resolve_bus, udp_kernel_drops
    from handbus.handctl.tools.passive_telemetry import PassiveTelemetry

    target = resolve_bus(args)
    rig_name = target.rig_name or "bus"
    behind_said = []

    def on_behind(stats) -> None:
        if not behind_said:
            print(f"handctl record: the recorder is falling behind (backlog {stats.backlog}, "
                  f"dropped {stats.dropped}); the recording will be incomplete", file=sys.stderr)
            behind_said.append(stats)

    async with open_direct(target, f"handctl record (rig {rig_name})") as direct:
        if args.format == "mcap":
            rec = McapRecorder(args.out, rig_name=rig_name, spec=direct.spec, queue_limit=args.queue_limit)
        else:
            rec = Recorder(args.out, rig_name=rig_name, queue_limit=args.queue_limit)
        rec.on_behind = on_behind
        decoder = PassiveTelemetry(rec.telemetry, direct.spec)
        drops_before = udp_kernel_drops(direct.pump.bus)
        rec.start(direct.pump)
        untap = direct.pump.subscribe_all(decoder.on_frame)
        try:
            async with _host(direct, args.bring_up):
                print(f"recording {rig_name} into {args.out}"
                      + (f" for {args.duration:g} s" if args.duration else " (Ctrl-C stops)"), file=sys.stderr)
                await _until_stopped(args.duration)
        finally:
            untap()
            drops_after = udp_kernel_drops(direct.pump.bus)
            transport_drops = None if drops_before is None or drops_after is None else drops_after - drops_before
            if transport_drops is not None:
                rec.manifest_extra["transport"] = {"udp_kernel_drops": transport_drops}
            summary = await rec.stop()
    if args.format == "mcap":
        files = [str(f) for f in summary.files] + [f"  {d}: {n} rows" for d, n in sorted(summary.telemetry.items())]
    else:
        files = [str(f) for f in summary.files if f.suffix != ".parquet"] + [
            f"{args.out / 'telemetry' / d}/ ({n} rows)" for d, n in sorted(summary.telemetry.items())]
    _print_summary(str(args.out), summary.frames, summary.telemetry_rows, summary.dropped, files)
    if transport_drops:
        print(f"handctl record: the kernel dropped {transport_drops} datagrams on the udp_multicast socket "
              f"before they reached the recorder (this process was starved of CPU); the recording has gaps",
              file=sys.stderr)
    if not summary.telemetry_rows:
        print(nothing_streamed(summary.frames, args.bring_up), file=sys.stderr)
        return EXIT_FAILED
    return EXIT_FAILED if summary.dropped or transport_drops else EXIT_PASSED


@contextlib.asynccontextmanager
async def _host(direct, bring_up: bool):
    """With --bring-up: the rig brought up on the recording's own pump and kept running
    (lock-step: SYNC steps back to back; free-running: the SYNC task), closed at the end."""
    if not bring_up:
        yield
        return
    from handbus.devices.rig import Rig

    if direct.spec is None:
        raise BadInput("--bring-up needs --rig RIG.toml: the recording brings the rig's nodes up from it")
    rig = Rig(direct.spec, direct.pump, owns_pump=False)
    rig.produces_sync = True                    # ticking() or start_sync below
    try:
        print("bringing the rig up (--bring-up)", file=sys.stderr)
        await rig.bring_up()
        if rig.lock_step:
            async with rig.ticking():
                yield
        else:
            rig.start_sync()
            yield
    finally:
        await rig.close()


def nothing_streamed(frames: int, brought_up: bool) -> str:
    """Why a recording has no telemetry rows, and the command that gets some."""
    if brought_up:
        return (f"handctl record: no telemetry in {frames} frames although the rig was brought up: check the "
                f"nodes' streams (handctl scan --direct, handctl monitor --direct)")
    return (f"handctl record: no telemetry recorded ({frames} frames, heartbeats only): no node was streaming, "
            f"nothing had brought the rig up (NMT start, streams on, SYNC). A --direct recording only listens: "
            f"run a host meanwhile (hand-demo --no-spawn, or hand-daemon and record through it without --direct), "
            f"or add --bring-up to make this recording the rig's host")


async def _through_daemon(args) -> int:
    async with daemon_client(args) as daemon:
        if not args.stop:
            params = {"dir": str(args.out)} if args.out is not None else {}
            if args.format != "blf":
                params["format"] = args.format
            started = await daemon.request("record_start", params)
            where = started.get("dir") or args.out or "the daemon's recording directory"
            print(f"the daemon of rig {daemon.rig} is recording into {where}"
                  + (f" for {args.duration:g} s" if args.duration else " (Ctrl-C stops)"), file=sys.stderr)
            await _until_stopped(args.duration)
        result = await daemon.request("record_stop")
    dropped = int(result.get("dropped", 0))
    _print_summary(str(result.get("dir", "the daemon's directory")), int(result.get("frames", 0)),
                   result.get("telemetry_rows"), dropped, result.get("files", []))
    return EXIT_FAILED if dropped else EXIT_PASSED


def run(args) -> int:
    _check(args)
    return run_async(_direct(args) if args.direct else _through_daemon(args))
