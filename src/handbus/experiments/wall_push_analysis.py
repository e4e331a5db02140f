"""What the wall-push experiment (experiments/wall_push.py) measures on a trace: the first
contact, the force step's fit and ringing, the jumps at the mode switches, and the finger's
sampled loop without gear friction (finger_step_model) the measured step is compared with.

The runs and their Trace are in wall_push_timeline; the checks built on these in wall_push.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handbus.controllers.catalog.paper3_force_position import (COMPONENTS, DOB_DISCRETISATION, NORMAL,
                                                               START_POSTURE, FingerSetup, Gains)
from handbus.controllers.laws.paper3_disturbance_observer import observer_gain
from handbus.controllers.laws.paper3_modes import PAPER_K_PF_UNIT
from handbus.controllers.laws.paper3_stability import loop_poles
from handbus.experiments.wall_push_timeline import CONTACT_FORCE_N, END_S, STEP_AT_S, Trace

#: Fit window of the force step (s after the step).
STEP_FIT_S = 0.3
#: Mode switches "without jumps": per-tick change limits within SWITCH_WINDOW_S of a switch.
SWITCH_WINDOW_S = 0.2
MAX_FORCE_JUMP_N = 0.05
MAX_POSITION_JUMP_M = 0.2e-3
#: The paper's force step time constant (Fig. 9c) and the band accepted for the measured step
#: around it: 20-50 ms. What sets the measured 45 ms (finger_step_model, and runs of this
#: experiment with the emulator changed, docs/rig_model.md "What sets the force step"):
#: - not the loop period: the finger's sampled loop without gear friction steps in 27.6 ms at
#:   9 ms and 28.5 ms at the paper's 0.25 ms, and the emulated run at a 1 ms period (bus
#:   budget bypassed) measures 44.9 ms against 45.1 ms at 9 ms;
#: - not the wall: the plate is rigid (the fingertip point moves 0.5008 mm per N of force, the
#:   layer's 0.5000: the pad-wall contact gives under 0.001 mm per N), as the paper's metal
#:   plate; with friction on the wall (mu 0.8, frictionless here) the step measured 44 ms;
#: - g_dis moves it little (120 / 160 rad/s: 50 / 40 ms), the observer map "lowpass" 80 ms;
#: - the Table I gear friction does: with it off the emulated step takes 28 ms (ringing, no
#:   friction damps the position loops then). The normal push through eq. 5 (J^T) also tilts the
#:   pad (103 rad/s^2 against 9 m/s^2 per N); holding the tilt (its position loop, or the flat
#:   pad rocking back onto the wall) turns flex 3 back against its 0.08 N m (3.7 N of fingertip
#:   force when it reverses) and the force stalls until the observer has integrated through.
#:   The joints must move because the fingertip layer is soft (2000 N/m: 0.5 mm per N), which
#:   the 9 ms loop needs (the finger's loop is unstable from about 4000 N/m, finger_step_model).
#: So 20-50 ms is the honest band for the measured step on this finger with Table I's friction,
#: and the check also asks the frictionless loop model for the paper's 30 ms within +-30 %
#: (the spread of the paper's own g_dis range: 120-160 rad/s give 31-26 ms in that model).
PAPER_TIME_CONSTANT_S = 0.030
TIME_CONSTANT_BAND = (2.0 / 3.0, 5.0 / 3.0)
MODEL_TIME_CONSTANT_BAND = (0.7, 1.3)
#: Ringing after the step: the force's spread from where it first reaches RISE_SHARE of the step
#: to STEP_FIT_S after it, and its RMS about the command over RINGING_WINDOW_S after the step.
RISE_SHARE = 0.9
RINGING_WINDOW_S = (0.1, 0.3)


# -- evaluation -----------------------------------------------------------------------------

def _window(trace: Trace, a: float, b: float) -> np.ndarray:
    t = trace.array("t")
    return (t >= a - 1e-9) & (t < b - 1e-9)


def first_contact(trace: Trace) -> float:
    t, f = trace.array("t"), trace.array("force")
    idx = np.flatnonzero(f > CONTACT_FORCE_N)
    return float(t[idx[0]]) if idx.size else math.nan


@dataclass(frozen=True)
class StepFit:
    time_constant_s: float     # first-order fit F0 + (F1 - F0)(1 - j e^{-t/tau}) ... see fit_step
    jump: float                # share of the step reached in the first tick (the fit's j: 1 - j)
    t63_s: float               # first time the force passes 63.2 % of the step (interpolated)
    overshoot: float           # beyond the target, share of the step
    rms_residual_n: float


def fit_step(trace: Trace, at: float, before: float, after: float) -> StepFit:
    """Fit F(t) = after - (after - before) * c * exp(-t / tau) to the STEP_FIT_S after the
    step (t from the step; c < 1 allows the immediate jump a force loop has on a stiff
    contact, paper3_modes). scipy's curve_fit, started at the paper's 30 ms."""
    from scipy.optimize import curve_fit

    t, f = trace.array("t"), trace.array("force")
    sel = (t > at + 1e-9) & (t <= at + STEP_FIT_S + 1e-9)
    ts, fs = t[sel] - at, f[sel]
    size = after - before

    def model(x, tau, c):
        return after - size * c * np.exp(-x / tau)

    (tau, c), _ = curve_fit(model, ts, fs, p0=(PAPER_TIME_CONSTANT_S, 1.0), bounds=((1e-4, 0.0), (1.0, 2.0)))
    progress = np.concatenate([[0.0], (fs - before) / size])
    times = np.concatenate([[0.0], ts])
    above = np.flatnonzero(progress >= 1.0 - math.exp(-1.0))
    if above.size:
        i = above[0]
        x0, x1, y0, y1 = times[i - 1], times[i], progress[i - 1], progress[i]
        t63 = float(x0 + (1.0 - math.exp(-1.0) - y0) * (x1 - x0) / (y1 - y0)) if y1 != y0 else float(x1)
    else:
        t63 = math.nan
    residual = float(np.sqrt(np.mean((model(ts, tau, c) - fs) ** 2)))
    return StepFit(float(tau), float(1.0 - c), t63, max(0.0, float(np.max(progress)) - 1.0), residual)


def predicted_time_constants(setup: FingerSetup, gains: Gains, period_s: float) -> list[float]:
    """The slowest force-mode pole of paper3_stability's one-axis loop on the fingertip layer
    (s), for the normal's mass with the other components free and held."""
    out = []
    for mass in setup.checked_masses():
        case = loop_poles(mass=mass, nominal_mass=mass, g_dis=gains.g_dis, period=period_s,
                          kappa=gains.k_pf * PAPER_K_PF_UNIT, k_pp=gains.k_pp, k_vp=gains.k_vp, mode="force",
                          env_stiffness=setup.pad_stiffness, env_damping=setup.pad_damping, delay_samples=0,
                          dob_discretisation=DOB_DISCRETISATION)
        s = np.log(case.poles.astype(complex)) / period_s
        out.append(float(1.0 / np.min(-s.real)))
    return out


