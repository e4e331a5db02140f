"""Runtime object dictionary of an emulated drive, built from its EDS.

The EDS (handbus.protocol) is the source of truth for which objects exist, their types,
access and limits. The firmware may override default values at construction (gear ratio,
encoder resolution, rated current of the plant it drives); ``reset()`` returns to those
power-on values, as a real node reloads its defaults on reset.

Two ways in:
- ``read``/``write`` are the *bus* path (SDO server, PDOs): they check access, EDS limits
  and the firmware's validators, raise ``SdoAbort`` with the CiA 301 code, and run hooks;
- ``od[index, sub]`` get/set is the *firmware* path: no checks, no hooks (the firmware
  updating its own objects).

Hooks: ``on_read`` makes an object live (statusword, actual values are computed at the
moment they are read); ``on_write`` validates a value (raise ``SdoAbort``) and/or acts on it
after it is stored (controlword drives the power state machine).

Derived constants: the firmware reads unit factors and limits (0x608F, 0x6075, 0x6072...) at
every physics substep. ``watch(keys)`` names such objects; ``generation`` then changes
whenever one of them may have changed (any write path, ``reset``), so the firmware computes
its constants once per change instead of per substep (``generation`` is cheap to compare).
"""

from __future__ import annotations

from typing import Callable, Mapping

from handbus.errors import ConfigError, HandbusError
from handbus.protocol.eds import Entry, ObjectDictionary
from handbus.protocol.sdo import AbortCode, abort_text

Key = tuple[int, int]
Getter = Callable[[], int]
Validator = Callable[[int], None]
Action = Callable[[int], None]


class SdoAbort(HandbusError):
    """A bus access refused with a CiA 301 abort code (the SDO server sends it back)."""

    def __init__(self, code: int, detail: str = ""):
        self.code = int(code)
        super().__init__(f"{abort_text(self.code)} (0x{self.code:08X})" + (f": {detail}" if detail else ""))


def key_text(index: int, subindex: int) -> str:
    return f"0x{index:04X}:{subindex}"


def _type_range(entry: Entry) -> tuple[int, int]:
    bits = entry.size * 8
    if entry.codec.format[-1] in "bhiq":
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return 0, (1 << bits) - 1


def fit_to_type(entry: Entry, value: int) -> int:
    """Saturate a live value into the entry's data type range (never fail a TPDO pack)."""
    lo, hi = _type_range(entry)
    return min(max(int(value), lo), hi)


class RuntimeObjectDictionary:
    """Values of every EDS entry plus the hooks that make some of them live."""

    def __init__(self, eds: ObjectDictionary, overrides: Mapping[Key, int] | None = None):
        self.eds = eds
        self.overrides = dict(overrides or {})
        for (index, sub), value in self.overrides.items():
            entry = eds.get(index, sub)
            if entry is None:
                raise ConfigError(
                    f"override {key_text(index, sub)}: no such object in {eds.source}; "
                    "only objects the EDS lists can be overridden")
            lo, hi = entry.limits()
            if not lo <= int(value) <= hi:
                raise ConfigError(
                    f"override {key_text(index, sub)} ({entry.name}) = {value} is outside "
                    f"{lo}..{hi} (EDS limits / data type)")
        self._getters: dict[Key, Getter] = {}
        # key -> (getter, lo, hi): the getter and its data type range, looked up once per
        # read instead of fit_to_type's entry/format/limit work (a TPDO pack reads 3-4 of these)
        self._live: dict[Key, tuple[Getter, int, int]] = {}
        self._watched: set[Key] = set()
        self.generation = 0
        self._validators: dict[Key, list[Validator]] = {}
        self._actions: dict[Key, list[Action]] = {}
        self._values: dict[Key, int] = {}
        self.reset()

    # -- power-on values ---------------------------------------------------------------
    def reset(self) -> None:
        """Back to EDS defaults plus the construction overrides (no hooks run)."""
        self._values = self.eds.defaults()
        self._values.update({k: int(v) for k, v in self.overrides.items()})
        self.generation += 1

    def check_overrides(self) -> None:
        """Run the firmware's validators over the overrides (call once hooks are registered)."""
        for (index, sub), value in self.overrides.items():
            for validate in self._validators.get((index, sub), ()):
                try:
                    validate(int(value))
                except SdoAbort as exc:
                    raise ConfigError(
                        f"override {key_text(index, sub)} = {value} refused by the firmware: {exc}"
                    ) from None

    # -- hooks -------------------------------------------------------------------------
    def on_read(self, index: int, subindex: int, getter: Getter) -> None:
        entry = self.entry(index, subindex)
        self._getters[(index, subindex)] = getter
        lo, hi = _type_range(entry)
        self._live[(index, subindex)] = (getter, lo, hi)

    def watch(self, keys) -> None:
        """Bump ``generation`` whenever one of ``keys`` ((index, sub) pairs) is stored."""
        for index, sub in keys:
            self.entry(index, sub)
            self._watched.add((index, sub))
        self.generation += 1

    def on_write(self, index: int, subindex: int, *, validate: Validator | None = None,
                 action: Action | None = None) -> None:
        self.entry(index, subindex)
        if validate is not None:
            self._validators.setdefault((index, subindex), []).append(validate)
        if action is not None:
            self._actions.setdefault((index, subindex), []).append(action)

    # -- lookup ------------------------------------------------------------------------
    def entry(self, index: int, subindex: int) -> Entry:
        """The EDS entry, or SdoAbort NO_OBJECT / NO_SUBINDEX naming what is missing."""
        entry = self.eds.get(index, subindex)
        if entry is not None:
            return entry
        if self.eds.has_index(index):
            raise SdoAbort(AbortCode.NO_SUBINDEX, f"0x{index:04X} has no sub-index {subindex}")
        raise SdoAbort(AbortCode.NO_OBJECT, f"0x{index:04X} is not in {self.eds.source}")

    def has_index(self, index: int) -> bool:
        return self.eds.has_index(index)

    # -- firmware path -----------------------------------------------------------------
    def __getitem__(self, key: Key) -> int:
        live = self._live.get(key)
        if live is None:
            return self._values[key]
        getter, lo, hi = live
        value = int(getter())  # fit_to_type, inlined: the hot path of every TPDO
        return lo if value < lo else hi if value > hi else value

    def __setitem__(self, key: Key, value: int) -> None:
        if key not in self._values:
            raise KeyError(f"{key_text(*key)} not in {self.eds.source}")
        self._values[key] = int(value)
        if key in self._watched:
            self.generation += 1

    # -- bus path ----------------------------------------------------------------------
    def read(self, index: int, subindex: int) -> int:
        entry = self.entry(index, subindex)
        if not entry.readable:
            raise SdoAbort(AbortCode.WRITE_ONLY, f"{key_text(index, subindex)} {entry.name}")
        return self[index, subindex]

    def write(self, index: int, subindex: int, value: int) -> None:
        entry = self.entry(index, subindex)
        if not entry.writable:
            raise SdoAbort(AbortCode.READ_ONLY,
                           f"{key_text(index, subindex)} {entry.name} is {entry.access}")
        lo, hi = entry.limits()
        if value > hi:
            raise SdoAbort(AbortCode.VALUE_TOO_HIGH, f"{entry.name}: {value} > {hi}")
        if value < lo:
            raise SdoAbort(AbortCode.VALUE_TOO_LOW, f"{entry.name}: {value} < {lo}")
        key = (index, subindex)
        for validate in self._validators.get(key, ()):
            validate(value)
        self._values[key] = int(value)
        if key in self._watched:
            self.generation += 1
        for act in self._actions.get(key, ()):
            act(int(value))
