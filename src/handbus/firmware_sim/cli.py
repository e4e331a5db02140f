"""hand-sim: run the emulated rig of a rig file as its own process on the configured bus.

    hand-sim --rig rigs/reference.toml                       # the rig file's bus and clock
    hand-sim --rig rigs/reference.toml --clock free-running
    hand-sim --rig rigs/reference.toml --interface socketcan --channel vcan0
    hand-sim --rig rigs/reference.toml --control-socket /tmp/hand-sim/control.sock

The drivers (or cansend/candump) talk to it exactly as to the real rig. It prints one
`ready` line when every node is booted, a status line every --status-every seconds, and
stops cleanly on Ctrl-C or SIGTERM. It refuses to start (exit 1) when something on the bus
already answers for one of its node ids (a second hand-sim on the same port). With --control-socket another process (hand-daemon --sim)
can put known test loads on the emulated F/T sensors (handbus.firmware_sim.control_socket), as a
calibration fixture would.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time

from handbus.bus import BusConfig, open_bus
from handbus.errors import HandbusError
from handbus.realtime import enter_fifo, env_cpus, env_priority, pin_thread
from handbus.rig_file import CLOCK_MODES, load_rig
from handbus.firmware_sim.assembly import build_emulated_rig, build_world
from handbus.firmware_sim.bus_probe import taken_message, taken_node_ids


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hand-sim", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--rig", default="reference", help="a packaged rig's name or a rig TOML file (default: reference)")
    bus = p.add_argument_group("bus (overrides the rig file's [bus])")
    bus.add_argument("--interface", help="python-can interface: socketcan, udp_multicast, virtual, slcan, ...")
    bus.add_argument("--channel", help="channel: vcan0, a multicast group, a serial port, ...")
    bus.add_argument("--bitrate", type=int, help="bit rate for the bus-load figure (default: rig file)")
    bus.add_argument("--port", type=int, help="udp_multicast port (isolates buses)")
    p.add_argument("--clock", choices=CLOCK_MODES, help="lock-step (SYNC advances the world) or free-running")
    p.add_argument("--period", type=float, help="control period in s (lock-step: world time per SYNC)")
    p.add_argument("--object-mass", type=float, help="kg, overrides [sim] object_mass")
    p.add_argument("--object-friction", type=float, help="mu, overrides [sim] object_friction")
    p.add_argument("--duration", type=float, help="exit after this many wall seconds (default: run until stopped)")
    p.add_argument("--control-socket", metavar="PATH",
                   help="serve test loads on the F/T sensors on this Unix socket (JSON lines; "
                        "handbus.firmware_sim.control_socket): how hand-daemon --sim calibrates")
    p.add_argument("--status-every", type=float, default=0.0, help="print a JSON status line every N wall seconds")
    p.add_argument("--rt-priority", type=_fifo_priority, metavar="N",
                   help="run the simulation thread under SCHED_FIFO priority N (1..99; needs root or CAP_SYS_NICE), "
                        "as the hardware it stands in for keeps real time (default: $HANDBUS_RT_PRIORITY, "
                        "which hand-daemon --sim passes on)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, format="hand-sim %(levelname)s %(name)s: %(message)s")
    try:
        spec = load_rig(args.rig)
        if args.clock or args.period:
            spec = spec.with_clock(args.clock, args.period)
        options = {"port": args.port} if args.port is not None else None
        cfg = BusConfig.resolve(spec.bus, cli_interface=args.interface, cli_channel=args.channel,
                                cli_bitrate=args.bitrate, cli_options=options, source=str(spec.source))
        bus = open_bus(cfg)
        try:
            # first, and before the world is built (seconds): a second hand-sim on this bus
            # is said at once, instead of both answering every request and garbling them
            taken = taken_node_ids(bus, spec.nodes)
            if not taken:
                world = build_world(spec, object_mass=args.object_mass, object_friction=args.object_friction)
                host = build_emulated_rig(spec, bus=bus, world=world)
        except BaseException:
            bus.shutdown()  # else python-can warns on exit: a second line after our one-line error
            raise
        if taken:
            bus.shutdown()
            port = f" port {cfg.options['port']}" if "port" in (cfg.options or {}) else ""
            where = f"{cfg.interface} {cfg.channel or ''}{port}"
            print(f"hand-sim: {taken_message(taken, spec.nodes, where)}", file=sys.stderr)
            return 1
    except HandbusError as exc:
        print(f"hand-sim: {exc}", file=sys.stderr)
        return 2
    control = None
    if args.control_socket:
        from handbus.firmware_sim.control_socket import ControlSocket
        try:
            control = ControlSocket(args.control_socket, spec, world).start()
        except OSError as exc:
            bus.shutdown()
            print(f"hand-sim: --control-socket {args.control_socket}: {exc}", file=sys.stderr)
            return 2
    stop = host.stop_event
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    nodes = " ".join(f"{n.name}({n.node_id})" for n in spec.nodes)
    print(f"hand-sim: rig '{spec.name}' on {cfg.interface} {cfg.channel or ''} {cfg.options or ''}, "
          f"{spec.clock.mode} {spec.clock.period_s * 1000:g} ms, physics {world.physics_dt * 1000:g} ms; nodes: {nodes}", flush=True)
    print("ready", flush=True)

    def watchdog():
        started = time.monotonic()
        next_status = started + args.status_every if args.status_every else None
        while not stop.wait(0.1):
            now = time.monotonic()
            if args.duration and now - started >= args.duration:
                stop.set()
            if next_status and now >= next_status:
                next_status = now + args.status_every
                print(json.dumps(status(host)), flush=True)

    threading.Thread(target=watchdog, daemon=True).start()
    # After the watchdog and control-socket threads started: they stay at normal priority.
    enter_fifo(args.rt_priority if args.rt_priority is not None else env_priority(), "hand-sim's simulation thread")
    pin_thread(env_cpus(), "hand-sim's simulation thread")
    try:
        host.run_forever()
    finally:
        if control is not None:
            control.close()
        bus.shutdown()
    print(json.dumps(status(host)), flush=True)
    return 0


def _fifo_priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{text!r} is not a SCHED_FIFO priority: give a whole number 1..99")
    return value


def status(host) -> dict:
    clock = host.clock.stats
    out = {"sim_time": round(host.world.time, 6), "syncs": clock.syncs, "substeps": clock.substeps,
           "frames_in": host.frames_in, "frames_out": host.frames_out, "tx_errors": host.tx_errors,
           "node_errors": host.node_errors, "echoes_dropped": host.echoes.dropped,
           "max_lag_s": round(clock.max_lag_s, 6), "lag_resets": clock.lag_resets}
    # The drives' watch on the host heartbeat (0x1016): its events carry the node's own clock
    # (time.monotonic of this process; "wall_minus_monotonic" maps it to time.time()).
    consumers = {n.name: n.heartbeat_consumer.report() for n in host.nodes if hasattr(n, "heartbeat_consumer")}
    if consumers:
        out["heartbeat_consumers"] = consumers
        out["wall_minus_monotonic"] = time.time() - time.monotonic()
    return out


if __name__ == "__main__":
    sys.exit(main())