@dataclass(frozen=True)
class FingerStepModel:
    """The force step of the whole finger's sampled loop without gear friction (finger_step_model)."""

    fit: StepFit
    spectral_radius: float
    period_s: float
    times_s: np.ndarray          # after the step, the run's tick grid
    response: np.ndarray         # share of the step at those times


def finger_step_model(setup: FingerSetup, gains: Gains, period_s: float, *, q=START_POSTURE,
                      pad_stiffness: float | None = None) -> FingerStepModel:
    """The force step as run here, on the whole finger, linearised and without gear friction.

    Unlike the one-axis loop of paper3_stability (a single mass: its two cases bracket the
    finger at 16 and 76 ms), this is the four joints: each joint the nominal inertia J_n the
    observer assumes (MuJoCo's mass matrix at the start posture has it on the diagonal within
    7 %; with the full matrix instead the fitted step differs by 0.1 ms), the fingertip layer
    (``pad_stiffness``, the finger's damping) between the fingertip point and the rigid wall
    along CNT x (a point contact: no moment about the fingertip point; the flat pad rocks on
    its edges), integrated exactly over the period with the torque held. The controller as
    FingerForcePosition runs it at ``q``: eqs. 6-7 (linearised: P = J_s q), the normal in
    force mode (eq. 8), y, z and the tilt in position mode (eqs. 9-10, K_VP per component),
    eq. 5, the observer of eqs. 2-4 with DOB_DISCRETISATION, lock-step (the command acts over
    the period after the reading).
    The unit step's response is fitted as the run's (fit_step).

    What it shows (docs/rig_model.md): at 9 ms this loop steps in about 28 ms, as at the
    paper's 0.25 ms; the period is not what slows the emulated step, the gear friction is."""
    from scipy.linalg import expm

    q = np.asarray(q, dtype=float)
    k = setup.pad_stiffness if pad_stiffness is None else float(pad_stiffness)
    c = setup.pad_damping
    cnt = setup.contact_frame(q)
    rotate = np.zeros((6, 6))
    rotate[:3, :3] = rotate[3:, 3:] = cnt.T
    jac = (rotate @ setup.kinematics().jacobian(q))[list(COMPONENTS)]
    normal = jac[NORMAL]
    inertia = setup.nominal_inertia
    n = inertia.size
    k_vp = np.array(gains.k_vp_axes(setup.task_inertia(q)))
    kappa = gains.k_pf * PAPER_K_PF_UNIT
    b = float(observer_gain(gains.g_dis, period_s, DOB_DISCRETISATION))
    # plant J_n q'' = tau - J_x^T (k x + c x'), x = J_x q; the torque held over the period
    a = np.zeros((3 * n, 3 * n))
    a[:n, n:2 * n] = np.eye(n)
    a[n:2 * n, :n] = -np.outer(normal, normal) * k / inertia[:, None]
    a[n:2 * n, n:2 * n] = -np.outer(normal, normal) * c / inertia[:, None]
    a[n:2 * n, 2 * n:] = np.diag(1.0 / inertia)
    exp = expm(a * period_s)
    phi, gamma = exp[:2 * n, :2 * n], exp[:2 * n, 2 * n:]

    def tick(state: np.ndarray, force_cmd: float) -> tuple[np.ndarray, float]:
        # state: q, q', q' of the tick before, the observer's estimate, the torque last issued
        qs, qd, qd_prev, estimate, issued = np.split(state, 5)
        p, pd = jac @ qs, jac @ qd
        force = k * p[NORMAL] + c * pd[NORMAL]
        target = k_vp * (gains.k_pp * -p - pd)                       # eqs. 10, 12 (P_cmd = 0)
        target[NORMAL] = force_cmd                                    # eq. 8
        measured = np.zeros(len(COMPONENTS))
        measured[NORMAL] = force
        a_ref = jac.T @ (kappa * (target - measured)) / inertia       # eq. 5
        estimate = (1.0 - b) * estimate + b * (issued - inertia * (qd - qd_prev) / period_s)
        torque = inertia * a_ref + estimate
        moved = phi @ np.concatenate([qs, qd]) + gamma @ torque
        return np.concatenate([moved[:n], moved[n:], qd, estimate, torque]), force

    size = 5 * n
    matrix = np.column_stack([tick(unit, 0.0)[0] for unit in np.eye(size)])
    radius = float(np.max(np.abs(np.linalg.eigvals(matrix))))
    # the response on the run's tick grid: the first tick at or after the step issues the command
    first = math.ceil(STEP_AT_S / period_s - 1e-9) * period_s
    ticks = int(math.ceil((STEP_AT_S + STEP_FIT_S - first) / period_s)) + 1
    trace = Trace("finger model")
    state = np.zeros(size)
    for i in range(-3, ticks):
        force = 0.0
        if i >= 0:
            state, force = tick(state, 1.0)
        trace.t.append(first + i * period_s)
        trace.force.append(force)
    times = trace.array("t") - STEP_AT_S
    return FingerStepModel(fit_step(trace, STEP_AT_S, 0.0, 1.0), radius, period_s, times, trace.array("force"))


