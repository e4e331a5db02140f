"""Parameter and input checks shared by the control laws.

Every check raises ValueError naming the parameter, its value and what would be accepted,
so a bad gain in a config file is reported as such and not as a NaN three loops later.
"""

from __future__ import annotations

import math

import numpy as np


def finite(name: str, value: float) -> float:
    """``value`` as a float; ValueError if it is NaN or infinite (or not a number at all)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {number!r}")
    return number


def positive(name: str, value: float, unit: str = "") -> float:
    number = finite(name, value)
    if number <= 0.0:
        raise ValueError(f"{name} must be > 0{' ' + unit if unit else ''}, got {number!r}")
    return number


def non_negative(name: str, value: float, unit: str = "") -> float:
    number = finite(name, value)
    if number < 0.0:
        raise ValueError(f"{name} must be >= 0{' ' + unit if unit else ''}, got {number!r}")
    return number


def in_range(name: str, value: float, low: float, high: float) -> float:
    number = finite(name, value)
    if not low <= number <= high:
        raise ValueError(f"{name} must be within [{low}, {high}], got {number!r}")
    return number


def period(dt: float) -> float:
    """The update's time step: finite and > 0 s."""
    return positive("dt", dt, "s")


def finite_array(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float array, checked finite and (if given) of ``shape``."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from None
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array!r}")
    return array


def array(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Like ``finite_array`` but always a copy, so a law may keep it without aliasing the caller's."""
    return finite_array(name, value, shape).copy()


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
