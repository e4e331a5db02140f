"""Choosing the F/T board's six gain registers from the counts of known rated loads.

Why: the ADC has 4096 counts. Too little gain wastes resolution (a 25 N channel read with
a tenth of the range has ten times the quantisation step); too much clips at the rated load
and, through the matrix, spoils every axis (docs/calibration.md, "Saturation"). So each
channel gets the gain that puts the worst rated load at ``TARGET`` (85 %) of the room it
has on that side of its zero-load count, leaving 15 % for overload and offset drift.

The chain of one channel (docs/calibration.md): ``volts = gauge * gain + offset``, with the
offset added after the gain stage. So from the counts of load k at the probing gain g,

    gauge_k = (counts_k - counts_0) * lsb / g           (V, before the amplifier)

and at a gain G the swing is ``gauge_k * G``, which must stay within the room above the
zero-load output (``(adc_max - counts_0) * lsb``) for positive swings and below it
(``counts_0 * lsb``) for negative ones. ``G = TARGET * min(room / |gauge|)`` over the loads;
the register is ``floor(100 G)`` (rounding down never pushes past the target).

A probe that clipped a channel says nothing about its true swing: ``propose_gains`` then
halves that channel's gain and asks for another probe. After the new gains are written,
``utilisation`` of a second probe is the check (70-95 % passes, ``WINDOW``); an amplifier
whose offset moves with its gain is caught there and tuned again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handbus.protocol.ft_board import ADC_MAX, CHANNELS, GAIN_REGISTER_SCALE

TARGET = 0.85
WINDOW = (0.70, 0.95)
MIN_REGISTER, MAX_REGISTER = 1, 0xFFFF
#: A channel whose largest rated swing is below this many counts does not respond at all.
DEAD_CHANNEL_COUNTS = 3.0


class GainTuningError(Exception):
    """The loads do not let the gains be chosen (a channel that never responds)."""


@dataclass(frozen=True)
class Probe:
    """Mean counts at zero load and under each load, and whether a channel clipped."""

    zero: np.ndarray           # (6,) mean counts, no load
    loaded: np.ndarray         # (K, 6) mean counts per load
    saturated: np.ndarray      # (K, 6) bool: the channel clipped in some sample of load k
    registers: tuple[int, ...] # the gain registers the probe ran at


@dataclass(frozen=True)
class GainProposal:
    registers: tuple[int, ...]
    retry: bool                        # some channel clipped: probe again at ``registers``
    clipped: tuple[int, ...] = ()      # channels that clipped in the probe
    predicted: tuple[float, ...] = ()  # utilisation expected at ``registers`` (when not retry)


def _rooms(zero: np.ndarray, adc_max: int = ADC_MAX) -> tuple[np.ndarray, np.ndarray]:
    """Counts of room above and below the zero-load count of each channel."""
    return adc_max - zero, zero.astype(float)


def utilisation(probe: Probe, adc_max: int = ADC_MAX) -> np.ndarray:
    """(6,) largest fraction of its room any load used on each channel (1.0 = at the rail)."""
    up, down = _rooms(probe.zero, adc_max)
    swing = probe.loaded - probe.zero
    used = np.where(swing >= 0, swing / np.maximum(up, 1e-9), -swing / np.maximum(down, 1e-9))
    out = used.max(axis=0)
    out[probe.saturated.any(axis=0)] = 1.0
    return out


def propose_gains(probe: Probe, *, target: float = TARGET, adc_max: int = ADC_MAX) -> GainProposal:
    """The gain registers for ``target`` utilisation, or a retry at lower gains if a channel
    clipped. GainTuningError for a channel no rated load moves."""
    regs = np.asarray(probe.registers, dtype=float)
    clipped = tuple(int(c) for c in np.flatnonzero(probe.saturated.any(axis=0)))
    if clipped:
        new = [int(r) for r in regs]
        for c in clipped:
            new[c] = max(MIN_REGISTER, int(regs[c]) // 2)
        if all(new[c] == int(regs[c]) for c in clipped):
            raise GainTuningError(f"gauge channel(s) {', '.join(map(str, clipped))} clip even at gain register "
                                  f"{MIN_REGISTER}: the loads exceed what the sensor can measure (lower --rated-load) "
                                  f"or the channel is broken (stuck at a rail)")
        return GainProposal(tuple(new), retry=True, clipped=clipped)
    up, down = _rooms(probe.zero, adc_max)
    swing = probe.loaded - probe.zero                         # counts at the probing gains
    max_up = np.clip(swing, 0, None).max(axis=0)
    max_down = np.clip(-swing, 0, None).max(axis=0)
    dead = [c for c in range(CHANNELS) if max(max_up[c], max_down[c]) < DEAD_CHANNEL_COUNTS]
    if dead:
        raise GainTuningError(f"gauge channel(s) {', '.join(map(str, dead))} do not respond to any rated load "
                              f"(largest swing below {DEAD_CHANNEL_COUNTS:g} counts): check the gauge and its "
                              f"amplifier, and that the loads were really applied")
    # how much more gain each side could take: room / swing (inf where no swing that way)
    with np.errstate(divide="ignore"):
        scale = np.minimum(np.where(max_up > 0, up / max_up, np.inf), np.where(max_down > 0, down / max_down, np.inf))
    gains = regs / GAIN_REGISTER_SCALE * scale * target
    registers = tuple(int(min(MAX_REGISTER, max(MIN_REGISTER, math.floor(g * GAIN_REGISTER_SCALE)))) for g in gains)
    predicted = tuple(float(target * r / (g * GAIN_REGISTER_SCALE)) for r, g in zip(registers, gains))
    return GainProposal(registers, retry=False, predicted=predicted)


def within_window(used: np.ndarray, window: tuple[float, float] = WINDOW) -> bool:
    return bool(np.all((used >= window[0]) & (used <= window[1])))
