"""The handover figure (experiments/handover.py; second paper, Fig. 7): grasp and friction
forces of the robot and the receiver, their ratios against mu, dV (eq. 6) and the object's
height, from the receiver's touch on.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from handbus.experiments.handover import Trace


def plot(trace: Trace, params: dict, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handbus.experiments.figure_layout import save_figure
    from handbus.experiments.handover import DV_WINDOW_S, GRAVITY, RATIO_MIN_FORCE, dv

    a = trace.arrays()
    t = a["t"]
    mu, mu4 = params["mu"], trace.receiver_mu
    show = t >= trace.armed_at
    t = t[show]
    a = {k: v[show] for k, v in a.items()}
    fig, ax = plt.subplots(5, 1, figsize=(9.0, 12.5), sharex=True,
                           gridspec_kw={"height_ratios": [2.0, 1.5, 1.1, 1.1, 0.9]})
    ax[0].plot(t, a["reference"], color="0.55", lw=0.9, label="eq. 9 reference, F2/mu -+ alpha")
    ax[0].plot(t, a["grasp"], color="C0", lw=1.6, label="N2 robot grasp force (F/T Fz)")
    ax[0].plot(t, a["receiver_grasp"], color="C3", lw=1.6, label="N4 receiver grasp force (world)")
    ax[0].set_ylabel("grasp force per finger [N]")
    ax[1].plot(t, a["friction"], color="C0", lw=1.4, ls="--", label="F2 robot friction force (F/T Fx)")
    ax[1].plot(t, a["receiver_load"], color="C3", lw=1.4, ls="--", label="F4 receiver friction force (world)")
    ax[1].plot(t, a["receiver_lift_cmd"] / 2, color="C3", lw=0.9, ls=":",
               label="receiver's deliberate lift / 2 (what the robot feels first)")
    ax[1].axhline(params["mass"] * GRAVITY / 2, color="k", ls=":", lw=0.8, label="m g / 2")
    ax[1].set_ylabel("friction force per finger [N]")
    r2 = np.where(a["grasp"] > RATIO_MIN_FORCE, a["friction"] / np.maximum(a["grasp"], RATIO_MIN_FORCE), np.nan)
    r4 = np.where(a["receiver_grasp"] > RATIO_MIN_FORCE,
                  a["receiver_load"] / np.maximum(a["receiver_grasp"], RATIO_MIN_FORCE), np.nan)
    ax[2].plot(t, r2, color="C0", lw=1.2, label="F2/N2 robot")
    ax[2].plot(t, r4, color="C3", lw=1.2, label="F4/N4 receiver")
    ax[2].axhline(mu, color="C0", ls=":", lw=0.9, label=f"mu = {mu:g} (robot)")
    ax[2].axhline(mu4, color="C3", ls=":", lw=0.9, label=f"mu = {mu4:g} (receiver)")
    ax[2].set_ylim(-0.02, 1.25 * max(mu, mu4))
    ax[2].set_ylabel("F/N")
    ax[3].plot(t, dv(t, a["friction"], a["grasp"], mu), color="C0", lw=1.0, label="dV2 robot")
    ax[3].plot(t, dv(t, a["receiver_load"], a["receiver_grasp"], mu4), color="C3", lw=1.0, label="dV4 receiver")
    ax[3].axhline(0.0, color="k", lw=0.5)
    ax[3].set_ylabel(f"dV = dF - mu dN\n(eq. 6, {1e3 * DV_WINDOW_S:g} ms) [N]")
    ax[4].plot(t, 1e3 * (a["object_z"] - trace.z_before), color="C2", lw=1.4,
               label="object height from before the hand-over (world)")
    ax[4].set_ylabel("object height [mm]")
    ax[4].set_ylim(min(-1.0, ax[4].get_ylim()[0]), max(1.0, ax[4].get_ylim()[1]))
    ax[4].set_xlabel("time from the receiver's touch [s]")
    events = [(0.0, "touch"), (trace.detected_at, "felt"), (trace.released_at, "eq. 9 N = 0"),
              (trace.opened_at, "opened")]
    for axis, legend_at in zip(ax, ("center right", "center left", "lower right", "lower right", "upper right")):
        for when, label in events:
            if math.isfinite(when):
                axis.axvline(when, color="0.6", lw=0.8, ls="--", zorder=0)
        axis.grid(True, alpha=0.3)
        axis.legend(loc=legend_at, fontsize=8, framealpha=0.9)
    top = 1.22 * float(np.nanmax(np.concatenate([a["grasp"], a["receiver_grasp"]])))
    ax[0].set_ylim(-0.1, top)
    for i, (when, label) in enumerate(events):         # staggered, so close events stay legible
        if math.isfinite(when):
            ax[0].text(when, (0.985 - 0.055 * (i % 2)) * top, f" {label}", va="top", ha="left", fontsize=8, color="0.25",
                       bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.5, "alpha": 0.8})
    ax[0].set_title(f"handover (second paper, Fig. 7): robot hand to a receiver on the emulated rig\n"
                    f"m = {params['mass']:g} kg, mu = {mu:g}, alpha = {params['alpha']:g} N, receiver mu = {mu4:g}, "
                    f"contact threshold {params['contact_threshold']:g} N", fontsize=10)
    return save_figure(fig, path, dpi=110)      # titles and labels inside the figure
