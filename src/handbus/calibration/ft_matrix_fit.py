"""Fitting the 6 x 6 calibration matrix by least squares from known loads.

The sensor model (docs/calibration.md): ``wrench = C @ gauge`` with ``gauge`` the six
amplifier outputs minus their zero-load outputs, divided by the gains (V). With K known
loads W (K x 6) and the gauge signals S (K x 6) measured under them, each row of C is an
independent linear least-squares problem ``W[:, a] = S @ C[a]``, solved together as
``C.T = lstsq(S, W)``.

What makes a fit possible is the loads: the six columns of S are only independent if the
loads span all six axes. ``check_load_set`` looks at the loads before anything is applied
(scaled by the rated loads, so newtons and newton-metres compare): a set of rank r < 6
leaves 6 - r directions of the wrench unexcited, and the message says which axes those are
(an axis never loaded, or axes only ever loaded in a fixed ratio, e.g. a weight always hung
on the same lever) and how many more loads are needed. Fewer than 7 loads fit exactly and
leave nothing to judge the fit by, so at least ``MIN_LOADS`` are asked for.

Reported per axis: the RMS and largest residual of the fitted model over the loads (N,
N*m, and % of the rated load), and the condition number of the column-scaled S, the
sensitivity of the fitted matrix to measurement noise (1 is ideal; above ``MAX_CONDITION``
the fit is refused). The fitted matrix must also pass handbus.ft_calibration's own
condition check (1e6) to become a file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handbus.ft_calibration import AXES

#: 6 unknowns per row plus at least one degree of freedom for the residuals.
MIN_LOADS = 7
#: Singular values of the rated-scaled load set below this fraction of the largest: unexcited.
RANK_TOLERANCE = 0.02
#: Above this the measured signals are too close to dependent to trust the fit.
MAX_CONDITION = 1e3


class DegenerateLoads(ValueError):
    """The load set cannot determine the matrix; the message says what to add."""


@dataclass(frozen=True)
class FitResult:
    matrix: np.ndarray             # (6, 6), rows Fx..Mz, columns gauge 0..5, N/V and N*m/V
    residual_rms: np.ndarray       # (6,) per axis, N / N*m
    residual_max: np.ndarray       # (6,) per axis, largest |residual|
    condition: float               # of the column-scaled signal matrix
    loads: int
    dof: int                       # loads - 6: degrees of freedom per row


def check_load_set(wrenches: np.ndarray, rated) -> None:
    """DegenerateLoads unless the loads (K x 6, sensor frame) can determine the matrix."""
    W = np.asarray(wrenches, dtype=float).reshape(-1, 6)
    loads = W[np.any(W != 0.0, axis=1)] / np.asarray(rated, dtype=float)   # rated-scaled
    n = len(loads)
    never = [i for i in range(6) if n == 0 or np.all(loads[:, i] == 0.0)]
    used = [i for i in range(6) if i not in never]
    problems = []
    mentioned = [AXES[i] for i in never]
    if never:
        problems.append(f"{', '.join(AXES[i] for i in never)} {'is' if len(never) == 1 else 'are'} never loaded")
    rank = 0
    if used:
        # among the loaded axes, a null direction of the load set is a fixed ratio they share
        _, sv, vt = np.linalg.svd(loads[:, used], full_matrices=True)
        rank = int(np.sum(sv > RANK_TOLERANCE * sv[0]))
        for v in vt[rank:]:
            tied = [AXES[used[j]] for j in np.argsort(-np.abs(v)) if abs(v[j]) > 0.2]
            problems.append(f"{' and '.join(tied)} are only ever loaded together, in one fixed ratio")
            mentioned += [a for a in tied if a not in mentioned]
    if rank < 6:
        more = max(6 - rank, MIN_LOADS - n)
        raise DegenerateLoads(
            f"the {n} load(s) excite only {rank} of the 6 independent directions of the wrench: "
            f"{'; '.join(problems)}. Add at least {more} more load(s) loading {', '.join(mentioned)} each on "
            f"its own; each axis at + and - about half its rated load is a good set (the default plan, "
            f"without --load)")
    if n < MIN_LOADS:
        raise DegenerateLoads(
            f"{n} load(s) span all six axes but fit the 6 x 6 matrix exactly, leaving no residual to judge "
            f"it by: add at least {MIN_LOADS - n} more load(s) (at least {MIN_LOADS} in all)")


def fit_matrix(signals: np.ndarray, wrenches: np.ndarray, rated) -> FitResult:
    """Least-squares calibration matrix from gauge signals S (K x 6, V) under wrenches W."""
    S = np.asarray(signals, dtype=float).reshape(-1, 6)
    W = np.asarray(wrenches, dtype=float).reshape(-1, 6)
    if S.shape != W.shape:
        raise ValueError(f"need one signal row per load: {S.shape[0]} signals for {W.shape[0]} loads")
    check_load_set(W, rated)
    norms = np.linalg.norm(S, axis=0)
    dead = [str(i) for i in range(6) if norms[i] == 0.0]
    if dead:
        raise DegenerateLoads(f"gauge channel(s) {', '.join(dead)} never changed under any load: the sensor "
                              f"cannot be calibrated until they respond (check the gauges)")
    condition = float(np.linalg.cond(S / norms))
    if not np.isfinite(condition) or condition > MAX_CONDITION:
        raise DegenerateLoads(f"the measured gauge signals are nearly dependent (condition number {condition:.3g} "
                              f"> {MAX_CONDITION:g}): a gauge follows another, or the loads did not reach the sensor")
    ct, *_ = np.linalg.lstsq(S, W, rcond=None)
    C = ct.T
    residual = W - S @ ct
    return FitResult(matrix=C, residual_rms=np.sqrt(np.mean(residual**2, axis=0)),
                     residual_max=np.abs(residual).max(axis=0), condition=condition,
                     loads=len(W), dof=len(W) - 6)
