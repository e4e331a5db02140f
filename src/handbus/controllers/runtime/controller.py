"""What a controller is to the runtime: a plain object that declares the device signals it
reads and the commands it writes, and turns inputs into commands with no I/O of its own.

    class HoldVelocity(Controller):
        def __init__(self, axis="gripper"):
            self.reads = {axis: ("position", "velocity")}   # device -> signal(s)
            self.writes = {axis: "velocity"}                # device -> command channel
        def on_activate(self, measured, handover): ...      # start from the measured state
        def update(self, inputs, dt): return {"gripper": 0.0}

`inputs` and `measured` are ``{device: {signal: value}}`` holding only what the controller
declared; `update` returns ``{device: command}`` for exactly the devices in `writes`
(SI units: rad/s, N*m). The runtime does every read and write; the controller never sees a
device object, so it runs unchanged on the real rig, the emulator or in a unit test.

Bumpless start: `on_activate(measured, handover)` gets the measured state at activation
and, when it takes over from another controller through `ControlLoop.switch`, `handover`:
the last command the old owner wrote on each channel the new one takes (empty otherwise).
A controller with an integrator initialises it so its first command equals the handover
(or what the measured state asks for), never a target left over from a previous run.

Optional: `check_stability(period_s) -> str | None`, asked before the loop runs the
controller at that period; a returned string (e.g. "k*T = 2.4 >= 2") or a raised ValueError
is the reason it refuses, reported as StabilityError naming the controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from handbus.controllers.runtime.errors import DeclarationError

#: ``{device: {signal: value}}``: what one controller reads in one period.
Inputs = Mapping[str, Mapping[str, Any]]
#: ``{device: command}`` in SI units.
Commands = Mapping[str, float]


class Controller:
    """Convenience base class. The runtime only needs the attributes, so any object with
    `reads`, `writes` and `update` will do; the other hooks default to doing nothing."""

    reads: Mapping[str, str | tuple[str, ...]] = {}
    writes: Mapping[str, str] = {}

    @property
    def name(self) -> str:
        """Defaults to the class name; set ``self.name`` to run two of a kind."""
        return self.__dict__.get("_name") or type(self).__name__

    @name.setter
    def name(self, value: str) -> None:
        self._name = value

    def on_activate(self, measured: Inputs, handover: Commands) -> None:
        """Start from `measured` (and `handover`, when taking over commands)."""

    def update(self, inputs: Inputs, dt: float) -> Commands:
        raise NotImplementedError(f"{type(self).__name__} must implement update(inputs, dt)")

    def on_deactivate(self) -> None:
        """The controller is no longer run; its commands are no longer written."""

    def check_stability(self, period_s: float) -> str | None:
        return None


@dataclass(frozen=True)
class Declaration:
    """A controller's declarations, checked and normalised."""

    name: str
    reads: dict[str, tuple[str, ...]]      # device -> signals, in declared order
    writes: dict[str, str]                 # device -> command channel

    @property
    def devices(self) -> frozenset[str]:
        return frozenset(self.reads) | frozenset(self.writes)

    def describe_writes(self) -> str:
        return ", ".join(f"{d}.{c}" for d, c in self.writes.items()) or "nothing"


def _name_of(controller: object) -> str:
    name = getattr(controller, "name", None)
    if name is None or name == "":
        name = type(controller).__name__
    if not isinstance(name, str):
        raise DeclarationError(f"controller {controller!r}: name must be a string, got {name!r}")
    return name


def _identifier(value: object, what: str, name: str) -> str:
    if not isinstance(value, str) or not value:
        raise DeclarationError(f"controller '{name}': {what} must be a non-empty string, got {value!r}")
    return value


def declaration_of(controller: object) -> Declaration:
    """Read and check `controller`'s declarations (shape only; the loop checks them against
    its devices)."""
    name = _name_of(controller)
    if not callable(getattr(controller, "update", None)):
        raise DeclarationError(f"controller '{name}' ({type(controller).__name__}) has no "
                               f"update(inputs, dt) method")
    raw_reads = getattr(controller, "reads", {})
    raw_writes = getattr(controller, "writes", {})
    if not isinstance(raw_reads, Mapping):
        raise DeclarationError(f"controller '{name}': reads must map device -> signal(s), "
                               f"e.g. {{'ft_left': 'wrench'}}, got {raw_reads!r}")
    if not isinstance(raw_writes, Mapping):
        raise DeclarationError(f"controller '{name}': writes must map device -> channel, "
                               f"e.g. {{'gripper': 'velocity'}}, got {raw_writes!r}")
    reads: dict[str, tuple[str, ...]] = {}
    for device, signals in raw_reads.items():
        device = _identifier(device, "a device name in reads", name)
        if isinstance(signals, str):
            signals = (signals,)
        try:
            signals = tuple(signals)
        except TypeError:
            raise DeclarationError(f"controller '{name}': reads['{device}'] must be a signal "
                                   f"name or a tuple of them, got {signals!r}") from None
        if not signals:
            raise DeclarationError(f"controller '{name}': reads['{device}'] names no signal")
        reads[device] = tuple(dict.fromkeys(
            _identifier(s, f"a signal of '{device}' in reads", name) for s in signals))
    writes = {_identifier(device, "a device name in writes", name):
              _identifier(channel, f"the channel of '{device}' in writes", name)
              for device, channel in raw_writes.items()}
    return Declaration(name=name, reads=reads, writes=writes)
