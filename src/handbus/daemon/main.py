"""hand-daemon: own a rig and serve its MQTT API (docs/mqtt_api.md).

    hand-daemon --rig rigs/reference.toml --sim                    # emulated rig, embedded broker
    hand-daemon --rig rigs/reference.toml --mqtt mqtt://daemon:PASS@127.0.0.1:1883
    hand-daemon --rig lab.toml --mqtt mqtts://daemon:PASS@broker.lab:8883 --tls-ca ca.crt
    hand-daemon --rig rigs/reference.toml --sim --sim-port 43200   # emulated bus on a known udp port
    hand-daemon --rig rigs/reference.toml --sim --telemetry-rate gripper=200 --telemetry-rate tactile_array=0
    hand-daemon --rig rigs/reference.toml --sim --foxglove                # + Foxglove live view, ws://127.0.0.1:8765

Credentials: in the URL, or in $HANDBUS_MQTT_URL (keeps the password off the command line).
With no --mqtt the embedded broker refuses commands without a password: on first start the
daemon writes an operator credential to $XDG_STATE_HOME/handbus/operator.json (default
~/.local/state/handbus/, mode 0600), which handctl finds by itself; anonymous clients may
only watch status, telemetry and events. docs/security.md: who may do what, per set-up.
An external broker (--mqtt or $HANDBUS_MQTT_URL) and the embedded broker's options
(--broker-port, --broker-password-file, --broker-acl-file) contradict each other: refused.
It prints one line when it starts, one when the rig is ready (bus, broker, how to connect)
and one when it stops (and why); warnings and errors go to stderr.
Exit: 0 after SIGTERM/SIGINT (axes stopped, recording closed, offline published); 2 for a
bad option or rig file; 1 if the rig cannot come up.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
from pathlib import Path

from handbus.errors import ConfigError, HandbusError
from handbus.cli_common import EXIT_BAD_INPUT, EXIT_FAILED, Parser
from handbus.daemon.broker_choice import refuse_two_brokers
from handbus.daemon.idle_clock import DEFAULT_IDLE_RATE_HZ
from handbus.daemon.sim_child import SIM_CLOCKS
from handbus.controllers.runtime.timer_ticker import PACING_MODES


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="hand-daemon", description=__doc__.split("\n\n")[0],
               formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--rig", help="a packaged rig's name (handctl rigs) or a rig TOML file; "
                   "default with --sim: reference; a real rig needs its own file")
    p.add_argument("--mqtt", metavar="URL", help="broker: mqtt://user:pass@host:port or mqtts://... "
                   "(default $HANDBUS_MQTT_URL, else an embedded broker on 127.0.0.1)")
    p.add_argument("--sim", action="store_true", help="run the emulated rig (hand-sim child, private "
                   "udp_multicast port, free-running clock) behind the same drivers")
    p.add_argument("--sim-clock", choices=SIM_CLOCKS, default="free-running",
                   help="with --sim: free-running (default: the emulator keeps its own time, as hardware does) or "
                        "lock-step (the daemon steps the emulator one period per tick, paced to wall time: what "
                        "the three-finger hand's controller needs so far, see docs/design-decisions.md)")
    p.add_argument("--cycle-inputs", choices=("this-sync", "latest"), default="this-sync",
                   help="free-running: each period's cycle reads the state its own SYNC sampled, waiting for "
                        "the drives' and F/T boards' answers (this-sync, default: a period less delay; the "
                        "three-finger hand needs it) or whatever arrived last (latest: the last SYNC's)")
    p.add_argument("--sim-port", type=int, metavar="PORT",
                   help="with --sim: the udp_multicast port of the hand-sim child (default: a free port, "
                        "private to this daemon); give one to attach a bus monitor or a test node "
                        "to the emulated bus (emulated rigs on one port hear each other)")
    p.add_argument("--rig-id", help="the rig's topic level handbus/v1/<id>/... (default: the rig file's name)")
    p.add_argument("--record", type=Path, metavar="DIR", help="record the bus and telemetry into DIR from the start")
    p.add_argument("--recordings-dir", type=Path, metavar="DIR",
                   help="record_start writes only under DIR (its 'dir' is a name relative to it; absolute "
                        "paths, '..' and symlinks out are refused); default: --record's DIR, else ./recordings")
    p.add_argument("--telemetry-rate", action="append", default=[], metavar="NAME=HZ",
                   help="telemetry rate of a device, a kind (servo_amp, ft_board, ...), bus or loop; 0 = off; repeatable")
    broker = p.add_argument_group("embedded broker (when no --mqtt)")
    broker.add_argument("--broker-port", type=int, help="port on 127.0.0.1 (default 1883; 0: any free port)")
    broker.add_argument("--broker-password-file", type=Path,
                        help="mosquitto_passwd file: its accounts replace the local operator credential and "
                             "anonymous clients are refused (the daemon logs in with an account of its own)")
    broker.add_argument("--broker-acl-file", type=Path,
                        help="Mosquitto acl file: its rules replace the default ones (the daemon's own "
                             "account keeps its rights); docs/security.md")
    tls = p.add_argument_group("TLS (mqtts://)")
    tls.add_argument("--tls-ca", type=Path, help="CA certificate that signed the broker's certificate")
    tls.add_argument("--tls-cert", type=Path, help="client certificate (brokers that require one)")
    tls.add_argument("--tls-key", type=Path, help="client key")
    tls.add_argument("--tls-insecure", action="store_true", help="do not check the broker's host name (lab CAs on IPs)")
    live = p.add_argument_group("Foxglove live view (read-only; docs/foxglove.md)")
    live.add_argument("--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
                      help="serve the live channels over the Foxglove WebSocket protocol (default port 8765; "
                           "0: any free port); off unless given")
    live.add_argument("--foxglove-host", default="127.0.0.1", metavar="ADDR",
                      help="address the live view binds (default 127.0.0.1: this machine only)")
    live.add_argument("--foxglove-rate", type=float, default=20.0, metavar="HZ",
                      help="most messages per second per live channel (default 20)")
    p.add_argument("--presence-timeout", type=float, default=15.0, help="s to wait for every node's heartbeat")
    p.add_argument("--no-tare", action="store_true", help="do not tare the F/T boards / baseline the tactile arrays at start")
    p.add_argument("--pacing", choices=PACING_MODES, default="timerfd",
                   help="how the loop is clocked: timerfd (the kernel's periodic timer; the loop sleeps between "
                        "ticks) or spin (sleep, then yield-spin to each deadline: more CPU, steadier on a "
                        "machine without timerfd) (default: %(default)s)")
    p.add_argument("--spin-s", type=float, default=0.0005,
                   help="--pacing spin: s of yield-spin before each deadline (default: %(default)s)")
    p.add_argument("--idle-rate", type=_idle_rate, default=DEFAULT_IDLE_RATE_HZ, metavar="HZ",
                   help="the slowest the loop ticks while the rig is ready, every drive disabled, nothing "
                        "recording and no request running; it is back at the control rate before anything "
                        "moves (0: always the control rate) (default: %(default)s)")
    p.add_argument("--max-backoff", type=float, default=5.0, help="longest wait between broker reconnects, s")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


def _idle_rate(text: str) -> float:
    try:
        hz = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of Hz") from None
    if not math.isfinite(hz) or hz < 0:
        raise argparse.ArgumentTypeError(f"{text}: give 0 (never idle) or a rate in Hz above 0")
    return hz


def _check_broker_files(parser, args) -> None:
    """Read the embedded broker's files now: a bad line is a usage error naming it, not a
    failure after the rig is up."""
    from handbus.mqtt_broker import AccessControl, AclFileError, PasswordFile, PasswordFileError
    for path, load in ((args.broker_password_file, PasswordFile.load), (args.broker_acl_file, AccessControl.load)):
        if path is not None:
            try:
                load(path)
            except (PasswordFileError, AclFileError) as exc:
                parser.error(str(exc))


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, stream=sys.stderr,
                        format="hand-daemon %(levelname)s %(name)s: %(message)s")
    from handbus.daemon.daemon import Daemon, DaemonOptions
    from handbus.daemon.mqtt_link import TlsOptions, parse_broker_url
    from handbus.rig_catalog import DEFAULT_RIG, looks_like_name
    if args.rig is None:
        if not args.sim:
            parser.error("--rig RIG.toml is needed for a real rig (with --sim the packaged "
                         f"{DEFAULT_RIG!r} rig is the default; handctl rigs lists them)")
        args.rig = DEFAULT_RIG
    if not looks_like_name(args.rig) and not Path(args.rig).is_file():
        parser.error(f"--rig {args.rig}: no such file (packaged rigs go by name: handctl rigs)")
    for path, flag in ((args.tls_ca, "--tls-ca"), (args.tls_cert, "--tls-cert"), (args.tls_key, "--tls-key")):
        if path is not None and not path.is_file():
            parser.error(f"{flag} {path}: no such file")
    if args.mqtt:
        try:
            parse_broker_url(args.mqtt)
        except ValueError as exc:
            parser.error(str(exc))
    if args.sim_clock != "free-running" and not args.sim:
        parser.error(f"--sim-clock {args.sim_clock}: only with --sim (a real rig's clock is in its rig file)")
    if args.sim_port is not None:
        if not args.sim:
            parser.error(f"--sim-port {args.sim_port}: only with --sim (a real rig's port is in its rig file)")
        if not 1 <= args.sim_port <= 65535:
            parser.error(f"--sim-port {args.sim_port}: must be 1..65535")
    refuse_two_brokers(parser, args)      # an external URL would silently drop the embedded broker's options
    if not 0 <= args.broker_port <= 65535:
        parser.error(f"--broker-port {args.broker_port}: must be 0..65535")
    if args.mqtt and (args.broker_password_file or args.broker_acl_file):
        parser.error("--broker-password-file/--broker-acl-file are for the embedded broker; with --mqtt the "
                     "broker you point at has its own files")
    _check_broker_files(parser, args)
    foxglove = None
    if args.foxglove is not None:
        if not 0 <= args.foxglove <= 65535:
            parser.error(f"--foxglove {args.foxglove}: the port must be 0..65535")
        if not 0 < args.foxglove_rate <= 200:
            parser.error(f"--foxglove-rate {args.foxglove_rate:g}: give 0 < HZ <= 200")
        try:
            import foxglove  # noqa: F401
        except ImportError:
            parser.error("--foxglove needs the foxglove-sdk package: pip install 'handbus[live]'")
        from handbus.daemon.live_view import LiveViewOptions
        foxglove = LiveViewOptions(port=args.foxglove, host=args.foxglove_host, rate_hz=args.foxglove_rate)
    tls = None
    if args.tls_ca or args.tls_cert or args.tls_key or args.tls_insecure:
        if bool(args.tls_cert) != bool(args.tls_key):
            parser.error("--tls-cert and --tls-key go together")
        tls = TlsOptions(str(args.tls_ca) if args.tls_ca else None, str(args.tls_cert) if args.tls_cert else None,
                         str(args.tls_key) if args.tls_key else None, args.tls_insecure)
    if args.recordings_dir is not None and args.recordings_dir.exists() and not args.recordings_dir.is_dir():
        parser.error(f"--recordings-dir {args.recordings_dir}: exists and is not a directory")
    options = DaemonOptions(rig_path=args.rig, mqtt_url=args.mqtt, sim=args.sim, rig_id=args.rig_id,
                            record_dir=args.record, telemetry_rates=args.telemetry_rate, broker_port=args.broker_port,
                            broker_password_file=args.broker_password_file, broker_acl_file=args.broker_acl_file,
                            tls=tls, presence_timeout_s=args.presence_timeout, tare_at_start=not args.no_tare,
                            spin_s=args.spin_s, pacing=args.pacing, max_backoff_s=args.max_backoff,
                            sim_port=args.sim_port, sim_clock=args.sim_clock, cycle_inputs=args.cycle_inputs,
                            foxglove=foxglove, recordings_dir=args.recordings_dir, idle_rate_hz=args.idle_rate)
    try:
        daemon = Daemon(options)
        from handbus.daemon.telemetry import parse_rates
        parse_rates(args.telemetry_rate, {n.name: n.kind for n in daemon.spec.nodes})
    except (HandbusError, ValueError) as exc:
        print(f"hand-daemon: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from handbus.daemon.daemon_lines import StatusLines
    lines = StatusLines(daemon)          # starting now, ready once up, stopped (and why) at the end
    try:
        code = asyncio.run(daemon.run())
    except ConfigError as exc:           # the rig file and the bus disagree: bad input, as --help says
        print(f"hand-daemon: {exc}", file=sys.stderr)
        lines.stopped(EXIT_BAD_INPUT, exc)
        return EXIT_BAD_INPUT
    except (HandbusError, RuntimeError) as exc:
        print(f"hand-daemon: {exc}", file=sys.stderr)
        lines.stopped(EXIT_FAILED, exc)
        return EXIT_FAILED
    lines.stopped(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
