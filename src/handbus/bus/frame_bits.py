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

- CRC-15 (poly 0x4599, init 0) one byte per lookup: the byte is folded into the table
  index, ``crc = F[crc ^ (byte << 7)]`` over a 32768-entry table. The header is 19
  (standard) or 39 (extended) bits, not whole bytes; it is padded in front with zero bits
  to 24/40, which leaves the CRC unchanged because the register starts at zero.
- Stuff bits by a DFA over (value of the current run, run length 1..5) x byte. The rows
  also carry the stuff bits counted so far (32 counts x 10 run states), so one lookup
  per byte, ``st = D[st | byte]``, is the whole step and the count is read back once.
  The 15 CRC bits go through the same table (8 bits) and a 7-bit one. For the DFA the
  header is padded with alternating bits ending in 1 instead, so the pad inserts no stuff
  bit and SOF (0) starts a fresh run.
- Headers (id, RTR, DLC) are cached after first use (standard: at most 2^16 entries;
  extended: a bounded cache).

Measured on the development box (CPython 3.11.7, one core of a shared 2-core VM, best of
5): 1.1-1.3 us per 8-byte standard data frame, 0.4-0.5 us per 0-byte one, 1.2-1.5 us
per 8-byte extended frame; ``measure_us_per_frame()`` re-measures. For scale: a 1 Mbit/s
bus carries at most ~9,000 8-byte frames/s, i.e. ~1 % of a core for the bit count. Building the
tables costs ~20 ms at import.
"""

from __future__ import annotations

__all__ = ["frame_bits", "message_bits", "measure_us_per_frame", "FIXED_TAIL_BITS"]

#: CRC delimiter + ACK slot + ACK delimiter + EOF (7) + intermission (3).
FIXED_TAIL_BITS = 13

_CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def _build_crc_table() -> list[int]:
    # T[v] = (v(x) * x^15) mod P for every byte v: the classic byte-wise update is
    # crc' = ((crc & 0x7F) << 8) ^ T[(crc >> 7) ^ byte]. Folding the byte into the index,
    # F[crc ^ (byte << 7)] gives the same in one lookup (32768 entries): the high 8 bits
    # of the index are (crc >> 7) ^ byte, the low 7 bits are crc & 0x7F.
    table = []
    for v in range(256):
        crc = v << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY) if crc & 0x4000 else (crc << 1)
            crc &= 0x7FFF
        table.append(crc)
    return [((v & 0x7F) << 8) ^ table[v >> 7] for v in range(1 << 15)]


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


_CRC = _build_crc_table()
_DFA8 = _build_dfa(8, 256)  # rows of 256, entries point at rows of 256
_DFA7 = _build_dfa(7, 1)  # rows of 128 (CRC tail), entries are plain row numbers

# Start state for the DFA pad: "one 0 seen" (value 0, run 1) = row 0; the pads 10101
# (standard, 5 bits) and 1 (extended, 1 bit) then end in state (1, 1) with no stuffing.
_STD_PAD = 0b10101 << 19
_EXT_PAD = 0b1 << 39

_std_header_cache: dict[int, tuple[int, int]] = {}
_EXT_CACHE_MAX = 4096
_ext_header_cache: dict[int, tuple[int, int]] = {}


def _header(crc_bits: int, dfa_bits: int, nbytes: int) -> tuple[int, int]:
    crc = 0
    st = 0
    for shift in range(8 * (nbytes - 1), -1, -8):
        crc = _CRC[crc ^ (((crc_bits >> shift) & 0xFF) << 7)]
        st = _DFA8[st | ((dfa_bits >> shift) & 0xFF)]
    return crc, st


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
    if is_extended:
        aid = arbitration_id & 0x1FFFFFFF
        key = (aid << 5) | (16 if is_remote else 0) | code
        hdr = _ext_header_cache.get(key)
        if hdr is None:
            # SOF 0, ID-A, SRR 1, IDE 1, ID-B, RTR, r1 0, r0 0, DLC  (39 bits)
            bits = (
                ((aid >> 18) << 27)
                | (0b11 << 25)
                | ((aid & 0x3FFFF) << 7)
                | (64 if is_remote else 0)
                | code
            )
            hdr = _header(bits, _EXT_PAD | bits, 5)
            if len(_ext_header_cache) >= _EXT_CACHE_MAX:
                _ext_header_cache.clear()
            _ext_header_cache[key] = hdr
        base = 54 + FIXED_TAIL_BITS
    else:
        key = ((arbitration_id & 0x7FF) << 5) | (16 if is_remote else 0) | code
        hdr = _std_header_cache.get(key)
        if hdr is None:
            # SOF 0, ID 11, RTR, IDE 0, r0 0, DLC  (19 bits)
            bits = ((key >> 5) << 7) | (64 if is_remote else 0) | code
            hdr = _header(bits, _STD_PAD | bits, 3)
            _std_header_cache[key] = hdr
        base = 34 + FIXED_TAIL_BITS
    crc, st = hdr
    crc_table, dfa = _CRC, _DFA8
    for b in data:
        crc = crc_table[crc ^ (b << 7)]
        st = dfa[st | b]
    # the 15 CRC bits are stuffed too: the top 8 through the byte table, the low 7
    # through the 7-bit table (rows of 128, hence >> 1)
    row = _DFA7[(dfa[st | (crc >> 7)] >> 1) | (crc & 0x7F)]
    return base + 8 * len(data) + row // 10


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
