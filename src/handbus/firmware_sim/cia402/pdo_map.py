"""PDO layouts from the communication (0x14xx/0x18xx) and mapping (0x16xx/0x1Axx) objects.

The default mapping is docs/protocol.md's (identical to handbus.protocol.pdo); a host may
remap in pre-operational and this module packs/unpacks whatever the mapping objects say.
It also guards those objects (CiA 301 section 7.5.2.35-36):
- any write while NMT operational -> 0x08000022 (present device state);
- a mapped object that does not exist, is not PDO-mappable, has the wrong bit length, or
  cannot be read (TPDO) / written (RPDO) -> 0x06040041;
- a mapping longer than 64 bits -> 0x06040042;
- a COB-ID other than the predefined connection set's (only bit 31 "PDO not valid" may
  change: the frame pump routes identifiers by node id), or an extended (29-bit) id -> 0x06090030;
- transmission types this firmware does not implement -> 0x06090030: RPDO 0..240
  (applied at the next SYNC) and 254/255 (applied on reception); TPDO 1..240 (every n-th
  SYNC). Event-driven and acyclic TPDOs are not implemented.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable

from handbus.firmware_sim.cia402.object_dictionary import RuntimeObjectDictionary, SdoAbort, key_text
from handbus.errors import ProtocolError
from handbus.protocol.sdo import AbortCode

PDO_NOT_VALID = 1 << 31
EXTENDED_ID = 1 << 29
MAX_PDO_BITS = 64


@dataclass(frozen=True, slots=True)
class PdoChannel:
    name: str
    comm_index: int
    map_index: int
    receive: bool


RPDO1 = PdoChannel("RPDO1", 0x1400, 0x1600, True)
RPDO2 = PdoChannel("RPDO2", 0x1401, 0x1601, True)
TPDO1 = PdoChannel("TPDO1", 0x1800, 0x1A00, False)
TPDO2 = PdoChannel("TPDO2", 0x1801, 0x1A01, False)
RECEIVE = (RPDO1, RPDO2)
TRANSMIT = (TPDO1, TPDO2)  # sent in this order on SYNC (docs/protocol.md "Clocks")


@dataclass(frozen=True, slots=True)
class PdoLayout:
    objects: tuple[tuple[int, int], ...]   # (index, subindex) in frame order
    codec: struct.Struct

    @property
    def size(self) -> int:
        return self.codec.size


def split_mapping(value: int) -> tuple[int, int, int]:
    """Mapping entry u32 -> (index, subindex, bit length)."""
    return value >> 16, (value >> 8) & 0xFF, value & 0xFF


class PdoMap:
    def __init__(self, od: RuntimeObjectDictionary, is_operational: Callable[[], bool]):
        self.od = od
        self._is_operational = is_operational
        self._layouts: dict[str, PdoLayout] = {}
        for channel in (*RECEIVE, *TRANSMIT):
            self._guard(channel)

    # -- layouts -----------------------------------------------------------------------
    def layout(self, channel: PdoChannel) -> PdoLayout:
        layout = self._layouts.get(channel.name)
        if layout is None:
            layout = self._layouts[channel.name] = self._build(channel)
        return layout

    def invalidate(self) -> None:
        """Forget cached layouts (after an OD reset or a mapping write)."""
        self._layouts.clear()

    def _build(self, channel: PdoChannel) -> PdoLayout:
        count = self.od[channel.map_index, 0]
        objects, fmt = [], "<"
        for sub in range(1, count + 1):
            index, subindex, _bits = split_mapping(self.od[channel.map_index, sub])
            objects.append((index, subindex))
            fmt += self.od.eds[index, subindex].codec.format[-1]
        return PdoLayout(tuple(objects), struct.Struct(fmt))

    # -- communication parameters ------------------------------------------------------
    def cob_id(self, channel: PdoChannel) -> int:
        return self.od[channel.comm_index, 1] & 0x7FF

    def valid(self, channel: PdoChannel) -> bool:
        return not self.od[channel.comm_index, 1] & PDO_NOT_VALID

    def transmission_type(self, channel: PdoChannel) -> int:
        return self.od[channel.comm_index, 2]

    # -- frames ------------------------------------------------------------------------
    def pack(self, channel: PdoChannel) -> bytes:
        layout = self.layout(channel)
        return layout.codec.pack(*(self.od[key] for key in layout.objects))

    def unpack(self, channel: PdoChannel, data: bytes) -> list[tuple[int, int, int]]:
        layout = self.layout(channel)
        if len(data) != layout.size:
            raise ProtocolError(f"{channel.name} must have DLC {layout.size} per its mapping "
                                f"0x{channel.map_index:04X}, got {len(data)}")
        return [(i, s, v) for (i, s), v in zip(layout.objects, layout.codec.unpack(bytes(data)))]

    # -- guards on the PDO objects -----------------------------------------------------
    def _guard(self, channel: PdoChannel) -> None:
        od = self.od
        comm, mapping = channel.comm_index, channel.map_index

        def not_operational(_value: int) -> None:
            if self._is_operational():
                raise SdoAbort(AbortCode.DEVICE_STATE,
                               f"{channel.name} parameters change only outside NMT operational")

        for sub in range(0, 3):
            if od.eds.get(comm, sub) is not None and od.eds[comm, sub].writable:
                od.on_write(comm, sub, validate=not_operational)
        default_cob = od.eds[comm, 1].default & 0x7FF

        def check_cob_id(value: int) -> None:
            if value & EXTENDED_ID or value & 0x7FF != default_cob:
                raise SdoAbort(AbortCode.INVALID_VALUE,
                               f"{channel.name} COB-ID is fixed at 0x{default_cob:03X}; "
                               "only bit 31 (PDO not valid) may change")

        od.on_write(comm, 1, validate=check_cob_id)

        def check_transmission(value: int) -> None:
            ok = (value <= 240 or value >= 254) if channel.receive else 1 <= value <= 240
            if not ok:
                raise SdoAbort(AbortCode.INVALID_VALUE,
                               f"{channel.name} transmission type {value} not supported")

        od.on_write(comm, 2, validate=check_transmission)
        if od.eds[comm, 0].writable:  # TPDO sub0 is rw in the EDS but the record is fixed
            def check_count(value: int) -> None:
                if value != od.eds[comm, 0].default:
                    raise SdoAbort(AbortCode.INVALID_VALUE, f"{key_text(comm, 0)} is {od.eds[comm, 0].default}")
            od.on_write(comm, 0, validate=check_count)

        subs = [s for s in range(1, 256) if od.eds.get(mapping, s) is not None]

        def check_count_and_length(value: int) -> None:
            if value > len(subs):
                raise SdoAbort(AbortCode.VALUE_TOO_HIGH,
                               f"{channel.name} holds at most {len(subs)} mapped objects")
            entries = [od[mapping, s] for s in range(1, value + 1)]
            for e in entries:
                self._check_mappable(channel, e)
            self._check_length(channel, entries)

        def check_entry(sub: int) -> Callable[[int], None]:
            def check(value: int) -> None:
                if value == 0:
                    return
                self._check_mappable(channel, value)
                count = od[mapping, 0]
                entries = [value if s == sub else od[mapping, s] for s in range(1, count + 1)]
                self._check_length(channel, entries)
            return check

        od.on_write(mapping, 0, validate=not_operational, action=lambda _v: self.invalidate())
        od.on_write(mapping, 0, validate=check_count_and_length)
        for sub in subs:
            od.on_write(mapping, sub, validate=not_operational, action=lambda _v: self.invalidate())
            od.on_write(mapping, sub, validate=check_entry(sub))

    def _check_mappable(self, channel: PdoChannel, value: int) -> None:
        index, sub, bits = split_mapping(value)
        entry = self.od.eds.get(index, sub)
        where = f"{channel.name} mapping of {key_text(index, sub)}"
        if entry is None or not entry.pdo_mappable:
            raise SdoAbort(AbortCode.NOT_MAPPABLE, f"{where}: not a PDO-mappable object")
        if bits != entry.size * 8:
            raise SdoAbort(AbortCode.NOT_MAPPABLE, f"{where}: {bits} bits, the object has {entry.size * 8}")
        if (channel.receive and not entry.writable) or (not channel.receive and not entry.readable):
            raise SdoAbort(AbortCode.NOT_MAPPABLE,
                           f"{where}: a {'receive' if channel.receive else 'transmit'} PDO cannot "
                           f"carry a {entry.access} object")

    @staticmethod
    def _check_length(channel: PdoChannel, entries: list[int]) -> None:
        bits = sum(split_mapping(e)[2] for e in entries if e)
        if bits > MAX_PDO_BITS:
            raise SdoAbort(AbortCode.PDO_LENGTH, f"{channel.name} would carry {bits} bits (max 64)")
