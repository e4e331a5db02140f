"""Progress for every tool: a tqdm bar on a terminal, plain lines anywhere else.

A bar redraws itself with carriage returns many times a second; on a pipe, in a journal or
in a CI log each redraw is text, and a run leaves thousands of them. So `Progress` draws the
bar only when its stream is a terminal; on anything else it writes one line when the phase
changes (at most one per ``min_gap_s``, so a phase text that changes every step does not
flood either) and one every ``interval_s`` while a phase lasts, plus a last line at the end:

    compare: object 1/3 tactile: closing  12% [4 s]

One helper for all users (handctl run/compare/replay, the calibration procedures, the F/T
board's capture, hand-validate), at the bottom of the layers so every one can import it.

Use it with a total (a count, or 100 for a fraction given with `set_fraction`)::

    with Progress("replay log.asc", total=frames, unit="frame") as bar:
        for frame in frames:
            ...; bar.update()
    for level in Progress.over(levels, "left load levels"):
        ...
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Iterable, Iterator, TextIO, TypeVar

__all__ = ["Progress", "is_terminal"]

T = TypeVar("T")

#: Plain mode: a line at least this often while a phase lasts (s).
DEFAULT_INTERVAL_S = 5.0
#: Bar mode: redraws at most this often, except on a new phase (s).
BAR_REFRESH_S = 0.1
#: Plain mode: a new phase gets a line unless the last line is younger than this (s).
DEFAULT_MIN_GAP_S = 1.0


def is_terminal(stream: TextIO) -> bool:
    """True when ``stream`` is an interactive terminal (a bar can redraw in place there)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):        # no isatty, or a closed stream
        return False


class Progress:
    """Progress over ``total`` steps (None: unknown) on ``stream`` (default stderr).

    ``interactive``: None (default) draws a bar only when the stream is a terminal; True or
    False forces the bar or the plain lines. ``enabled=False`` writes nothing at all.
    ``leave``: keep the finished bar on the terminal (plain mode always ends with a line).
    """

    def __init__(self, description: str, total: float | None = None, *, unit: str = "it",
                 stream: TextIO | None = None, enabled: bool = True, interactive: bool | None = None,
                 leave: bool = True, interval_s: float = DEFAULT_INTERVAL_S,
                 min_gap_s: float = DEFAULT_MIN_GAP_S, bar_format: str | None = None,
                 clock: Callable[[], float] = time.monotonic):
        if interval_s <= 0.0 or min_gap_s < 0.0:
            raise ValueError(f"interval_s must be > 0 and min_gap_s >= 0, got {interval_s!r}, {min_gap_s!r}")
        self.description = description
        self.total = total
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(enabled)
        self.interactive = is_terminal(self.stream) if interactive is None else bool(interactive)
        self.interval_s, self.min_gap_s = float(interval_s), float(min_gap_s)
        self._clock = clock
        self._started = clock()
        self._last_line: float | None = None
        self._printed_phase: str | None = None
        self.phase = ""
        self.n: float = 0
        self.closed = False
        self._bar = None
        if self.enabled and self.interactive:
            from tqdm import tqdm
            kwargs = {"bar_format": bar_format} if bar_format else {}
            self._bar = tqdm(total=total, desc=description, unit=unit, file=self.stream, leave=leave,
                             dynamic_ncols=True, **kwargs)

    # -- what callers tell it ----------------------------------------------------------------
    def set_phase(self, phase: str) -> None:
        """What is going on now (shown after the description)."""
        self.phase = str(phase)
        if self._bar is not None:
            self._bar.set_description_str(self._label(), refresh=False)
        self._tick()

    def update(self, n: float = 1) -> None:
        """``n`` more steps done."""
        self.set(self.n + n)

    def set(self, n: float) -> None:
        """``n`` steps done in all (never runs backwards)."""
        self.n = max(self.n, n)
        if self._bar is not None:
            self._bar.n = self.n
        self._tick()

    def set_fraction(self, fraction: float, phase: str | None = None) -> None:
        """For a bar of ``total`` 100: ``fraction`` (0..1) done, and the phase if given."""
        if phase is not None:
            self.phase = str(phase)
            if self._bar is not None:
                self._bar.set_description_str(self._label(), refresh=False)
        total = self.total if self.total is not None else 100.0
        self.set(round(total * min(1.0, max(0.0, float(fraction))), 1))

    def write(self, text: str) -> None:
        """A message of its own line, without breaking the bar."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.enabled:
            self._line()

    # -- iteration and context -----------------------------------------------------------------
    @classmethod
    def over(cls, items: Iterable[T], description: str, **kwargs) -> Iterator[T]:
        """Each of ``items``, counting them (total from len() when it has one)."""
        items = list(items) if not hasattr(items, "__len__") else items
        bar = cls(description, total=len(items), **kwargs)      # type: ignore[arg-type]
        try:
            for item in items:
                yield item
                bar.update()
        finally:
            bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- plain lines ---------------------------------------------------------------------------
    def _label(self) -> str:
        return f"{self.description}: {self.phase}" if self.phase else self.description

    def _tick(self) -> None:
        if self._bar is not None:
            # a redraw costs far more than a step (replay counts thousands of frames a second)
            now = self._clock()
            if self.phase != self._printed_phase or now - (self._last_line or -1e9) >= BAR_REFRESH_S:
                self._bar.refresh()
                self._last_line, self._printed_phase = now, self.phase
            return
        if not self.enabled or self.closed:
            return
        now = self._clock()
        if self._last_line is None:
            due = True
        elif self.phase != self._printed_phase:
            due = now - self._last_line >= self.min_gap_s
        else:
            due = now - self._last_line >= self.interval_s
        if due:
            self._line(now)

    def _line(self, now: float | None = None) -> None:
        now = self._clock() if now is None else now
        if self.total:
            if self.total == 100 and self.unit == "%":
                done = f"{self.n:.0f}%"
            else:
                done = f"{self.n:g}/{self.total:g} {self.unit} ({100.0 * self.n / self.total:.0f}%)"
        else:
            done = f"{self.n:g} {self.unit}"
        self.stream.write(f"{self._label()}  {done} [{now - self._started:.0f} s]\n")
        self.stream.flush()
        self._last_line = now
        self._printed_phase = self.phase
