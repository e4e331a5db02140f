"""Checks of numeric parameters, shared by the runtime modules: a bad number is refused with
ValueError naming the parameter, its unit and the value, before anything runs."""

from __future__ import annotations

import math


def finite(value: object, name: str, unit: str = "") -> float:
    unit_text = f" ({unit})" if unit else ""
    # bool is an int: True would silently become 1.0 s.
    if isinstance(value, bool):
        raise ValueError(f"{name}{unit_text} must be a number, got {value!r}")
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name}{unit_text} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name}{unit_text} must be finite, got {value!r}")
    return number


def positive(value: object, name: str, unit: str = "") -> float:
    number = finite(value, name, unit)
    if number <= 0:
        raise ValueError(f"{name} must be > 0{' ' + unit if unit else ''}, got {value!r}")
    return number


def non_negative(value: object, name: str, unit: str = "") -> float:
    number = finite(value, name, unit)
    if number < 0:
        raise ValueError(f"{name} must be >= 0{' ' + unit if unit else ''}, got {value!r}")
    return number


def fraction(value: object, name: str) -> float:
    """A number in (0, 1]."""
    number = finite(value, name)
    if not 0 < number <= 1:
        raise ValueError(f"{name} must be in (0, 1], got {value!r}")
    return number


def count(value: object, name: str) -> int:
    """A whole number >= 0 (a count of nodes or frames)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be a whole number >= 0, got {value!r}")
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value
