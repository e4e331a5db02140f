"""Read an EDS object dictionary (CiA 306, INI syntax) into typed entries.

Both sides use it: the emulated drives serve SDOs from it, the drivers use its data types
to encode/decode SDO values. Only what the hand nodes need is supported: VAR entries and
ARRAY/RECORD sub-entries of integer types. tests/protocol check it against canopen's reader.
"""

from __future__ import annotations

import configparser
import re
import struct
from dataclasses import dataclass
from pathlib import Path

from handbus.errors import ConfigError

#: CiA 301 data type index -> (struct format, name)
DATA_TYPES: dict[int, tuple[str, str]] = {
    0x0001: ("<?", "BOOLEAN"),
    0x0002: ("<b", "INTEGER8"),
    0x0003: ("<h", "INTEGER16"),
    0x0004: ("<i", "INTEGER32"),
    0x0005: ("<B", "UNSIGNED8"),
    0x0006: ("<H", "UNSIGNED16"),
    0x0007: ("<I", "UNSIGNED32"),
}


@dataclass(frozen=True, slots=True)
class Entry:
    index: int
    subindex: int
    name: str
    data_type: int
    access: str                 # ro, wo, rw, rwr, rww, const
    default: int
    low: int | None = None
    high: int | None = None
    pdo_mappable: bool = False

    @property
    def codec(self) -> struct.Struct:
        return _CODECS[self.data_type]

    @property
    def size(self) -> int:
        return self.codec.size

    @property
    def readable(self) -> bool:
        return self.access != "wo"

    @property
    def writable(self) -> bool:
        return self.access in ("rw", "wo", "rww", "rwr")

    def limits(self) -> tuple[int, int]:
        """Inclusive value range: the EDS limits if given, else the data type's range."""
        fmt = self.codec.format[-1]
        bits = self.size * 8
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if fmt in "bhiq" else (0, (1 << bits) - 1)
        return (lo if self.low is None else self.low, hi if self.high is None else self.high)

    def encode(self, value: int) -> bytes:
        return self.codec.pack(value)

    def decode(self, data: bytes) -> int:
        return self.codec.unpack(data)[0]


_CODECS = {dt: struct.Struct(fmt) for dt, (fmt, _) in DATA_TYPES.items()}
_SECTION = re.compile(r"^([0-9A-Fa-f]{4})(?:sub([0-9A-Fa-f]+))?$")


class ObjectDictionary:
    """Entries keyed by (index, subindex); VAR objects live at subindex 0."""

    def __init__(self, entries: dict[tuple[int, int], Entry], source: str):
        self.entries = entries
        self.source = source
        self.indices = {i for i, _ in entries} | {i for i, s in entries if s}

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self.entries

    def get(self, index: int, subindex: int = 0) -> Entry | None:
        return self.entries.get((index, subindex))

    def __getitem__(self, key: tuple[int, int]) -> Entry:
        try:
            return self.entries[key]
        except KeyError:
            raise KeyError(f"0x{key[0]:04X}:{key[1]} not in {self.source}") from None

    def has_index(self, index: int) -> bool:
        return index in self.indices

    def defaults(self) -> dict[tuple[int, int], int]:
        return {k: e.default for k, e in self.entries.items()}


def _int(text: str, node_id: int, where: str) -> int:
    text = text.strip().replace("$NODEID", str(node_id)).replace("$nodeid", str(node_id))
    try:
        return sum(int(part, 0) for part in text.split("+")) if text else 0
    except ValueError:
        raise ConfigError(f"{where}: '{text}' is not an integer") from None


def load_eds(path: str | Path, node_id: int = 1) -> ObjectDictionary:
    """Parse ``path``; ``$NODEID`` in default values is replaced by ``node_id``."""
    path = Path(str(path))
    if not path.is_file():
        raise ConfigError(f"EDS file not found: {path}")
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    parser.optionxform = str  # keep key case
    try:
        parser.read_string(path.read_text(encoding="utf-8", errors="replace"))
    except configparser.Error as exc:
        raise ConfigError(f"{path}: not a valid EDS (INI) file: {exc}") from None
    entries: dict[tuple[int, int], Entry] = {}
    for section in parser.sections():
        m = _SECTION.match(section)
        if not m:
            continue
        sec = parser[section]
        index = int(m.group(1), 16)
        sub = int(m.group(2), 16) if m.group(2) else 0
        otype = _int(sec.get("ObjectType", "0x7"), node_id, f"{path} [{section}] ObjectType")
        if m.group(2) is None and otype in (0x8, 0x9):
            continue  # ARRAY/RECORD header: its subs carry the data
        where = f"{path} [{section}]"
        dt = _int(sec.get("DataType", "0"), node_id, f"{where} DataType")
        if dt not in DATA_TYPES:
            raise ConfigError(f"{where}: data type 0x{dt:04X} not supported (integers only)")
        low = sec.get("LowLimit")
        high = sec.get("HighLimit")
        entries[(index, sub)] = Entry(
            index=index, subindex=sub, name=sec.get("ParameterName", section), data_type=dt,
            access=sec.get("AccessType", "rw").strip().lower(),
            default=_int(sec.get("DefaultValue", "0"), node_id, f"{where} DefaultValue"),
            low=None if low is None else _int(low, node_id, f"{where} LowLimit"),
            high=None if high is None else _int(high, node_id, f"{where} HighLimit"),
            pdo_mappable=_int(sec.get("PDOMapping", "0"), node_id, f"{where} PDOMapping") == 1,
        )
    if not entries:
        raise ConfigError(f"{path}: no object dictionary entries found")
    return ObjectDictionary(entries, str(path))


def packaged_eds(name: str, node_id: int = 1) -> ObjectDictionary:
    """Load one of the EDS files shipped in handbus/protocol (``servo_amp.eds``...)."""
    from handbus.protocol import definition_path

    return load_eds(str(definition_path(name)), node_id)
