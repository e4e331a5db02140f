"""Exact on-wire length of classic CAN frames, bit stuffing included.

Bus load is "bits on the wire per second / bit rate", and a frame's bit count depends on
its content: the transmitter inserts a complementary stuff bit after every five equal
bits from SOF to the end of the CRC sequence, and the CRC is part of that stuffed region.
So the exact length needs the real CRC-15 and an exact stuff count; the usual worst-case
formula (Tindell/Davis) overstates an F/T sample by up to 24 bits (~20 %).

Layout (ISO 11898-1, classic frames)::

    standard: SOF | ID 11 | RTR | IDE | r0 | DLC 4 | data 8n | CRC 15      (34 + 8n bits)
    extended: SOF | ID-A 11 | SRR | IDE | ID-B 18 | RTR | r1 | r0 | DLC 4 | data | CRC 15
                                                                           (54 + 8n bits)
    stuffed region ends here; then CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7,
    intermission 3 = 13 fixed bits.

A standard 8-byte data frame is 111..135 bits, a standard 0-byte frame 47..55 bits.

Speed: this runs for every frame in and out of the pump, so it is table driven:

- CRC-15 (poly 0x4599, init 0) one byte per step with a 256-entry table. The header is
  19 (standard) or 39 (extended) bits, not whole bytes; it is padded in front with zero
  bits to 24/40, which leaves the CRC unchanged because the register starts at zero.
- Stuff bits by a DFA over (value of the current run, run length 1..5) x byte: 10 states,
  one lookup per byte gives the next state and the stuff bits inserted in that byte.
  For the DFA the header is padded in front with alternating bits ending in 1 instead,
  so the pad inserts no stuff bit and SOF (0) starts a fresh run.
- Standard-frame headers (2^16 id/RTR/DLC combinations) are cached lazily after first use.

Measured on the development box (CPython 3.11, one core): 1.2 us per 8-byte standard data
frame, 0.55 us per 0-byte frame (``python -m handbus.bus.frame_bits`` prints the figure).
"""

from __future__ import annotations

__all__ = ["frame_bits", "message_bits", "FIXED_TAIL_BITS"]

#: CRC delimiter + ACK slot + ACK delimiter + EOF (7) + intermission (3).
FIXED_TAIL_BITS = 13

_CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def _build_crc_table() -> list[int]:
    # T[v] = (v(x) * x^15) mod P for every byte v: the byte-wise update is then
    # crc' = ((crc << 8) & 0x7FFF) ^ T[(crc >> 7) ^ byte].
    table = []
    for v in range(256):
        crc = v << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY) if crc & 0x4000 else (crc << 1)
            crc &= 0x7FFF
        table.append(crc)
    return table


# DFA state index s = value * 5 + (run_length - 1); tables are indexed by s * 256 + byte
# (s * 128 + 7 bits for the CRC tail). An entry is next_s * 256 + (stuff_bits << 12):
# the low 12 bits are directly the next row offset, the high bits the stuff count.
def _step_bits(state: int, bits: int, nbits: int) -> tuple[int, int]:
    value, run = divmod(state, 5)
    run += 1
    stuffed = 0
    for i in range(nbits - 1, -1, -1):
        bit = (bits >> i) & 1
        if bit == value:
            run += 1
        else:
            value, run = bit, 1
        if run == 5:
            # insert the complement; it starts the next run (it counts towards it)
            stuffed += 1
            value, run = 1 - value, 1
    return value * 5 + run - 1, stuffed


def _build_dfa(nbits: int) -> list[int]:
    width = 1 << nbits
    table = [0] * (10 * width)
    for state in range(10):
        for bits in range(width):
            nxt, stuffed = _step_bits(state, bits, nbits)
            table[state * width + bits] = nxt * 256 + (stuffed << 12)
    return table


_CRC = _build_crc_table()
_DFA8 = _build_dfa(8)
_DFA7 = _build_dfa(7)

# Start state for the DFA pad: "one 0 seen" (value 0, run 1) = index 0; the pads 10101
# (standard, 5 bits) and 1 (extended, 1 bit) then end in state (1, 1) with no stuffing.
_STD_PAD = 0b10101 << 19
_EXT_PAD = 0b1 << 39

_std_header_cache: dict[int, tuple[int, int, int]] = {}
_EXT_CACHE_MAX = 4096
_ext_header_cache: dict[int, tuple[int, int, int]] = {}


