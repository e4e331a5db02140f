"""Experiment 1: the gripper drive's velocity step against the second paper's eq. 7.

The servo amp runs in cyclic synchronous velocity; after the motor has stood still for a few
cycles the host commands a velocity step, then samples velocity (TPDO1) and position (TPDO2)
on every SYNC. The result is compared with eq. 7 solved in closed form (``eq7.py``).

Alignment: the step goes out in RPDO1 right after the drives have answered SYNC k (sample
k, taken as t = 0). The drive applies RPDOs on reception (transmission type 255) and the
emulator processes frames in bus order, so the command acts over the whole period from
SYNC k to SYNC k+1: sample k+n sits at t = n T of a step that began at t = 0, and eq. 7 is
evaluated there with no extra delay. (A drive that latched RPDOs at the next SYNC would
add one period; that alignment is computed too and reported, as a cross-check.)

Step height: eq. 7 is linear, so the step must stay inside the amp's torque limit: the PI
loop's first output is Kp W = 99.16 J W, which is 5 mN*m at W = 5 rad/s against the drive's
8 mN*m rated torque (a 20 rad/s step would ask 2.5 times the rated torque: the amp
current-limits and the response is a ramp, not eq. 7). The drive's internal-limit bit
(statusword bit 11) is checked to stay clear during the whole step.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handbus.protocol.cia402 import Mode, StatusBit
from handbus.rig_validation import eq7
from handbus.rig_validation.figures import new_figure, save
from handbus.rig_validation.results import Check, ExperimentResult
from handbus.rig_validation.session import emulated_rig

NAME = "plant_response"
#: Velocity step, motor shaft rad/s (inside the linear range, see the module docstring).
STEP = 5.0
#: Motor at rest before the step, s.
REST_S = 0.04
#: Window of the transient check, s; the run continues to RUN_S for the final value.
WINDOW_S = 0.2
RUN_S = 0.4
#: Final value: mean over the last FINAL_S of the run.
FINAL_S = 0.1

#: Max velocity error, fraction of the step. The amp closes its PI loop at the physics rate
#: (0.5 ms substeps, torque held over each): the discrete loop lags the continuous eq. 7 by
#: about half a substep, and eq. 7's initial slope is b1 W = 99.16 W 1/s, so up to
#: 99.16 * 0.25e-3 = 2.5 % of the step is the discretisation; the encoder adds 0.008 %.
VELOCITY_TOLERANCE = 0.03
#: Final value, fraction of the step: PI has no steady-state error; the velocity reads in
#: whole increments/s (1/2546 rad/s = 0.008 % of 5 rad/s).
FINAL_TOLERANCE = 0.005
#: Max position error over the window, fraction of eq. 7's travel at WINDOW_S. Integrating
#: the velocity tolerance would allow 3 %; the position has none of the velocity's
#: transient lag left to integrate once settled, so 1 % is demanded.
POSITION_TOLERANCE = 0.01


@dataclass
class StepTrace:
    t: np.ndarray            # s from the step (sample k at t = 0)
    velocity: np.ndarray     # rad/s, TPDO1
    position: np.ndarray     # rad from the angle at the step, TPDO2
    internal_limit: np.ndarray  # statusword bit 11 per sample


async def measure_step(*, rig_path=None, period_s=None, step: float = STEP) -> tuple[StepTrace, float]:
    """Run the step through the drivers; returns the trace and the SYNC period used."""
    async with emulated_rig(rig_path, period_s=period_s) as session:
        await session.prepare(gripper_mode=Mode.CYCLIC_SYNC_VELOCITY)
        rig, gripper = session.rig, session.rig.servo()
        for _ in range(max(1, round(REST_S / session.period_s))):
            gripper.command_velocity(0.0)
            await rig.step()
        period = session.period_s
        samples = [(gripper.velocity, gripper.position, gripper.statusword)]
        gripper.command_velocity(step)  # sent now: acts from this sample on (module docstring)
        for _ in range(round(RUN_S / period)):
            await rig.step()
            samples.append((gripper.velocity, gripper.position, gripper.statusword))
            gripper.command_velocity(step)  # cyclic mode: a command every cycle, as a host would
    data = np.asarray(samples, dtype=float)
    limit_bit = (data[:, 2].astype(np.int64) >> int(StatusBit.INTERNAL_LIMIT)) & 1
    t = np.arange(len(data)) * period
    return StepTrace(t, data[:, 0], data[:, 1] - data[0, 1], limit_bit.astype(bool)), period


def evaluate(trace: StepTrace, period: float, step: float = STEP) -> tuple[list[Check], dict]:
    omega, theta = eq7.step_response(trace.t, step)
    omega_late, theta_late = eq7.step_response(trace.t - period, step)
    window = trace.t <= WINDOW_S + 1e-12
    velocity_error = np.abs(trace.velocity - omega)[window]
    late_error = np.abs(trace.velocity - omega_late)[window]
    travel = float(theta[window][-1])
    position_error = np.abs(trace.position - theta)[window]
    final = float(np.mean(trace.velocity[trace.t >= trace.t[-1] - FINAL_S + 1e-12]))
    worst = int(np.argmax(velocity_error))
    checks = [
        Check.at_most("no current/torque limit during the step (statusword bit 11)",
                      float(np.count_nonzero(trace.internal_limit)), 0, "samples",
                      why="eq. 7 is linear: a current-limited drive would not follow it"),
        Check.at_most(f"max |velocity - eq. 7| over the first {WINDOW_S:g} s",
                      100.0 * velocity_error.max() / step, 100.0 * VELOCITY_TOLERANCE, "% of step",
                      why="PI loop at the 0.5 ms physics rate: ~half a substep behind eq. 7 "
                          "(99.16/s * 0.25 ms = 2.5 %)"),
        Check.at_most(f"max |position - eq. 7| over the first {WINDOW_S:g} s",
                      100.0 * position_error.max() / travel, 100.0 * POSITION_TOLERANCE, "% of travel",
                      why="the velocity's transient lag integrated, settled"),
        Check.at_most("final velocity error (mean of the last 0.1 s)",
                      100.0 * abs(final - step) / step, 100.0 * FINAL_TOLERANCE, "% of step",
                      why="PI: no steady-state error; encoder 0.008 %"),
    ]
    numbers = {
        "step_rad_s": step,
        "sync_period_s": period,
        "max_velocity_error_rad_s": float(velocity_error.max()),
        "max_velocity_error_at_s": float(trace.t[window][worst]),
        "max_velocity_error_one_period_late_model_rad_s": float(late_error.max()),
        "max_position_error_rad": float(position_error.max()),
        "travel_at_window_end_rad": travel,
        "final_velocity_rad_s": final,
    }
    return checks, numbers


def plot(trace: StepTrace, step: float, directory: Path) -> Path:
    omega, theta = eq7.step_response(trace.t, step)
    ms = trace.t * 1000.0
    fig, (ax_v, ax_p, ax_e) = new_figure(3, 1, size=(9.0, 8.5), sharex=True)
    ax_v.plot(ms, omega, "-", color="0.6", lw=3, label="eq. 7 (second paper), closed form")
    ax_v.plot(ms, trace.velocity, ".", ms=3, color="C0", label="measured: TPDO1 velocity actual, each SYNC")
    ax_v.axhline(step, color="k", lw=0.8, ls=":", label=f"command step 0 -> {step:g} rad/s at t = 0")
    ax_v.set_ylabel("motor velocity [rad/s]")
    ax_v.legend(loc="lower right", fontsize=8)
    ax_p.plot(ms, theta, "-", color="0.6", lw=3, label="eq. 7")
    ax_p.plot(ms, trace.position, ".", ms=3, color="C1", label="measured: TPDO2 position actual")
    ax_p.set_ylabel("motor angle from step [rad]")
    ax_p.legend(loc="upper left", fontsize=8)
    ax_e.plot(ms, 100.0 * (trace.velocity - omega) / step, "-", color="C0", label="velocity error, % of step")
    travel = float(theta[trace.t <= WINDOW_S + 1e-12][-1])
    ax_e.plot(ms, 100.0 * (trace.position - theta) / travel, "-", color="C1",
              label=f"position error, % of eq. 7 travel at {WINDOW_S:g} s")
    for sign in (1, -1):
        ax_e.axhline(sign * 100 * VELOCITY_TOLERANCE, color="C0", ls="--", lw=0.8,
                     label=f"velocity tolerance ±{100 * VELOCITY_TOLERANCE:g} %" if sign > 0 else None)
        ax_e.axhline(sign * 100 * POSITION_TOLERANCE, color="C1", ls="--", lw=0.8,
                     label=f"position tolerance ±{100 * POSITION_TOLERANCE:g} %" if sign > 0 else None)
    ax_e.axvspan(0, WINDOW_S * 1000, color="0.93", zorder=0, label=f"checked window (first {WINDOW_S:g} s)")
    ax_e.set_ylabel("measured - eq. 7 [%]")
    ax_e.set_xlabel("time from the step [ms] (SYNC period %g ms)" % ((trace.t[1] - trace.t[0]) * 1000))
    ax_e.legend(loc="upper right", fontsize=8)
    fig.suptitle("Gripper drive in cyclic synchronous velocity vs the second paper's eq. 7\n"
                 "Theta_m/Omega_r = (99.16 s + 11919.6) / (s (s^2 + 218.36 s + 11919.6)); through the drivers over CAN")
    return save(fig, directory, f"{NAME}.png")


def run(out_dir: Path | str, *, rig_path=None, period_s: float | None = None) -> ExperimentResult:
    """Experiment 1, end to end: measure, check, draw ``out_dir/plant_response.png``."""
    trace, period = asyncio.run(measure_step(rig_path=rig_path, period_s=period_s))
    checks, numbers = evaluate(trace, period)
    result = ExperimentResult(NAME, "Velocity step of servo amp + motor + harmonic drive vs eq. 7",
                              checks=checks, numbers=numbers)
    result.notes.append(
        "alignment: the step's RPDO1 follows the answer to SYNC k and is applied on reception, "
        "so eq. 7 starts at sample k; a model one period later would be off by "
        f"{numbers['max_velocity_error_one_period_late_model_rad_s']:.3f} rad/s "
        f"instead of {numbers['max_velocity_error_rad_s']:.3f} rad/s")
    result.figures.append(plot(trace, STEP, Path(out_dir)))
    return result
