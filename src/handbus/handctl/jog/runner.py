"""The jog loops: interactive (keys -> JogSession -> axis, live readout), timed, and table moves.

Interactive: every ``period_s`` of wall time the keys that arrived are handed to the
session, its setpoint goes to the axis, and ``period_s`` of rig time passes; in lock-step
the loop then sleeps what is left of the period, so the emulated rig runs no faster than
the wall clock the dead-man is timed on (it may run slower on a loaded machine: then an
axis travels less, never more, after its key is released). The readout line is rewritten
in place (carriage return) ``readout_s`` apart; messages (speed changes, the limit) go on
lines of their own. On any way out (q, Ctrl-C, the terminal closing, an error) the setpoint
is 0 before the loop returns.
"""

from __future__ import annotations

import asyncio
import math
import time

from handbus.errors import HandbusError

from handbus.handctl.jog.jog_session import KEY_HELP, JogSession, readout


async def interactive(axis, session: JogSession, keys, out, *, period_s: float = 0.02,
                      readout_s: float = 0.1, clock=time.monotonic) -> None:
    def show(line: str) -> None:
        out.write(f"\r\x1b[K{line}")
        out.flush()

    out.write(f"{KEY_HELP}\r\n")
    out.flush()
    next_readout = clock()
    try:
        while True:
            started = clock()
            quit_now = False
            while (key := keys.get_nowait()) is not None:
                outcome = session.on_key(key, started)
                if outcome.quit:
                    quit_now = True
                    break
                if outcome.message:
                    out.write(f"\r\x1b[K{outcome.message}\r\n")
            if quit_now:
                break
            axis.command(session.setpoint(clock()))
            await axis.run_for(period_s)
            errors = getattr(axis, "errors", None)
            while errors:
                out.write(f"\r\x1b[Kdaemon: {errors.pop(0)}\r\n")
            now = clock()
            if now >= next_readout:
                s = axis.state()
                show(readout(session.axis, s.position, s.velocity, s.current, session=session, t=s.t))
                next_readout = now + readout_s
            await asyncio.sleep(max(0.0, started + period_s - clock()))
    finally:
        axis.command(0.0)
        await axis.run_for(period_s)
        s = axis.state()
        out.write(f"\r\x1b[K{readout(session.axis, s.position, s.velocity, s.current, t=s.t)}\r\nstopped\r\n")
        out.flush()


class JogStalled(HandbusError):
    """The rig's clock stopped advancing during a timed jog (the axis was told to stop)."""


async def timed(axis, velocity: float, duration_s: float, *, step_s: float = 0.02,
                settle_timeout_s: float = 2.0, wall_factor: float = 20.0) -> tuple[float, float]:
    """Hold ``velocity`` for ``duration_s`` of rig time, stop, wait for standstill.
    Returns (start position, final position). If the rig's time does not get there within
    ``wall_factor`` times as much wall time (a stalled rig or telemetry), the axis is told to
    stop and JogStalled says so."""
    wall_deadline = time.monotonic() + max(10.0, wall_factor * (duration_s + settle_timeout_s))

    def check_wall() -> None:
        if time.monotonic() > wall_deadline:
            axis.command(0.0)
            raise JogStalled(f"{axis.name}: the rig's clock stalled at t = {axis.state().t:.3f} s during the jog; "
                             f"the axis was told to stop (check the rig / the daemon's telemetry)")

    await axis.run_for(step_s)                   # a fresh feedback before the start position
    start = axis.state().position
    t0 = axis.state().t
    begin = getattr(axis, "begin", None)
    if begin is not None:                        # through a daemon: a refusal stops here
        await begin(velocity)
    while axis.state().t - t0 < duration_s - 1e-9:
        check_wall()
        axis.command(velocity)
        await axis.run_for(max(1e-3, min(step_s, duration_s - (axis.state().t - t0))))
    axis.command(0.0)
    t_stop = axis.state().t
    while axis.state().t - t_stop < settle_timeout_s:
        check_wall()
        await axis.run_for(step_s)
        s = axis.state()
        if math.isfinite(s.velocity) and abs(s.velocity) <= max(0.01 * abs(velocity), 1e-3):
            break
    await axis.run_for(step_s)
    return start, axis.state().position
