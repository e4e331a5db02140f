"""The wall-push figure (experiments/wall_push.py): Figs. 9-10 of the third paper, the proposed
modes beside the position-control comparison, and the force step with its fit, the finger's loop
model and the reference run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handbus.controllers.laws.paper3_modes import Mode
from handbus.experiments.wall_push_timeline import STEP_AT_S, Trace, expected_contact_s

# -- the figure -----------------------------------------------------------------------------

_MODE_COLOURS = {int(Mode.POSITION): "#dde8f6", int(Mode.FORCE_CONSTRAINED_POSITION): "#f8ecd4",
                 int(Mode.FORCE): "#e2f2df"}
_MODE_NAMES = {int(Mode.POSITION): "position", int(Mode.FORCE_CONSTRAINED_POSITION): "force-constrained position",
               int(Mode.FORCE): "force"}


def _shade_modes(ax, trace: Trace) -> None:
    t, mode = trace.array("t"), np.asarray(trace.mode)
    start = 0
    for i in range(1, len(mode) + 1):
        if i == len(mode) or mode[i] != mode[start]:
            ax.axvspan(t[start], t[i - 1] + (t[1] - t[0]), color=_MODE_COLOURS[int(mode[start])], lw=0, zorder=0)
            start = i


def plot(proposed: Trace, comparison: Trace, fit: dict, params: dict, period_s: float, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handbus.experiments.figure_layout import save_figure
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(3, 2, figsize=(13.0, 10.5))
    for col, trace in enumerate((proposed, comparison)):
        t = trace.array("t")
        ax = axes[0, col]
        _shade_modes(ax, trace)
        ax.plot(t, 1e3 * trace.array("position_cmd"), "r--", lw=1.3, label="P_cmd (x, CNT)")
        ax.plot(t, 1e3 * trace.array("position"), "b-", lw=1.2, label="P (x, eq. 7)")
        ax.axhline(1e3 * trace.wall_x, color="k", lw=1.0, ls=":", label="wall surface")
        ax.set_ylabel("fingertip position x [mm]")
        ax.legend(loc="upper left", fontsize=8)
        ax = axes[1, col]
        _shade_modes(ax, trace)
        ax.plot(t, trace.array("force"), "b-", lw=1.2, label="F (x, F/T via eq. 6)")
        if col == 0:
            ax.plot(t, trace.array("target"), color="darkorange", lw=1.0, ls="--",
                    label="force target (cross-faded, eqs. 8-12)")
            ax.axhline(params["f_max"], color="gray", lw=0.9, ls=":", label=f"F_max = {params['f_max']:g} N")
        ax.set_ylabel("fingertip force x [N]")
        ax.set_xlabel("time [s]")
        ax.legend(loc="upper left", fontsize=8)
        for a in axes[:2, col]:
            a.set_xlim(0, t[-1] + period_s)
            a.grid(True, alpha=0.3)
    axes[0, 0].set_title("Fig. 9 (a) proposed: position")
    axes[1, 0].set_title(f"Fig. 9 (b) proposed: force (impact at t = {expected_contact_s(params):.3g} s, "
                         f"step at t = {STEP_AT_S:g} s)")
    axes[0, 1].set_title("Fig. 10 (a) position control: position")
    axes[1, 1].set_title("Fig. 10 (b) position control: force (force mode from t = 5.5 s)")

    ax = axes[2, 0]
    t, f = proposed.array("t"), proposed.array("force")
    sel = (t >= STEP_AT_S - 0.05) & (t <= STEP_AT_S + 0.3)
    ax.plot(1e3 * (t[sel] - STEP_AT_S), f[sel], "bo-", ms=3.5, lw=1.0, label=f"F (every {1e3 * period_s:g} ms tick)")
    ax.step(1e3 * (t[sel] - STEP_AT_S), proposed.array("force_cmd")[sel], "r--", where="post", lw=1.2,
            label="F_cmd")
    x = np.linspace(0.0, 300.0, 200)
    tau, jump = fit["time_constant_s"], fit["first_tick_jump_share"]
    size = params["f_step"] - params["f_max"]
    ax.plot(x, params["f_step"] - size * (1 - jump) * np.exp(-x / (1e3 * tau)), color="green", lw=1.2,
            label=f"first-order fit: tau = {1e3 * tau:.1f} ms")
    model = params.get("finger_model")
    if model is not None:
        ax.plot(1e3 * model.times_s, params["f_max"] + size * model.response, color="gray", lw=1.0, ls="-.",
                label=f"finger loop model, no gear friction: tau = {1e3 * model.fit.time_constant_s:.1f} ms")
    reference, reference_fit = params.get("reference"), params.get("reference_fit")
    if reference is not None:
        rt, rf = reference.array("t"), reference.array("force")
        rsel = (rt >= STEP_AT_S - 0.05) & (rt <= STEP_AT_S + 0.3)
        ax.plot(1e3 * (rt[rsel] - STEP_AT_S), rf[rsel], color="purple", lw=1.3,
                label=f"paper's direct bus (reference: {1e3 * reference_fit['period_s']:g} ms, "
                      f"{reference_fit['pad_stiffness_N_per_m'] / 1e3:g} kN/m fingertip): "
                      f"tau = {1e3 * reference_fit['time_constant_s']:.1f} ms")
    if not params.get("presliding_mrad"):      # the Coulomb friction's stall (docs/rig_model.md)
        ax.annotate("stall: the distal joints reverse and stick\n(gear friction 0.08 N m per joint) until\n"
                    "the observer integrates through it", xy=(120, 1.27), xytext=(140, 0.64), fontsize=7.5,
                    arrowprops=dict(arrowstyle="->", lw=0.8))
    ax.set_xlim(-50, 300)
    ax.set_xlabel("time after the step at t = 7.6 s [ms]")
    ax.set_ylabel("fingertip force x [N]")
    ax.set_title("Fig. 9 (c) force step response (paper: tau about 30 ms)")
    ax.set_ylim(params["f_max"] - 0.75 * size, params["f_step"] + 0.5 * size)
    ax.legend(loc="lower right", fontsize=7)
    ax.grid(True, alpha=0.3)

    ax = axes[2, 1]
    ax.axis("off")
    handles = [Patch(color=c, label=f"{_MODE_NAMES[m]} mode") for m, c in _MODE_COLOURS.items()]
    ax.legend(handles=handles, loc="upper left", fontsize=9, title="control mode of the x component")
    ax.text(0.0, 0.55, params["summary"], fontsize=9, family="monospace", va="top", transform=ax.transAxes)
    fig.suptitle(f"wall-push (third paper, Figs. 9-10): the thumb of the emulated three-finger hand\n"
                 f"DOB + robust acceleration control in torque mode (eqs. 1-7), modes of eqs. 8-12, "
                 f"{1e3 * period_s:g} ms loop (what 1 Mbit/s CAN carries)")
    return save_figure(fig, path, dpi=100)      # titles and labels inside the figure