def step_ringing(trace: Trace, at: float, before: float, after: float) -> dict:
    """How much the force rings after the step (N): its least and largest value from the first
    tick at RISE_SHARE of the step to STEP_FIT_S after it, the RMS about ``after`` over
    RINGING_WINDOW_S, and the peak-to-peak of the settled force (1 s after the step to END_S,
    the stick-slip ripple)."""
    t, f = trace.array("t"), trace.array("force")
    after_step = (t > at + 1e-9) & (t <= at + STEP_FIT_S + 1e-9)
    risen = np.flatnonzero(after_step & (f >= before + RISE_SHARE * (after - before)))
    spread = f[risen[0]:np.flatnonzero(after_step)[-1] + 1] if risen.size else np.array([math.nan])
    late = f[_window(trace, at + RINGING_WINDOW_S[0], at + RINGING_WINDOW_S[1])]
    settled = f[_window(trace, at + 1.0, END_S)]
    return {"min_after_rise_N": float(np.min(spread)), "max_after_rise_N": float(np.max(spread)),
            "rms_about_command_N": float(np.sqrt(np.mean((late - after) ** 2))),
            "rms_window_s": list(RINGING_WINDOW_S),
            "settled_peak_to_peak_N": float(np.ptp(settled)),
            "contact_lost_ticks": contact_lost_ticks(trace)}


def contact_lost_ticks(trace: Trace) -> int:
    """Ticks from 0.2 s after the first contact to the end at which the world's pad-wall force
    is below CONTACT_FORCE_N: the pad bouncing off the wall (it is pressed throughout)."""
    t, truth = trace.array("t"), trace.array("force_true")
    contact = first_contact(trace)
    if not math.isfinite(contact):
        return 0
    return int(np.count_nonzero((t >= contact + 0.2) & (truth < CONTACT_FORCE_N)))


def max_tick_change(trace: Trace, name: str, at: float) -> float:
    sel = _window(trace, at - SWITCH_WINDOW_S, at + SWITCH_WINDOW_S)
    values = trace.array(name)[sel]
    return float(np.max(np.abs(np.diff(values)))) if values.size > 1 else math.nan
