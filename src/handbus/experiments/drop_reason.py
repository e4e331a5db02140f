"""Why a controller dropped an object in `handctl compare`: the table said DROP but not why.

From the trace (the emulator's world, the controller's own reference), the first of these
that fits, in this order (the later ones are what is left when the earlier ones do not):

- ``lost contact``: the grasp force fell to (almost) nothing while the object was still
  carried, or the object left the pads: the fingers let go, or opened;
- ``force limit``: the controller's reference sat at its ceiling (within 1 %) for at least
  ``SATURATED_S`` while the object slid: it asked for all it could and that was too little;
- ``too little force``: the grasp force never reached the minimum (m g + added weight) /
  (2 mu) after the table started: the controller did not squeeze enough and never saw why;
- ``slip``: it squeezed beyond the minimum, but too late or not for long enough, and the
  object slid out (the slip distance says how far).
"""

from __future__ import annotations

import numpy as np

from handbus.experiments.grasp_scenario import CaseTrace

#: A grasp force per finger below this (N) is no grasp: the F/T noise of the mean Fz is ~5 mN.
NO_CONTACT_N = 0.05
#: How long the reference must sit at its ceiling to count as saturated (s).
SATURATED_S = 0.05


def drop_reason(trace: CaseTrace, metrics: dict) -> str | None:
    """A short reason (``"lost contact: ..."``) for a dropped object; None if it was held."""
    if not metrics["dropped"]:
        return None
    t, force, reference, slip = (trace.array(n) for n in ("t", "force", "reference", "slip"))
    after = t >= 0.0
    f_min = metrics["min_force_N"]
    slid = f"slid {metrics['slip_mm']:.1f} mm"
    if not trace.end_between_pads:
        return f"lost contact: the object left the pads ({slid})"
    carried = after & (slip < slip[after].max() * 0.5) if slip[after].size else after
    weak = after & (force < NO_CONTACT_N)
    if weak.any() and carried[np.argmax(weak)]:
        return f"lost contact: the grasp force fell to {force[weak][0]:.2f} N at t = {t[weak][0]:.2f} s ({slid})"
    if reference.size == t.size and reference.size:
        ceiling = float(np.max(reference[after]))
        at_ceiling = after & (reference >= 0.99 * ceiling) & (np.gradient(slip, t) > 0)
        period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        if ceiling > 0 and at_ceiling.sum() * period >= SATURATED_S:
            return f"force limit: the reference stayed at its ceiling {ceiling:.2f} N while the object slid ({slid})"
    peak = metrics["peak_force_N"]
    if peak < f_min:
        return f"too little force: peak {peak:.2f} N < F_min {f_min:.2f} N ({slid})"
    return f"slip: peak {peak:.2f} N = {peak / f_min:.2f} x F_min came too late or did not last ({slid})"


def short(reason: str | None) -> str:
    """The reason's name only, for a table cell: "lost contact", "force limit", ..."""
    return "" if reason is None else reason.split(":", 1)[0]
