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

Speed: this runs for every frame in and out of the pump, so it is table driven, and
shaped for CPython: what costs there is arithmetic on ints above 256 (each result is a new
object) and Python calls, not table lookups (a lookup returns an existing object).

- CRC-15 (poly 0x4599, init 0) is linear over GF(2) and the register starts at zero, so
  CRC(header | data) = CRC(header | n zero bytes) ^ CRC(data), and CRC(data) is the XOR
  of each byte's own contribution, ``b * x^(8 * bytes_after + 15) mod P``: one lookup in
  a 256-entry table per byte position (36 tables for n = 1..8) and one XOR. The header
  part is cached per (id, flags, DLC, n). The header is 19 (standard) or 39 (extended)
  bits, padded in front with zero bits to 24/40, which leaves the CRC unchanged because
  the register starts at zero; the cold path computes it with the classic byte table.
- Stuff bits by a DFA over (value of the current run, run length 1..5) x byte. A state
  also carries the stuff bits counted so far (32 counts x 10 run states = 320 states), and
  each state is a list whose entry ``[byte]`` *is* the next state's list, so a byte costs
  one subscript and no arithmetic: ``state = state[byte]``. ``state[256]`` takes the last
  7 CRC bits and holds the final stuff count. For the DFA the header is
  padded with alternating bits ending in 1 instead, so the pad inserts no stuff bit and
  SOF (0) starts a fresh run.
