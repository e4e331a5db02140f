"""The interactive jog's logic: keys in, a velocity setpoint out. No I/O here.

Keys (jog.keys names):

    right, l, d      hold: move + while held          up, +, =     jog speed one step up
    left, h, a       hold: move - while held          down, -, _   jog speed one step down
    space            stop now                         q, escape, ctrl-c, ctrl-d   stop and quit

The dead-man (``DeadMan``): a terminal sends no key-release event, only the held key's
autorepeat. So a hold key moves the axis only while its repeats keep arriving: after the
first press the axis moves for ``initial_timeout_s`` (longer than the terminal's repeat
delay, typically 250-660 ms, so a held key does not stutter before its repeats start);
once repeats arrive, a gap longer than ``repeat_timeout_s`` means the key was released, and
the setpoint is 0. Whatever else happens (a stalled terminal, a lost connection), no key
means no motion.

Limits: the jog speed never exceeds the rig file's ``max_velocity`` of the axis; a step
past it clamps there and says so (``JogSession.on_key`` returns the message).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

HOLD_PLUS = frozenset({"right", "l", "d"})
HOLD_MINUS = frozenset({"left", "h", "a"})
SPEED_UP = frozenset({"up", "+", "="})
SPEED_DOWN = frozenset({"down", "-", "_"})
STOP = frozenset({"space"})
QUIT = frozenset({"q", "Q", "escape", "ctrl-c", "ctrl-d"})

#: Jog speeds offered (rad/s of the motor shaft), cut at the axis's max_velocity.
SPEED_LADDER = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
INITIAL_TIMEOUT_S = 0.7
REPEAT_TIMEOUT_S = 0.15

KEY_HELP = ("hold right/l: move +   hold left/h: move -   up/+ down/-: jog speed   "
            "space: stop   q: quit   (release the key: the axis stops)")


class DeadMan:
    """Whether a hold key is still held, from the times its presses and repeats arrived."""

    def __init__(self, initial_timeout_s: float = INITIAL_TIMEOUT_S, repeat_timeout_s: float = REPEAT_TIMEOUT_S):
        if not (initial_timeout_s > 0 and repeat_timeout_s > 0):
            raise ValueError(f"dead-man timeouts must be > 0 s, got {initial_timeout_s}, {repeat_timeout_s}")
        self.initial_timeout_s = float(initial_timeout_s)
        self.repeat_timeout_s = float(repeat_timeout_s)
        self.direction = 0
        self._last = -math.inf
        self._repeats = 0

    def press(self, direction: int, now: float) -> None:
        if direction == self.direction and self.held(now):
            self._repeats += 1
        else:
            self.direction, self._repeats = direction, 0
        self._last = now

    def release(self) -> None:
        self.direction, self._repeats, self._last = 0, 0, -math.inf

    def held(self, now: float) -> bool:
        if self.direction == 0:
            return False
        timeout = self.initial_timeout_s if self._repeats == 0 else self.repeat_timeout_s
        if now - self._last > timeout:
            self.release()
            return False
        return True

    def active_direction(self, now: float) -> int:
        return self.direction if self.held(now) else 0


@dataclass
class KeyOutcome:
    message: str | None = None
    quit: bool = False


class JogSession:
    """Velocity jog of one axis: ``on_key(key, now)``, then ``setpoint(now)`` each period."""

    def __init__(self, axis: str, max_velocity: float, *, speed: float = 10.0, unit: str = "rad/s",
                 initial_timeout_s: float = INITIAL_TIMEOUT_S, repeat_timeout_s: float = REPEAT_TIMEOUT_S):
        # inf: no rig file to say (through a daemon without --rig); the daemon enforces its own
        if not max_velocity > 0:
            raise ValueError(f"{axis}: max_velocity must be a positive number, got {max_velocity!r}")
        self.axis = axis
        self.max_velocity = float(max_velocity)
        self.unit = unit
        self.deadman = DeadMan(initial_timeout_s, repeat_timeout_s)
        self.clamped = False
        self.speed = self._clamp(speed)

    def _clamp(self, speed: float) -> float:
        self.clamped = speed > self.max_velocity
        return min(abs(float(speed)), self.max_velocity)

    def _limit_message(self) -> str:
        return (f"{self.axis}: jog speed clamped to max_velocity {self.max_velocity:g} {self.unit} "
                f"(the rig file's limit)")

    def on_key(self, key: str, now: float) -> KeyOutcome:
        if key in QUIT:
            self.deadman.release()
            return KeyOutcome("quit", quit=True)
        if key in STOP:
            self.deadman.release()
            return KeyOutcome("stop")
        if key in HOLD_PLUS:
            self.deadman.press(+1, now)
            return KeyOutcome()
        if key in HOLD_MINUS:
            self.deadman.press(-1, now)
            return KeyOutcome()
        if key in SPEED_UP:
            faster = [s for s in SPEED_LADDER if s > self.speed + 1e-9]
            wanted = faster[0] if faster else self.speed * 2
            if self.speed >= self.max_velocity:
                self.clamped = True
                return KeyOutcome(self._limit_message())
            self.speed = self._clamp(wanted)
            return KeyOutcome(self._limit_message() if self.clamped else f"jog speed {self.speed:g} {self.unit}")
        if key in SPEED_DOWN:
            slower = [s for s in SPEED_LADDER if s < self.speed - 1e-9]
            self.speed = slower[-1] if slower else self.speed
            self.clamped = False
            return KeyOutcome(f"jog speed {self.speed:g} {self.unit}")
        return KeyOutcome(f"key {key!r} does nothing: {KEY_HELP}")

    def setpoint(self, now: float) -> float:
        return self.deadman.active_direction(now) * self.speed


def readout(axis: str, position: float, velocity: float, current: float, *, session: JogSession | None = None,
            t: float | None = None, position_unit: str = "rad", velocity_unit: str = "rad/s") -> str:
    """One live line: position, velocity, current (and the jog speed and direction held)."""
    parts = [f"{axis}", f"pos {position:+.4f} {position_unit}", f"vel {velocity:+.3f} {velocity_unit}",
             f"cur {current:+.3f} A"]
    if t is not None:
        parts.append(f"t {t:.3f} s")
    if session is not None:
        held = {1: "+", -1: "-"}.get(session.deadman.direction, " ")
        parts.append(f"speed {session.speed:g} {session.unit} [{held}]")
    return " | ".join(parts)
