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

Speed: this runs for every frame in and out of the pump, so it is table driven and the
tables are small enough to stay in the CPU caches. The first version folded the CRC into
a 32768-entry table (one lookup per byte, ~1 MB of list and int objects): on the shared
VM, with other processes evicting it, those lookups were cache misses and the CRC cost
more than the stuffing. Now:

- CRC-15 (poly 0x4599, init 0) is linear over GF(2) and the register starts at zero, so
  CRC(header | data) = CRC(header | n zero bytes) ^ CRC(data), and CRC(data) is the XOR
  of each byte's own contribution, ``b * x^(8 * bytes_after + 15) mod P``. The header
  part is cached per (id, flags, DLC, n); the data part is one lookup per byte in a
  256-entry row per byte position (9 x 36 rows, 9216 entries in all) and the lookups do not
  depend on each other. The header is 19 (standard) or 39 (extended) bits, padded in front
  with zero bits to 24/40, which leaves the CRC unchanged because the register starts at
  zero; the cold path computes it with the classic 256-entry byte table.
- Stuff bits by a DFA over (value of the current run, run length 1..5) x byte. The rows
  also carry the stuff bits counted so far (32 counts x 10 run states), so one lookup
  per byte, ``st = D[st | byte]``, is the whole step and the count is read back once.
  The 15 CRC bits go through the same table (8 bits) and a 7-bit one. For the DFA the
  header is padded with alternating bits ending in 1 instead, so the pad inserts no stuff
  bit and SOF (0) starts a fresh run.
- 8-byte frames (F/T samples, most PDOs) take an unrolled path; other lengths a loop.
- Headers (id, RTR, DLC, data length) are cached after first use in one bounded dict.

Measured on the development box (CPython 3.11.7, one core of a shared 2-core VM, best of
9, noisy): 0.55-0.9 us per 8-byte standard data frame (was 1.1-2.6 us with the folded
table), 0.25-0.4 us per 0-byte one; ``measure_us_per_frame()`` re-measures. For scale: a
1 Mbit/s bus carries at most ~9,000 8-byte frames/s, i.e. < 1 % of a core for the bit
count. Building the tables costs ~15 ms at import.
"""

from __future__ import annotations

__all__ = ["frame_bits", "message_bits", "measure_us_per_frame", "FIXED_TAIL_BITS"]

#: CRC delimiter + ACK slot + ACK delimiter + EOF (7) + intermission (3).
FIXED_TAIL_BITS = 13

_CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def _build_crc_byte_table() -> list[int]:
    """T[v] = (v(x) * x^15) mod P for every byte v: the classic byte-wise update is
    crc' = ((crc & 0x7F) << 8) ^ T[(crc >> 7) ^ byte] (cold path: headers only)."""
    table = []
    for v in range(256):
        crc = v << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY) if crc & 0x4000 else (crc << 1)
            crc &= 0x7FFF
        table.append(crc)
    return table


def _crc_byte(crc: int, byte: int) -> int:
    return ((crc & 0x7F) << 8) ^ _CRC_BYTE[(crc >> 7) ^ byte]


def _build_crc_position_tables() -> list[list[int]]:
    """For a data field of n bytes: row i (offset i << 8) holds byte i's CRC contribution
    b * x^(8 * (n - 1 - i) + 15) mod P, i.e. the CRC of that byte followed by n - 1 - i
    zero bytes. Index ``[n][(i << 8) | b]``; n = 0..8."""
    after = [list(_CRC_BYTE)]  # after[j][b]: CRC of byte b followed by j zero bytes
    for _ in range(7):
        after.append([_crc_byte(c, 0) for c in after[-1]])
    return [[c for i in range(n) for c in after[n - 1 - i]] for n in range(9)]


# Stuffing DFA. A run state is s = value * 5 + (run_length - 1), 10 states. The table
# rows are (stuff bits so far, s), so the running count lives in the row number and one
# lookup per byte does everything: row r = count * 10 + s, offset r * 256, and the entry
# is directly the next offset. The count is read back once at the end (row // 10).
# Counts are capped at 31; a legal classic frame has at most 29.
_MAX_COUNT = 31


def _bit_step(state: int, bit: int) -> tuple[int, int]:
    """One bit through the stuffing rule: (next state, stuff bits inserted)."""
    value, run = divmod(state, 5)
    run = run + 2 if bit == value else 1  # run length after this bit
    if run >= 5:  # insert the complement, which starts the next run (states 4, 9 are
        # unreachable: a run of 5 is always broken by a stuff bit)
        return (1 - bit) * 5, 1
    return bit * 5 + run - 1, 0


def _steps(nbits: int) -> list[tuple[int, int]]:
    """(state, nbits-wide chunk) -> (next state, stuff bits); index state << nbits | chunk."""
    if nbits == 1:
        return [_bit_step(s, b) for s in range(10) for b in (0, 1)]
    lo_bits = nbits // 2
    hi_bits = nbits - lo_bits
    hi, lo = _steps(hi_bits), _steps(lo_bits)
    out = []
    for s in range(10):
        for chunk in range(1 << nbits):
            mid, k1 = hi[(s << hi_bits) | (chunk >> lo_bits)]
            nxt, k2 = lo[(mid << lo_bits) | (chunk & ((1 << lo_bits) - 1))]
            out.append((nxt, k1 + k2))
    return out