- 8-byte frames (F/T samples, most PDOs) take an unrolled path; other lengths a loop.
- Headers (id, RTR, DLC, data length) are cached after first use in one bounded dict.
- ``batch_bits`` does a whole receive batch in one call (the pump's hot path).

Measured with valgrind (instructions per 8-byte standard frame: deterministic, unlike
wall time on the shared VM): 12.7k per ``frame_bits`` call with the previous version (a
32768-entry CRC table folded with the byte, an int-offset DFA; also 1.2 last-level cache
misses per frame, the ~4 MB of tables did not stay cached), 8.1k now, 5.3k per frame
inside ``batch_bits``. ``measure_us_per_frame()`` gives wall time. For scale: a 1 Mbit/s
bus carries at most ~9,000 8-byte frames/s. Building the tables costs ~30 ms at import.
"""

from __future__ import annotations

__all__ = ["frame_bits", "message_bits", "batch_bits", "measure_us_per_frame", "FIXED_TAIL_BITS"]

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


_CRC_BYTE = _build_crc_byte_table()


def _crc_byte(crc: int, byte: int) -> int:
    return ((crc & 0x7F) << 8) ^ _CRC_BYTE[(crc >> 7) ^ byte]


def _build_crc_position_tables() -> list[list[list[int]]]:
    """[n][i][b]: byte b's CRC contribution at position i of an n-byte data field, i.e.
    the CRC of b followed by n - 1 - i zero bytes (n = 0..8)."""
    after = [list(_CRC_BYTE)]  # after[j][b]: CRC of byte b followed by j zero bytes
    for _ in range(7):
        after.append([_crc_byte(c, 0) for c in after[-1]])
    return [[after[n - 1 - i] for i in range(n)] for n in range(9)]


# Stuffing DFA. A run state is s = value * 5 + (run_length - 1), 10 states; with the
# stuff bits counted so far, state r = count * 10 + s (see the module docstring).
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


def _build_dfa() -> list[list]:
    """The 320 DFA states: state[b] = next state after byte b (b < 256); state[256][c] =
    final stuff count after the last 7 CRC bits c (c < 128; a second subscript is cheaper
    than computing 256 + c)."""
    step8, step7 = _steps(8), _steps(7)
    states: list[list] = [[None] * 257 for _ in range((_MAX_COUNT + 1) * 10)]
    for r, state in enumerate(states):
        count, s = divmod(r, 10)
        for b in range(256):
            nxt, k = step8[(s << 8) | b]
            state[b] = states[min(count + k, _MAX_COUNT) * 10 + nxt]
        state[256] = [min(count + step7[(s << 7) | c][1], _MAX_COUNT) for c in range(128)]
    return states


_CRC_AT = _build_crc_position_tables()
_DFA = _build_dfa()
# Start state for the DFA pad: "one 0 seen" (value 0, run 1, no stuff bits) = state 0; the
# pads 10101 (standard, 5 bits) and 1 (extended, 1 bit) then end in state (1, 1) with no
# stuffing.
_DFA_START = _DFA[0]
_STD_PAD = 0b10101 << 19
_EXT_PAD = 0b1 << 39

# (id, extended, remote, DLC code, data length) -> (CRC of the header followed by n zero
# bytes, DFA state after the header, bits of the frame without stuffing). A bus has a few
# dozen ids, so the bound only matters for fuzzing or a bus full of random extended ids.
_HEADER_CACHE_MAX = 4096
_header_cache: dict[int, tuple[int, list, int]] = {}
# The same entries for the one shape that is most of the traffic (standard id, data frame,
# DLC 8, 8 bytes: F/T samples, PDOs), keyed by the arbitration id as given: batch_bits
# finds them without computing a key.
_std8_cache: dict[int, tuple[int, list, int]] = {}


def _header(key: int, aid: int, is_extended: bool, is_remote: bool, code: int, n: int) -> tuple[int, list, int]:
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
    state = _DFA_START
    for shift in range(8 * (nbytes - 1), -1, -8):
        crc = _crc_byte(crc, (bits >> shift) & 0xFF)
        state = state[(dfa_bits >> shift) & 0xFF]
    for _ in range(n):  # the data bytes' own contributions are added per frame
        crc = _crc_byte(crc, 0)
    hdr = (crc, state, base + 8 * n + FIXED_TAIL_BITS)
    if len(_header_cache) >= _HEADER_CACHE_MAX:
        _header_cache.clear()
    _header_cache[key] = hdr
    return hdr


def _std8_header(arbitration_id: int) -> tuple[int, list, int]:
    """The header entry of a standard 8-byte data frame with DLC 8, into ``_std8_cache``."""
    aid = arbitration_id & 0x7FF
    key = (((aid << 6) | 8) << 4) | 8
    hdr = _header_cache.get(key) or _header(key, aid, False, False, 8, 8)
    if len(_std8_cache) >= _HEADER_CACHE_MAX:
        _std8_cache.clear()
    _std8_cache[arbitration_id] = hdr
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
    crc, state, base = hdr
    if n == 8:
        # unrolled: the common case
        t0, t1, t2, t3, t4, t5, t6, t7 = _CRC_AT[8]
        b0, b1, b2, b3, b4, b5, b6, b7 = data
        crc ^= t0[b0] ^ t1[b1] ^ t2[b2] ^ t3[b3] ^ t4[b4] ^ t5[b5] ^ t6[b6] ^ t7[b7]
        state = state[b0][b1][b2][b3][b4][b5][b6][b7]
    elif n:
        for t, b in zip(_CRC_AT[n], data):
            crc ^= t[b]
            state = state[b]
    # the 15 CRC bits are stuffed too: the top 8 as a byte, the low 7 give the final count
    return base + state[crc >> 7][256][crc & 0x7F]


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


def batch_bits(messages) -> list[int]:
    """``message_bits`` of every message of a batch, in one call: the pump's hot path.

    One Python call per batch instead of one per frame, the tables bound to locals once,
    and the classic data frame with a cached header done inline; everything else (remote,
    FD, error frames, a header not cached yet, odd data) goes through ``message_bits``.
    Raises on an object that is not a message (the pump then falls back frame by frame).
    """
    out: list[int] = []
    append = out.append
    get = _std8_cache.get
    t0, t1, t2, t3, t4, t5, t6, t7 = _CRC_AT[8]
    for msg in messages:
        data = msg.data
        if (len(data) == 8 and msg.dlc == 8 and not msg.is_extended_id and not msg.is_remote_frame
                and not msg.is_error_frame and not msg.is_fd):
            hdr = get(msg.arbitration_id)
            if hdr is None:
                hdr = _std8_header(msg.arbitration_id)
            crc, state, base = hdr  # then the same steps as frame_bits
            b0, b1, b2, b3, b4, b5, b6, b7 = data
            crc ^= t0[b0] ^ t1[b1] ^ t2[b2] ^ t3[b3] ^ t4[b4] ^ t5[b5] ^ t6[b6] ^ t7[b7]
            append(base + state[b0][b1][b2][b3][b4][b5][b6][b7][crc >> 7][256][crc & 0x7F])
            continue
        append(message_bits(msg))  # anything else
    return out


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
