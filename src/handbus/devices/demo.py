"""hand-demo: bring up the reference rig through the drivers and show what the sensors see.

    hand-demo --rig rigs/reference.toml                 # starts hand-sim itself (udp_multicast)
    hand-demo --rig rigs/reference.toml --no-spawn      # talk to a rig (or hand-sim) already running
    hand-demo --rig rigs/reference.toml --out out/demo  # also write demo.png and demo.json

The fingers close on the object, hold it, the table moves down with the first paper's
acceleration, and the demo prints the grasp force, the weight felt as friction on the F/T
boards, and the tactile images, then opens the gripper. The same code runs against real
hardware: only the rig file's [bus] differs.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.errors import HandbusError
from handbus.protocol.cia402 import Mode
from handbus.rig_file import RigSpec, load_rig
from handbus.devices.rig import Rig
from handbus.bus.config import free_udp_port

GRAVITY = 9.81
#: Proportional force servo over the velocity-mode amp: v = Kp (F_target - F). With the
#: finger stiffness Kx = 80 N/rad (second paper) the force loop's bandwidth is Kp*Kx; Kp = 0.25
#: (the second paper's gain) gives 20 rad/s, a 50 ms time constant. Only a demo hold, not one of
#: the papers' controllers (those live in `controllers`).
FORCE_GAIN_RAD_S_PER_N = 0.25
#: Closing speed, motor rad/s (5 mm/s at the fingers): slow enough that the contact impact
#: stays far below the F/T range.
APPROACH_RAD_S = 25.0


@dataclass
class Trace:
    t: list[float] = field(default_factory=list)
    table_z: list[float] = field(default_factory=list)
    grasp_left: list[float] = field(default_factory=list)
    grasp_right: list[float] = field(default_factory=list)
    friction: list[float] = field(default_factory=list)     # Fx left + right: the weight felt
    tactile_left: list[float] = field(default_factory=list)
    tactile_right: list[float] = field(default_factory=list)
    motor_current: list[float] = field(default_factory=list)

    def add(self, t, rig: Rig):
        fl = rig.ft("ft_left").latest_valid
        fr = rig.ft("ft_right").latest_valid
        tl = rig.tactile("tactile_left").latest
        tr = rig.tactile("tactile_right").latest
        self.t.append(t)
        self.table_z.append(rig.table().position)
        self.grasp_left.append(fl.wrench[2] if fl else math.nan)
        self.grasp_right.append(fr.wrench[2] if fr else math.nan)
        self.friction.append((fl.wrench[0] + fr.wrench[0]) if fl and fr else math.nan)
        self.tactile_left.append(tl.total_force if tl else math.nan)
        self.tactile_right.append(tr.total_force if tr else math.nan)
        self.motor_current.append(rig.servo().current)


def spawn_sim(spec: RigSpec, port: int) -> subprocess.Popen:
    """Start hand-sim for this rig in its own process on udp_multicast ``port``."""
    cmd = [sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(spec.source), "--interface", "udp_multicast", "--port", str(port)]
    if spec.bus.get("channel") and spec.bus.get("interface") == "udp_multicast":
        cmd += ["--channel", str(spec.bus["channel"])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.strip() == "ready":
            return proc
    proc.kill()
    raise HandbusError(f"hand-sim did not start: {proc.stderr.read().strip()[-2000:]}")


async def hold_force(rig: Rig, target_n: float, seconds: float, trace: Trace, t0: list[float]) -> None:
    """Keep each finger at ``target_n`` with the proportional force servo for ``seconds``."""
    gripper = rig.servo()
    steps = max(1, round(seconds / rig.period_s))
    for _ in range(steps):
        fl, fr = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
        if fl and fr:
            grasp = 0.5 * (fl.wrench[2] + fr.wrench[2])
            gripper.command_velocity(FORCE_GAIN_RAD_S_PER_N * (target_n - grasp))
        await rig.step()
        t0[0] += rig.period_s
        trace.add(t0[0], rig)


async def run_demo(spec: RigSpec, *, grasp_force: float, acceleration: float, distance: float, out: Path | None) -> dict:
    rig = await Rig.open(spec)
    trace = Trace()
    clock = [0.0]
    try:
        print(f"bringing up rig '{spec.name}' ({len(spec.nodes)} nodes) ...", flush=True)
        await rig.bring_up()
        gripper, table = rig.servo(), rig.table()
        async with rig.ticking():
            await table.enable(Mode.HOMING)
            await table.home(method=35)
            for name in ("ft_left", "ft_right"):
                await rig.ft(name).tare(100, progress=sys.stderr.isatty())
            for name in ("tactile_left", "tactile_right"):
                await rig.tactile(name).capture_baseline(5, progress=False)
            await gripper.enable(Mode.CYCLIC_SYNC_VELOCITY)
        print("nodes up; F/T boards tared; closing the fingers", flush=True)

        # Close until both fingers feel the object (0.2 N on Fz), at a safe speed.
        for _ in range(round(3.0 / rig.period_s)):
            fl, fr = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
            if fl and fr and min(fl.wrench[2], fr.wrench[2]) > 0.2:
                break
            gripper.command_velocity(APPROACH_RAD_S)
            await rig.step()
            clock[0] += rig.period_s
            trace.add(clock[0], rig)
        else:
            raise HandbusError("the fingers did not touch the object within 3 s")
        contact_t = clock[0]
        await hold_force(rig, grasp_force, 0.5, trace, clock)
        print(f"holding {grasp_force:g} N per finger; moving the table down at {acceleration:g} m/s^2", flush=True)

        async with rig.ticking():
            await table.enable(Mode.PROFILE_POSITION)
        move_start = clock[0]
        move = asyncio.create_task(table.move_down(acceleration, distance))
        while not move.done():
            await hold_force(rig, grasp_force, rig.period_s, trace, clock)
        await move
        move_stop = clock[0]                # the table stands still from here (the shading ends)
        await hold_force(rig, grasp_force, 0.5, trace, clock)
        move_end = clock[0]

        # open the gripper
        for _ in range(round(0.3 / rig.period_s)):
            gripper.command_velocity(-60.0)
            await rig.step()
            clock[0] += rig.period_s
            trace.add(clock[0], rig)
        gripper.command_velocity(0.0)
        await rig.step()
        summary = summarise(trace, contact_t, move_start, move_end, spec)
        summary["counters"] = rig.counters()
    finally:
        await rig.close()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "demo.json").write_text(json.dumps({"summary": summary, "trace": vars(trace)}, default=float, indent=1))
        plot(trace, out / "demo.png", move_start, move_stop, contact_t, grasp_force)
        summary["figure"] = str(out / "demo.png")
    return summary


def _mean(xs):
    xs = [x for x in xs if not math.isnan(x)]
    return sum(xs) / len(xs) if xs else math.nan


def summarise(trace: Trace, contact_t, move_start, move_end, spec: RigSpec) -> dict:
    def window(a, b, series):
        return [v for t, v in zip(trace.t, series) if a <= t < b]
    on_table = (move_start - 0.3, move_start)
    hanging = (move_end - 0.3, move_end)
    weight = _mean(window(*hanging, trace.friction))
    return {
        "contact after [s]": round(contact_t, 3),
        "grasp force F left / right [N]": f"{_mean(window(*hanging, trace.grasp_left)):.3f} / {_mean(window(*hanging, trace.grasp_right)):.3f}",
        "tactile total force left / right [N]": f"{_mean(window(*hanging, trace.tactile_left)):.3f} / {_mean(window(*hanging, trace.tactile_right)):.3f}",
        "friction f on the table (F/T Fx sum) [N]": round(_mean(window(*on_table, trace.friction)), 4),
        "friction f hanging = weight felt [N]": round(weight, 4),
        "mass from the weight felt [kg]": round(weight / GRAVITY, 4),
        "object mass in the emulator [kg]": spec.sim.object_mass,
        "table travel [m]": round(trace.table_z[-1] - trace.table_z[0], 4),
        "peak motor current [A]": round(max(abs(c) for c in trace.motor_current), 4),
    }


def _contact_caption(trace: Trace, contact_t: float, grasp_force: float) -> str:
    """What the spike after contact is, with its measured peak and how long it takes to settle."""
    t = np.asarray(trace.t)
    force = np.maximum(np.asarray(trace.grasp_left), np.asarray(trace.grasp_right))
    after = t >= contact_t
    peak_i = int(np.argmax(np.where(after, force, -np.inf)))
    settled = np.flatnonzero(after & (t > t[peak_i]) & (np.abs(force - grasp_force) < 0.1 * grasp_force))
    settle = f"{t[settled[0]] - contact_t:.2f} s" if settled.size else "the hold"
    return (f"The spike at contact (dashed): the fingers close at {APPROACH_RAD_S:g} rad/s of the motor until "
            f"both F/T boards feel 0.2 N; the motor's momentum presses them on into the object (Kx = 80 N per "
            f"motor rad)\nbefore it stops: {force[peak_i]:.0f} N per finger, {t[peak_i] - contact_t:.3f} s after "
            f"contact. The force loop ({FORCE_GAIN_RAD_S_PER_N:g} rad/s per N) then backs the fingers off to "
            f"{grasp_force:g} N (within 10 % after {settle}).")


def plot(trace: Trace, path: Path, move_start: float, move_stop: float, contact_t: float | None = None,
         grasp_force: float | None = None) -> None:
    """Three panels over rig time; shaded while the table moves (start to standstill), the
    contact marked, and the caption says what the spike there is."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8.6), sharex=True)
    axes[0].plot(trace.t, trace.grasp_left, label="grasp force F left (F/T Fz)")
    axes[0].plot(trace.t, trace.grasp_right, label="grasp force F right (F/T Fz)")
    axes[0].plot(trace.t, trace.tactile_left, ":", label="tactile total force left")
    axes[0].set_ylabel("N"); axes[0].legend(loc="best", fontsize=8)
    axes[1].plot(trace.t, trace.friction, label="friction force f, left + right (F/T Fx) = weight felt")
    axes[1].set_ylabel("N"); axes[1].legend(loc="best", fontsize=8)
    axes[2].plot(trace.t, [z * 1000 for z in trace.table_z], label="table position")
    axes[2].set_ylabel("mm"); axes[2].set_xlabel("rig time [s]"); axes[2].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.axvspan(move_start, move_stop, color="0.9")
        if contact_t is not None:
            ax.axvline(contact_t, color="0.5", lw=0.8, ls="--")
        ax.grid(True, alpha=0.3)
    if contact_t is not None:
        axes[0].annotate("contact ", (contact_t, 0.92), xycoords=("data", "axes fraction"), ha="right",
                         fontsize=8, color="0.3")
    fig.suptitle("hand-demo: reference rig through the drivers (shaded: table moving down)")
    if contact_t is not None and grasp_force is not None:
        caption = textwrap.fill(_contact_caption(trace, contact_t, grasp_force).replace("\n", " "), 150)
        fig.text(0.01, 0.01, caption, fontsize=7.5, color="0.25", va="bottom")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hand-demo", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--rig", default="reference", help="a packaged rig's name or a rig TOML file (default: reference)")
    p.add_argument("--no-spawn", action="store_true", help="do not start hand-sim: use the rig file's bus (or --interface/--channel)")
    p.add_argument("--interface", help="with --no-spawn: python-can interface, overrides the rig file")
    p.add_argument("--channel", help="with --no-spawn: channel, overrides the rig file")
    p.add_argument("--grasp-force", type=float, default=4.0, help="N per finger to hold (default 4.0)")
    p.add_argument("--acceleration", type=float, default=0.3, help="table acceleration downward, m/s^2 (first paper: 0.3 or 2.0)")
    p.add_argument("--distance", type=float, default=0.02, help="table travel down, m (default 0.02)")
    p.add_argument("--out", type=Path, help="write demo.png (the sensors over time) and demo.json here")
    args = p.parse_args(argv)
    proc = None
    try:
        spec = load_rig(args.rig)
        if args.no_spawn:
            spec = spec.with_bus(interface=args.interface, channel=args.channel)
        else:
            port = free_udp_port()
            proc = spawn_sim(spec, port)
            spec = spec.with_bus(interface="udp_multicast", options={"port": port})
            print(f"hand-sim started (pid {proc.pid}, udp_multicast port {port})", flush=True)
        summary = asyncio.run(run_demo(spec, grasp_force=args.grasp_force, acceleration=args.acceleration,
                                       distance=args.distance, out=args.out))
    except HandbusError as exc:
        print(f"hand-demo: {exc}", file=sys.stderr)
        return 2
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
    counters = summary.pop("counters", {})
    print("\nwhat the sensors saw")
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        print(f"  {key:<{width}}  {value}")
    bus, load = counters.get("bus", {}), counters.get("cycle_load", {})
    if bus:
        print(f"  {'frames in / out':<{width}}  {bus.get('frames_in')} / {bus.get('frames_out')}")
    if load:
        print(f"  {'bus bits per control period':<{width}}  {load['bits_per_cycle']:.0f} of {load['capacity_bits_per_cycle']:.0f} "
              f"at {load['period_s'] * 1000:g} ms ({load['load_at_period']:.0%} of the bit rate)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
