"""Third paper (Adaptive Grasping by Multi Fingered Hand ...): parameter checks for its laws.

Every check raises ValueError naming the parameter, the value and what is accepted, so a
bad gain in a config file is reported as such and not as a NaN a thousand ticks later.
"""

from __future__ import annotations

import math

import numpy as np


def finite(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {number!r}")
    return number


def positive(name: str, value, unit: str = "") -> float:
    number = finite(name, value)
    if number <= 0.0:
        raise ValueError(f"{name} must be > 0{' ' + unit if unit else ''}, got {number!r}")
    return number


def non_negative(name: str, value, unit: str = "") -> float:
    number = finite(name, value)
    if number < 0.0:
        raise ValueError(f"{name} must be >= 0{' ' + unit if unit else ''}, got {number!r}")
    return number


def period(dt) -> float:
    """An update's time step: finite and > 0 s."""
    return positive("dt", dt, "s")


def array(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a finite float array (a copy), of ``shape`` if given."""
    try:
        out = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from None
    if shape is not None and out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {out!r}")
    return out


def per_axis(name: str, value, n: int, *, minimum: float | None = None,
             strict: bool = False, unit: str = "") -> np.ndarray:
    """A scalar broadcast to ``n`` axes, or an array of length ``n``; each element checked
    finite and, when ``minimum`` is given, >= minimum (> with ``strict``)."""
    out = np.broadcast_to(array(name, value), (n,)).copy() if np.ndim(value) == 0 \
        else array(name, value, (n,))
    if minimum is not None:
        bad = out <= minimum if strict else out < minimum
        if np.any(bad):
            op = ">" if strict else ">="
            raise ValueError(f"{name} must be {op} {minimum}{' ' + unit if unit else ''} "
                             f"for every axis, got {out.tolist()}")
    return out
