"""handctl monitor: a live view of the bus: rate per message, bus load, errors.

    handctl monitor --rig rigs/reference.toml --direct            # on the bus itself
    handctl monitor --rig rigs/reference.toml --direct --for 10 --json
    handctl monitor --rig rigs/reference.toml                     # the daemon's bus telemetry

Messages are named and decoded with the protocol's definitions (hand.dbc for the F/T boards
and tactile arrays, the EDS object dictionaries for the drives' PDOs) and the rig file's
node names. On a terminal the view is redrawn in place every --interval seconds; otherwise
(a pipe, a log) each refresh is printed as a block of plain lines, or as one JSON line with
--json. Rates of a lock-step rig are per second of rig time (SYNCs x period), see
handbus/handctl/tools/bus_monitor.py. Runs until Ctrl-C, or for --for seconds.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import sys

from handbus.cli_common import EXIT_PASSED, BadInput
from handbus.handctl.tools.cli_support import add_target_arguments, daemon_client, run_async

NAME = "monitor"
HELP = "live view of the bus: rate per message, bus load, errors"
ORDER = 31

_CLEAR = "\x1b[H\x1b[2J"


def add_arguments(parser) -> None:
    add_target_arguments(parser)
    parser.add_argument("--for", dest="duration", type=float, metavar="SECONDS",
                        help="stop after this many seconds (default: until Ctrl-C)")
    parser.add_argument("--interval", type=float, default=1.0, metavar="S", help="refresh period (default 1 s)")
    parser.add_argument("--time-base", choices=("auto", "wall", "rig"), default="auto",
                        help="--direct: rates per wall second or per rig second (auto: rig time on a "
                             "lock-step rig file)")
    parser.add_argument("--json", action="store_true", help="one JSON line per refresh instead of the table")


def _check(args) -> None:
    if args.duration is not None and args.duration <= 0:
        raise BadInput(f"--for {args.duration:g}: give a positive number of seconds")
    if args.interval <= 0:
        raise BadInput(f"--interval {args.interval:g}: give a positive number of seconds")


class _Screen:
    """Where refreshes go: redrawn in place on a terminal, appended otherwise."""

    def __init__(self, out, as_json: bool):
        self.out = out
        self.as_json = as_json
        self.tty = not as_json and hasattr(out, "isatty") and out.isatty()

    def show(self, snapshot: dict, title: str) -> None:
        from handbus.handctl.tools.bus_monitor import render_text

        if self.as_json:
            self.out.write(json.dumps(snapshot, default=str) + "\n")
        else:
            width = shutil.get_terminal_size((120, 40)).columns if self.tty else 160
            text = render_text(snapshot, title=title, width=width)
            self.out.write((_CLEAR + text + "\n") if self.tty else (text + "\n\n"))
        self.out.flush()


async def monitor_pump(pump, spec, *, duration_s: float | None, interval_s: float = 1.0,
                       time_base: str = "auto", out=None, as_json: bool = False, title: str = "") -> list[dict]:
    """Monitor a started pump; print a refresh every ``interval_s``; return the snapshots."""
    from handbus.handctl.tools.bus_monitor import BusMonitor

    try:
        monitor = BusMonitor(pump, spec, time_base=time_base).start()
    except ValueError as exc:
        raise BadInput(f"--time-base: {exc}") from None
    screen = _Screen(out or sys.stdout, as_json)
    loop = asyncio.get_running_loop()
    end = None if duration_s is None else loop.time() + duration_s
    snapshots = []
    try:
        while True:
            wait = interval_s if end is None else min(interval_s, end - loop.time())
            if wait > 0:
                await asyncio.sleep(wait)
            snap = monitor.snapshot()
            snapshots.append(snap)
            screen.show(snap, title)
            if end is not None and loop.time() >= end - 1e-3:
                return snapshots
    finally:
        monitor.stop()


async def _direct(args) -> int:
    from handbus.handctl.tools.direct_bus import open_direct, resolve_bus

    target = resolve_bus(args)
    cfg = target.config
    title = f"{target.rig_name or 'bus'} {cfg.interface} {cfg.channel or ''}" + (
        f":{cfg.options['port']}" if "port" in cfg.options else "")
    async with open_direct(target, f"handctl monitor (rig {target.rig_name or '-'})") as direct:
        await monitor_pump(direct.pump, direct.spec, duration_s=args.duration, interval_s=args.interval,
                           time_base=args.time_base, as_json=args.json, title=title)
    return EXIT_PASSED


def named_by_rig(sample: dict, spec) -> dict:
    """The daemon's "bus" telemetry with "<MESSAGE> node N" keys given the rig file's node names,
    and its messages (id, rate, the last frame decoded) for the same table as --direct."""
    names = {f"node {n.node_id}": n.name for n in spec.nodes} if spec is not None else {}

    def rename(key: str) -> str:
        head, sep, tail = key.rpartition(" node ")
        return f"{head} {names.get('node ' + tail, 'node ' + tail)}" if sep else key

    rates = {rename(k): v for k, v in (sample.get("frames_per_s") or {}).items()}
    return {**sample, "frames_per_s": rates, "messages": daemon_messages(sample, spec, rename)}


def daemon_messages(sample: dict, spec, rename) -> list[dict]:
    """One row per message of the daemon's bus telemetry: its identifier and its last frame
    decoded by the protocol's definitions (a daemon older than last_frames: rates only)."""
    import can

    from handbus.handctl.tools.bus_dictionary import BusDictionary

    dictionary = BusDictionary(spec)
    last = {rename(k): v for k, v in (sample.get("last_frames") or {}).items()}
    rows = []
    for name, rate in sorted((sample.get("frames_per_s") or {}).items()):
        name = rename(name)
        frame = last.get(name)
        row = {"name": name, "id": None, "rate_hz": rate, "last": {}}
        if frame is not None:
            row["id"] = frame["id"]
            row["last"] = dictionary.decode(can.Message(arbitration_id=frame["id"], is_extended_id=False,
                                                        data=bytes.fromhex(frame["data"])))
        rows.append(row)
    return rows


async def _through_daemon(args) -> int:
    from handbus.handctl.tools.direct_bus import load_rig_file

    spec = load_rig_file(args.rig)
    screen = _Screen(sys.stdout, args.json)
    async with daemon_client(args) as daemon:
        title = f"{daemon.rig} through hand-daemon"

        async def show():
            async for _device, sample in daemon.telemetry("bus"):
                screen.show(named_by_rig(sample, spec), title)

        try:
            await asyncio.wait_for(show(), args.duration)
        except asyncio.TimeoutError:
            pass
    return EXIT_PASSED


def run(args) -> int:
    _check(args)
    return run_async(_direct(args) if args.direct else _through_daemon(args))