def _header(crc_bits: int, dfa_bits: int, nbytes: int) -> tuple[int, int, int]:
    crc_table, dfa = _CRC, _DFA8
    crc = 0
    st = 0
    acc = 0
    for shift in range(8 * (nbytes - 1), -1, -8):
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[(crc >> 7) ^ ((crc_bits >> shift) & 0xFF)]
        e = dfa[st | ((dfa_bits >> shift) & 0xFF)]
        st = e & 0xFFF
        acc += e >> 12
    return crc, st, acc


def frame_bits(
    arbitration_id: int,
    data: bytes | bytearray = b"",
    is_extended: bool = False,
    is_remote: bool = False,
    dlc: int | None = None,
) -> int:
    """On-wire bits of one classic CAN frame, stuffing and 3-bit intermission included.

    ``dlc`` is the 4-bit DLC field (defaults to ``len(data)``; for remote frames it is the
    requested length and no data bits are sent). DLC 9..15 is legal on the wire and means
    8 bytes; the bytes actually sent are ``data`` as given (at most 8 are counted), so a
    malformed message costs what it would cost, never an exception.
    """
    if is_remote:
        data = b""
    elif len(data) > 8:
        data = data[:8]
    code = (len(data) if dlc is None else dlc) & 0xF
    rtr = 1 if is_remote else 0
    if is_extended:
        aid = arbitration_id & 0x1FFFFFFF
        key = (aid << 5) | (rtr << 4) | code
        hdr = _ext_header_cache.get(key)
        if hdr is None:
            # SOF 0, ID-A, SRR 1, IDE 1, ID-B, RTR, r1 0, r0 0, DLC  (39 bits)
            bits = ((aid >> 18) << 27) | (0b11 << 25) | ((aid & 0x3FFFF) << 7) | (rtr << 6) | code
            hdr = _header(bits, _EXT_PAD | bits, 5)
            if len(_ext_header_cache) >= _EXT_CACHE_MAX:
                _ext_header_cache.clear()
            _ext_header_cache[key] = hdr
        base = 54 + FIXED_TAIL_BITS
    else:
        key = ((arbitration_id & 0x7FF) << 5) | (rtr << 4) | code
        hdr = _std_header_cache.get(key)
        if hdr is None:
            # SOF 0, ID 11, RTR, IDE 0, r0 0, DLC  (19 bits)
            bits = ((key >> 5) << 7) | (rtr << 6) | code
            hdr = _header(bits, _STD_PAD | bits, 3)
            _std_header_cache[key] = hdr
        base = 34 + FIXED_TAIL_BITS
    crc, st, acc = hdr
    crc_table, dfa = _CRC, _DFA8
    for b in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[(crc >> 7) ^ b]
        e = dfa[st | b]
        st = e & 0xFFF
        acc += e >> 12
    # the 15 CRC bits are stuffed too: top 8 through the byte table, low 7 through the
    # 7-bit table (rows of 128, hence st >> 1)
    e = dfa[st | (crc >> 7)]
    acc += e >> 12
    acc += _DFA7[((e & 0xFFF) >> 1) | (crc & 0x7F)] >> 12
    return base + 8 * len(data) + acc


def message_bits(msg) -> int:
    """On-wire bits of a python-can ``Message``; 0 for SocketCAN error frames.

    Error frames reported by SocketCAN are controller notifications, not frames that
    went on the wire as such, so they cost nothing here. CAN FD frames are not classic
    frames: they get an estimate (34/54 + 8n bits + worst-case stuffing + tail at the
    nominal rate), good enough for a load figure but not exact.
    """
    if msg.is_error_frame:
        return 0
    if msg.is_fd:
        n = len(msg.data)
        core = (54 if msg.is_extended_id else 34) + 8 * n
        return core + (core - 1) // 4 + FIXED_TAIL_BITS
    return frame_bits(
        msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame, msg.dlc
    )


def _measure(n: int = 200_000) -> dict[str, float]:
    """Microseconds per call for typical frames (a benchmark, not used by the library)."""
    import os
    import time

    frames = [os.urandom(8) for _ in range(1024)]
    out = {}
    for label, ids, payloads in (
        ("std_8_bytes", 0x101, frames),
        ("std_0_bytes", 0x701, [b""] * 1024),
        ("ext_8_bytes", 0x18FF0001, frames),
    ):
        ext = ids > 0x7FF
        t0 = time.perf_counter()
        for i in range(n):
            frame_bits(ids, payloads[i & 1023], ext)
        out[label] = (time.perf_counter() - t0) / n * 1e6
    return out


if __name__ == "__main__":  # pragma: no cover - benchmark entry point
    for name, us in _measure().items():
        print(f"frame_bits {name}: {us:.3f} us/frame")