def _build_dfa(nbits: int, out_width: int) -> list[int]:
    step = _steps(nbits)
    deltas = [(k * 10 + nxt) * out_width for nxt, k in step]
    table: list[int] = []
    for count in range(_MAX_COUNT + 1):
        if count + 2 <= _MAX_COUNT:  # at most 2 stuff bits per chunk of <= 8 bits
            row0 = count * 10 * out_width
            table += [row0 + d for d in deltas]
        else:
            table += [(min(count + k, _MAX_COUNT) * 10 + nxt) * out_width for nxt, k in step]
    return table


_CRC_BYTE = _build_crc_byte_table()
_CRC_AT = _build_crc_position_tables()
_CRC_AT8 = _CRC_AT[8]
_DFA8 = _build_dfa(8, 256)  # rows of 256, entries point at rows of 256
_DFA7 = _build_dfa(7, 1)  # rows of 128 (CRC tail), entries are plain row numbers

# Start state for the DFA pad: "one 0 seen" (value 0, run 1) = row 0; the pads 10101
# (standard, 5 bits) and 1 (extended, 1 bit) then end in state (1, 1) with no stuffing.
_STD_PAD = 0b10101 << 19
_EXT_PAD = 0b1 << 39

# (id, extended, remote, DLC code, data length) -> (header CRC followed by n zero bytes,
# DFA state after the header, bits of the frame without stuffing). A bus has a few dozen
# ids, so the bound only matters for fuzzing or a bus full of random extended ids.
_HEADER_CACHE_MAX = 4096
_header_cache: dict[int, tuple[int, int, int]] = {}


def _header(key: int, aid: int, is_extended: bool, is_remote: bool, code: int, n: int) -> tuple[int, int, int]:
    """Cold path of ``frame_bits``: the cache entry for one header and data length."""
    if is_extended:
        # SOF 0, ID-A, SRR 1, IDE 1, ID-B, RTR, r1 0, r0 0, DLC  (39 bits)
        bits = ((aid >> 18) << 27) | (0b11 << 25) | ((aid & 0x3FFFF) << 7) | (64 if is_remote else 0) | code
        dfa_bits, nbytes, base = _EXT_PAD | bits, 5, 54
    else:
        # SOF 0, ID 11, RTR, IDE 0, r0 0, DLC  (19 bits)
        bits = (aid << 7) | (64 if is_remote else 0) | code
        dfa_bits, nbytes, base = _STD_PAD | bits, 3, 34
    crc = 0
    st = 0
    for shift in range(8 * (nbytes - 1), -1, -8):
        crc = _crc_byte(crc, (bits >> shift) & 0xFF)
        st = _DFA8[st | ((dfa_bits >> shift) & 0xFF)]
    for _ in range(n):  # the data bytes' own contributions are added per frame
        crc = _crc_byte(crc, 0)
    hdr = (crc, st, base + 8 * n + FIXED_TAIL_BITS)
    if len(_header_cache) >= _HEADER_CACHE_MAX:
        _header_cache.clear()
    _header_cache[key] = hdr
    return hdr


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
        n = 0
    else:
        n = len(data)
        if n > 8:
            data = data[:8]
            n = 8
    code = (n if dlc is None else dlc) & 0xF
    if is_extended:
        aid = arbitration_id & 0x1FFFFFFF
        key = (((aid << 6) | 32 | (16 if is_remote else 0) | code) << 4) | n
    else:
        aid = arbitration_id & 0x7FF
        key = (((aid << 6) | (16 if is_remote else 0) | code) << 4) | n
    hdr = _header_cache.get(key)
    if hdr is None:
        hdr = _header(key, aid, is_extended, is_remote, code, n)
    crc, st, base = hdr
    dfa = _DFA8
    if n == 8:
        # unrolled: the common case, and the CRC lookups are independent of each other
        b0, b1, b2, b3, b4, b5, b6, b7 = data
        t = _CRC_AT8
        crc ^= (t[b0] ^ t[256 | b1] ^ t[512 | b2] ^ t[768 | b3]
                ^ t[1024 | b4] ^ t[1280 | b5] ^ t[1536 | b6] ^ t[1792 | b7])
        st = dfa[dfa[dfa[dfa[dfa[dfa[dfa[dfa[st | b0] | b1] | b2] | b3] | b4] | b5] | b6] | b7]
    elif n:
        t = _CRC_AT[n]
        i = 0
        for b in data:
            crc ^= t[i | b]
            st = dfa[st | b]
            i += 256
    # the 15 CRC bits are stuffed too: the top 8 through the byte table, the low 7
    # through the 7-bit table (rows of 128, hence >> 1)
    return base + _DFA7[(dfa[st | (crc >> 7)] >> 1) | (crc & 0x7F)] // 10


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


def measure_us_per_frame(n: int = 100_000, repeats: int = 5) -> dict[str, float]:
    """Microseconds per call for typical frames, best of ``repeats`` (a benchmark)."""
    import os
    import time

    out = {}
    for label, aid, ext, size in (
        ("std_8_bytes", 0x101, False, 8),
        ("std_0_bytes", 0x701, False, 0),
        ("ext_8_bytes", 0x18FF0001, True, 8),
    ):
        payloads = [os.urandom(size) for _ in range(1024)]
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            for i in range(n):
                frame_bits(aid, payloads[i & 1023], ext)
            best = min(best, time.perf_counter() - t0)
        # subtract the loop's own cost so the figure is the call alone
        t0 = time.perf_counter()
        for i in range(n):
            payloads[i & 1023]
        out[label] = (best - (time.perf_counter() - t0)) / n * 1e6
    return out
