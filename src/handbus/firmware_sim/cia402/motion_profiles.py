"""Set-point generators of the profile modes, in drive units (increments, increments/s).

- ``ramp_toward``: the profile-velocity ramp (CiA 402-2 pv): the magnitude grows at the
  acceleration and shrinks at the deceleration; a sign change decelerates through zero.
- ``plan_move``: the profile-position trajectory (CiA 402-2 pp): trapezoidal, or triangular
  when the profile velocity is not reached, from any initial velocity (a set-point changed
  on the fly), as piecewise-constant-acceleration segments evaluated in closed form, so
  the samples lie exactly on the trapezoid whatever the step size.
- ``plan_stop``: a stop at a given deceleration (halt, quick stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def ramp_toward(value: float, target: float, accel: float, decel: float, dt: float) -> float:
    """One step of the velocity ramp from ``value`` toward ``target``."""
    remaining = dt
    v = value
    while remaining > 0.0 and v != target:
        shrinking = (v > 0.0 and target < v) or (v < 0.0 and target > v)
        rate = decel if shrinking else accel
        # While shrinking, the ramp first goes no further than zero (it may change sign).
        goal = target if not shrinking or v * target > 0.0 else 0.0
        step = rate * remaining
        if abs(goal - v) <= step:
            remaining -= abs(goal - v) / rate
            v = goal
        else:
            v += math.copysign(step, goal - v)
            remaining = 0.0
    return v


@dataclass(frozen=True, slots=True)
class Segment:
    duration: float  # s
    accel: float     # increments/s^2, signed


class PositionProfile:
    """A planned trajectory: sample it with ``advance(dt)`` -> (position, velocity)."""

    def __init__(self, start: float, start_velocity: float, segments: list[Segment], end: float):
        self.start = start
        self.start_velocity = start_velocity
        self.segments = [s for s in segments if s.duration > 0.0]
        self.end = end
        self.duration = sum(s.duration for s in self.segments)
        self.elapsed = 0.0
        self.position, self.velocity = start, start_velocity

    @property
    def done(self) -> bool:
        return self.elapsed >= self.duration

    def advance(self, dt: float) -> tuple[float, float]:
        self.elapsed += dt
        self.position, self.velocity = self.sample(self.elapsed)
        return self.position, self.velocity

    def sample(self, t: float) -> tuple[float, float]:
        if t >= self.duration:
            return self.end, 0.0
        p, v = self.start, self.start_velocity
        for seg in self.segments:
            if t <= seg.duration:
                return p + v * t + 0.5 * seg.accel * t * t, v + seg.accel * t
            p += v * seg.duration + 0.5 * seg.accel * seg.duration ** 2
            v += seg.accel * seg.duration
            t -= seg.duration
        return self.end, 0.0  # pragma: no cover (t < duration ends inside a segment)


def plan_stop(position: float, velocity: float, decel: float) -> PositionProfile:
    """Decelerate from ``velocity`` to standstill at ``decel`` (> 0)."""
    t = abs(velocity) / decel
    end = position + velocity * abs(velocity) / (2.0 * decel)
    return PositionProfile(position, velocity, [Segment(t, -math.copysign(decel, velocity))], end)


def plan_move(position: float, velocity: float, target: float, vmax: float, accel: float,
              decel: float) -> PositionProfile:
    """Reach ``target`` at standstill: accelerate at ``accel`` up to ``vmax`` (all > 0),
    cruise, decelerate at ``decel``. A starting velocity away from the target, or too fast
    to stop in time, is first braked to standstill and the move replanned from there."""
    segments: list[Segment] = []
    p, v = position, velocity
    for _ in range(3):  # at most: brake, (reverse) move
        dist = target - p
        eps = 1e-9 * max(1.0, abs(dist))
        if abs(dist) <= eps and abs(v) <= eps:
            break
        s = 1.0 if dist > eps else -1.0 if dist < -eps else (-1.0 if v > 0 else 1.0)
        d_total, u = abs(dist), s * v
        if u < 0.0 or u * u / (2.0 * decel) > d_total + eps:
            # Moving away, or cannot stop before the target: brake to standstill first.
            t = abs(u) / decel
            a = math.copysign(decel, -v)
            segments.append(Segment(t, a))
            p, v = p + v * t + 0.5 * a * t * t, 0.0
            continue
        if u > vmax:
            peak = vmax
            t1, a1 = (u - vmax) / decel, -s * decel
            d1 = (u * u - vmax * vmax) / (2.0 * decel)
        else:
            peak = min(vmax, math.sqrt((2.0 * accel * decel * d_total + decel * u * u) / (accel + decel)))
            t1, a1 = (peak - u) / accel, s * accel
            d1 = (peak * peak - u * u) / (2.0 * accel)
        cruise = max(0.0, d_total - d1 - peak * peak / (2.0 * decel))
        segments += [Segment(t1, a1), Segment(cruise / peak if peak > 0 else 0.0, 0.0),
                     Segment(peak / decel, -s * decel)]
        break
    return PositionProfile(position, velocity, segments, target)
