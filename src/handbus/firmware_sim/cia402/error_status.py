"""Error bookkeeping of a drive: error register 0x1001, error code 0x603F, EMCY frames.

CiA 301 section 7.2.7: an EMCY is sent when an error occurs (its code, the error register
after it was recorded) and when an error goes away ("error reset", code 0x0000, the
register of what remains). The register bits follow the code's class (CiA 301 table 48):
bit 0 generic (set while any error is active), 1 current, 2 voltage, 3 temperature,
4 communication, 5 device profile, 7 manufacturer.
"""

from __future__ import annotations

from typing import Callable

from handbus.protocol.emcy import EmcyCode, encode_emcy

GENERIC_BIT = 0x01


def register_bits(code: int) -> int:
    """Error register bits an error code sets (besides the generic bit)."""
    group = code >> 12
    if group == 0x2:
        return 0x02  # current
    if group == 0x3:
        return 0x04  # voltage
    if group == 0x4:
        return 0x08  # temperature
    if group == 0x8:
        return 0x10  # communication (CAN overrun, PDO length, RPDO timeout...)
    if group == 0x7 or group == 0x6 or group == 0x5:
        return 0x20  # device profile specific
    if code >> 8 == 0xFF:
        return 0x80  # manufacturer specific
    return 0x00


class ErrorStatus:
    """Active errors by code, in the order they occurred; ``send`` emits an EMCY payload."""

    def __init__(self, send: Callable[[bytes], None]):
        self._send = send
        self.active: dict[int, bool] = {}   # code -> is a fault (cleared by fault reset)
        self.emcy_sent = 0

    def reset(self) -> None:
        self.active.clear()

    @property
    def register(self) -> int:
        reg = 0
        for code in self.active:
            reg |= GENERIC_BIT | register_bits(code)
        return reg

    @property
    def error_code(self) -> int:
        """0x603F: the most recent active error, 0 when none is active."""
        return next(reversed(self.active), EmcyCode.NO_ERROR)

    @property
    def warning(self) -> bool:
        """An error is active that is not a fault (statusword bit 7)."""
        return any(not fault for fault in self.active.values())

    def raise_error(self, code: int, *, fault: bool, manufacturer: bytes = b"") -> None:
        """Record an error; its EMCY goes out when it becomes active (CiA 301: an EMCY marks
        a change of error state, so a stream of bad frames does not flood the bus)."""
        if code in self.active:
            self.active[code] = self.active[code] or fault
            return
        self.active[code] = fault
        self._emit(code, manufacturer)

    def clear(self, code: int) -> None:
        if self.active.pop(code, None) is not None:
            self._emit(EmcyCode.NO_ERROR)

    def clear_faults(self) -> None:
        faults = [code for code, fault in self.active.items() if fault]
        for code in faults:
            del self.active[code]
        if faults:
            self._emit(EmcyCode.NO_ERROR)

    def _emit(self, code: int, manufacturer: bytes = b"") -> None:
        self.emcy_sent += 1
        self._send(encode_emcy(code, self.register, manufacturer))
