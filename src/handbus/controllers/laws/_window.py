"""The change of a signal over a fixed time window, whatever the loop period.

The first paper writes df and dV as "the change in f" between samples 10 ms apart (its
A/D rate). A loop at another rate must not change what k = 8.0 in eq. 12 means, and
scaling a per-tick difference up to 10 ms would multiply the sensor noise by the ratio
(0.0061 N counts x 10 at 1 kHz). So the change is taken over the window itself:

    change(t) = x(t) - x(t - window)

with x(t - window) linearly interpolated between the two stored samples around it.
When the window is a whole number of loop periods that is exactly the difference of two
samples, as in the paper. Before one window of history exists the oldest sample stands for
the past, so starting from a reset value gives change 0 (bumpless).
"""

from __future__ import annotations

from collections import deque

from . import _checks


class WindowedChange:
    """x(t) - x(t - window) over a stream of (value, dt) samples."""

    def __init__(self, window: float):
        self.window = _checks.positive("window", window, "s")
        self._samples: deque[tuple[float, float]] = deque()
        self._time = 0.0
        self.reset(0.0)

    def reset(self, value: float) -> None:
        """Start over as if ``value`` had been measured forever."""
        self._time = 0.0
        self._samples.clear()
        self._samples.append((0.0, float(value)))

    def update(self, value: float, dt: float) -> float:
        """Add a sample ``dt`` s after the previous one and return its change over the window."""
        self._time += dt
        self._samples.append((self._time, float(value)))
        target = self._time - self.window
        # Keep exactly one sample at or before the target time: the left end for interpolation.
        while len(self._samples) >= 2 and self._samples[1][0] <= target:
            self._samples.popleft()
        t0, x0 = self._samples[0]
        if target <= t0:
            return float(value) - x0
        t1, x1 = self._samples[1]
        past = x0 + (x1 - x0) * (target - t0) / (t1 - t0)
        return float(value) - past
