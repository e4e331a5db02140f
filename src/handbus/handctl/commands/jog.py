"""handctl jog: move the gripper's servo or the ball-screw table by hand.

    handctl jog servo gripper --sim                        # interactive, emulated rig
    handctl jog servo gripper --sim --velocity 5 --for 1   # 5 rad/s for 1 s, then stop
    handctl jog servo gripper                              # interactive, through the daemon
    handctl jog table table --sim --to -0.05               # profile position move, m
    handctl jog table table --direct --rig rigs/reference.toml --by 0.002

Interactive servo jog (a terminal): hold right (or l) to move +, left (or h) to move -,
up/down (or +/-) step the jog speed, space stops, q quits. The axis moves only while the
hold key's autorepeat keeps arriving: release it and the axis stops within
--repeat-timeout (the dead-man; a terminal has no key-release events). The jog speed is
limited to the rig file's max_velocity (clamped, with a message). A live line shows
position (rad), velocity (rad/s) and current (A).

--velocity V --for T: no terminal needed; holds V for T s of rig time, stops, prints the
final position. A V beyond max_velocity is refused.

Table: --to POS or --by D (m, relative to home), a profile-position move within the rig
file's [min_position, max_position]; a target outside is refused before anything moves.

Modes: through a running daemon (the default; `jog` commands, hold_s as the daemon's
dead-man, renewed while the key is held; the rig must be armed), --direct (the rig file's
bus, no daemon; takes the bus lock), --sim (an emulated rig in this process).
Exit status: 0 done, 1 the rig or the daemon failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput, Parser
from handbus.handctl.rig_modes import DAEMON, add_mode_arguments, check_node, mode_of, rig_spec_for

NAME = "jog"
HELP = "jog the gripper servo (interactive or --velocity V --for T) or move the table (--to / --by)"
ORDER = 41

#: Table defaults (m/s, m/s^2): slow enough to watch.
TABLE_VELOCITY = 0.05
TABLE_ACCELERATION = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="axis_kind", required=True, metavar="AXIS", parser_class=Parser)
    servo = sub.add_parser("servo", help="jog a servo amplifier's motor (rad/s)",
                           description="Jog a servo: interactive in a terminal, or --velocity V --for T.")
    servo.add_argument("name", metavar="NAME", help="the servo's node name in the rig file (gripper)")
    add_mode_arguments(servo)
    servo.add_argument("--velocity", type=float, metavar="V", help="non-interactive: rad/s to hold (needs --for)")
    servo.add_argument("--for", dest="duration", type=float, metavar="T", help="non-interactive: seconds to hold V")
    servo.add_argument("--speed", type=float, default=10.0, metavar="S",
                       help="interactive: starting jog speed, rad/s (default 10)")
    servo.add_argument("--initial-timeout", type=float, default=0.7, metavar="S",
                       help="dead-man: how long one press moves before its autorepeat must start (default 0.7 s)")
    servo.add_argument("--repeat-timeout", type=float, default=0.15, metavar="S",
                       help="dead-man: a gap in the autorepeat longer than this = released = stop (default 0.15 s)")
    servo.add_argument("--hold-s", type=float, default=0.3, metavar="S",
                       help="through a daemon: the jog command's hold_s, the daemon's own dead-man (0.05..2, default 0.3)")

    table = sub.add_parser("table", help="move a ball-screw table (profile position, m)",
                           description="Move a ball-screw table to --to POS or by --by D (m).")
    table.add_argument("name", metavar="NAME", help="the table's node name in the rig file (table)")
    add_mode_arguments(table)
    where = table.add_mutually_exclusive_group(required=True)
    where.add_argument("--to", type=float, metavar="POS", help="target position, m relative to home")
    where.add_argument("--by", type=float, metavar="D", help="move by D m from where it is")
    table.add_argument("--velocity", type=float, default=TABLE_VELOCITY, metavar="V",
                       help=f"profile velocity, m/s (default {TABLE_VELOCITY})")
    table.add_argument("--acceleration", type=float, default=TABLE_ACCELERATION, metavar="A",
                       help=f"profile acceleration, m/s^2 (default {TABLE_ACCELERATION})")
    table.add_argument("--home", action="store_true",
                       help="home first: the table's present position becomes 0 (homing method 35)")


def run(args) -> int:
    if args.axis_kind == "servo":
        return _run_servo(args)
    return _run_table(args)


def _finite(value, flag: str) -> float:
    if value is None or not math.isfinite(value):
        raise BadInput(f"{flag} must be a finite number, got {value}")
    return float(value)


# -- servo ------------------------------------------------------------------------------------
def _run_servo(args) -> int:
    mode = mode_of(args)
    spec = rig_spec_for(args)
    max_velocity = math.inf
    if spec is not None:
        node = check_node(spec, args.name, ("servo_amp",), "servo")
        max_velocity = float(node.limits.get("max_velocity", math.inf))
    timed = args.velocity is not None or args.duration is not None
    if timed:
        if args.velocity is None or args.duration is None:
            raise BadInput("--velocity V and --for T go together (hold V rad/s for T s)")
        v = _finite(args.velocity, "--velocity")
        t = _finite(args.duration, "--for")
        if t <= 0:
            raise BadInput(f"--for must be > 0 s, got {t:g}")
        if abs(v) > max_velocity:
            raise BadInput(f"--velocity {v:g} rad/s exceeds {args.name}'s max_velocity {max_velocity:g} rad/s "
                           f"(the rig file's limits): give |V| <= {max_velocity:g}")
    else:
        if not os.isatty(sys.stdin.fileno()):
            raise BadInput("the interactive jog reads keys from a terminal and stdin is not one: run it in a "
                           "terminal, or use --velocity V --for T")
        if not (args.initial_timeout > 0 and args.repeat_timeout > 0):
            raise BadInput("--initial-timeout and --repeat-timeout must be > 0 s")
        if not args.speed > 0:
            raise BadInput(f"--speed must be > 0 rad/s, got {args.speed:g}")
    if mode == DAEMON and not 0.05 <= args.hold_s <= 2.0:
        raise BadInput(f"--hold-s must be 0.05..2 s (the daemon's jog dead-man), got {args.hold_s:g}")
    return asyncio.run(_servo(args, mode, spec, max_velocity, timed))


async def _servo(args, mode: str, spec, max_velocity: float, timed_jog: bool) -> int:
    from handbus.handctl.jog.jog_session import JogSession

    session = None
    if not timed_jog:
        session = JogSession(args.name, max_velocity, speed=args.speed, initial_timeout_s=args.initial_timeout,
                             repeat_timeout_s=args.repeat_timeout)
        if session.clamped:
            print(f"--speed {args.speed:g}: clamped to max_velocity {max_velocity:g} rad/s (the rig file's limit)")
    if mode == DAEMON:
        from handbus.handctl.rig_modes import daemon_client
        from handbus.handctl.jog.axes import DaemonServoAxis

        async with daemon_client(args, spec) as daemon:
            axis = DaemonServoAxis(daemon, args.name, hold_s=args.hold_s)
            return await _drive(args, axis, session)
    from handbus.handctl.rig_modes import local_rig
    from handbus.handctl.jog.axes import LocalServoAxis

    async with local_rig(args, f"handctl jog servo {args.name}") as local:
        axis = LocalServoAxis(local.rig, args.name)
        return await _drive(args, axis, session)


async def _drive(args, axis, session) -> int:
    from handbus.handctl.jog import runner
    from handbus.handctl.jog.keys import RawKeys

    await axis.start()
    try:
        if session is None:
            start, final = await runner.timed(axis, args.velocity, args.duration)
            errors = getattr(axis, "errors", [])
            if errors:
                print(f"handctl: jog {args.name}: {errors[0]}", file=sys.stderr)
                return EXIT_FAILED
            print(f"{args.name}: held {args.velocity:g} rad/s for {args.duration:g} s: moved "
                  f"{final - start:+.4f} rad (V*T = {args.velocity * args.duration:+.4f} rad); "
                  f"final position {final:+.4f} rad")
            return EXIT_PASSED
        with RawKeys() as keys:
            await runner.interactive(axis, session, keys, sys.stdout)
        return EXIT_PASSED
    finally:
        await axis.close()


# -- table ------------------------------------------------------------------------------------
def _run_table(args) -> int:
    mode = mode_of(args)
    spec = rig_spec_for(args)
    v = _finite(args.velocity, "--velocity")
    a = _finite(args.acceleration, "--acceleration")
    if v <= 0 or a <= 0:
        raise BadInput("--velocity and --acceleration must be > 0")
    target = None if args.to is None else _finite(args.to, "--to")
    if args.by is not None:
        _finite(args.by, "--by")
    limits = None
    if spec is not None:
        node = check_node(spec, args.name, ("ball_screw_table",), "table")
        lim = node.limits
        limits = (lim["min_position"], lim["max_position"])
        if v > lim.get("max_velocity", 1.0):
            raise BadInput(f"--velocity {v:g} m/s exceeds {args.name}'s max_velocity {lim.get('max_velocity', 1.0):g} m/s")
        if a > lim.get("max_acceleration", 5.0):
            raise BadInput(f"--acceleration {a:g} m/s^2 exceeds {args.name}'s max_acceleration "
                           f"{lim.get('max_acceleration', 5.0):g} m/s^2")
        if target is not None:
            _check_range(args.name, target, limits)
    if mode == DAEMON:
        return asyncio.run(_table_daemon(args, spec))
    return asyncio.run(_table_local(args, v, a, limits))


def _check_range(name: str, target: float, limits) -> None:
    lo, hi = limits
    if not lo <= target <= hi:
        raise BadInput(f"{name}: target {target:+.4f} m is outside the rig file's software limits "
                       f"[{lo:+.4f}, {hi:+.4f}] m (relative to home); nothing moved")


async def _table_daemon(args, spec) -> int:
    from handbus.handctl.rig_modes import daemon_client

    params = {"axis": args.name, **({"to": args.to} if args.to is not None else {"by": args.by}),
              "speed": args.velocity}
    async with daemon_client(args, spec) as daemon:
        result = await daemon.request("jog", params, timeout_s=max(daemon.timeout_s, 30.0))
    print(f"{args.name}: {result}")
    return EXIT_PASSED


async def _table_local(args, velocity: float, acceleration: float, limits) -> int:
    from handbus.protocol.cia402 import Mode
    from handbus.handctl.rig_modes import local_rig

    async with local_rig(args, f"handctl jog table {args.name}") as local:
        table = local.rig.table(args.name)
        async with local.rig.ticking():
            if args.home:
                await table.enable(Mode.HOMING)
                await table.home(method=35)
            await table.enable(Mode.PROFILE_POSITION)
            start = table.position
            target = args.to if args.to is not None else start + args.by
            lo, hi = table.allowed_range()
            _check_range(args.name, target, (lo, hi))
            await table.move_to(target, velocity=velocity, acceleration=acceleration)
        final = table.position
    print(f"{args.name}: moved from {start:+.5f} m to {final:+.5f} m (target {target:+.5f} m)")
    return EXIT_PASSED
