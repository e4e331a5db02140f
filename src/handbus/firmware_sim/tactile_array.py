"""Emulated 86-taxel tactile array: one pressure image every 1/38.8 s of simulated time.

Each image is quantised to pressure codes (``pressure_lsb_pa`` per LSB, default
``PRESSURE_LSB_PA``; rounded, clipped to 0..255) and sent as 15 segments sharing one
wrapping image counter (docs/protocol.md "Tactile array"). The scan grid is ``k / 38.8`` s
on the simulated-time axis, computed from the integer k, so it never drifts. ``on_sim_step``
drives it in both clocks: in lock-step the runner calls it for every physics substep as well.

Commands share the F/T board's frame layout; the array knows START_STREAM (argument 0
only: it has no SYNC mode), STOP_STREAM, READ_SERIAL, READ_STATUS and READ_SCALE (its
LSB in whole Pa: a real sensor's range is built into it, so the host asks rather than
trusting a config file). Fault hooks: ``stick``, ``dead_taxels``, ``stuck_taxels``,
``clear_faults``; they model hardware and survive a reset.
"""

from __future__ import annotations

import logging
import numbers
from typing import Iterable

import numpy as np

from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import FtCommand, FtResult
from handbus.protocol.tactile import split_image
from handbus.protocol.tactile_layout import CODE_MAX, FRAME_RATE_HZ, PRESSURE_LSB_PA, PRESSURE_LSB_RANGE_PA, TAXEL_COUNT

from handbus.firmware_sim.command_node import CommandNode
from handbus.firmware_sim.sensor_sources import PressureSource, SampleClock

log = logging.getLogger(__name__)

STATUS_STREAMING = 0x01


def _whole_pa(name: str, pressure_lsb_pa) -> int:
    """``pressure_lsb_pa`` as the integer READ_SCALE can carry, or a ValueError saying why not."""
    is_number = isinstance(pressure_lsb_pa, numbers.Real) and not isinstance(pressure_lsb_pa, bool)
    lsb = float(pressure_lsb_pa) if is_number else float("nan")
    low, high = PRESSURE_LSB_RANGE_PA
    if not (lsb.is_integer() and low <= lsb <= high):
        raise ValueError(f"tactile array {name!r}: pressure_lsb_pa must be a whole number of Pa in "
                         f"{low}..{high} (READ_SCALE answers it as a u16), got {pressure_lsb_pa!r}")
    return int(lsb)


class TactileArrayFirmware(CommandNode):
    """Tactile array. The runner passes its serial and the pad's pressure source."""

    sync_order = 0
    kind = "tactile array"

    def __init__(
        self,
        name: str,
        node_id: int,
        serial: int,
        source: PressureSource,
        *,
        noise_pa: float = 0.0,
        pressure_lsb_pa: float = PRESSURE_LSB_PA,
        seed: int | None = None,
        heartbeat_ms: int = 100,
    ):
        super().__init__(name, node_id, serial, command=Function.TACTILE_COMMAND,
                         response=Function.TACTILE_RESPONSE, heartbeat_ms=heartbeat_ms)
        if noise_pa < 0:
            raise ValueError(f"tactile array {name!r}: noise_pa must be >= 0, got {noise_pa}")
        self.source = source
        self.noise_pa = float(noise_pa)
        self.pressure_lsb_pa = _whole_pa(name, pressure_lsb_pa)
        self.rng = np.random.default_rng(seed)
        self.images_sent = 0
        self._segment_id = cob_id(Function.TACTILE_SEGMENT, node_id)
        self._clock = SampleClock(FRAME_RATE_HZ)
        self._sim_time = 0.0  # last simulated time seen; physics starts at 0
        self._stuck = False
        self._dead = np.zeros(TAXEL_COUNT, dtype=bool)
        self._stuck_codes: dict[int, int] = {}  # taxel -> the code it reads whatever the load
        self._last_codes: bytes | None = None
        self.reset_application()

    def reset_application(self) -> None:
        self.streaming = False
        self.image_counter = 0
        self._clock.stop()

    @property
    def status_word(self) -> int:
        return STATUS_STREAMING if self.streaming else 0


    # -- scanning -----------------------------------------------------------------------
    def on_sim_step(self, sim_time: float) -> None:
        previous, self._sim_time = self._sim_time, sim_time
        if not (self.alive and self.operational and self.streaming):
            self._clock.stop()
            return
        if not self._clock.running:
            # The stream became active since the previous step: its grid starts there.
            self._clock.start(previous)
        for instant in self._clock.due(sim_time):
            self._send_image(instant)

    def quantise(self, pressure_pa: np.ndarray) -> bytes:
        """86 pressures (Pa) -> 86 pressure codes, with noise and dead taxels applied."""
        pressure = np.asarray(pressure_pa, dtype=float)
        if self.noise_pa:
            pressure = pressure + self.noise_pa * self.rng.standard_normal(TAXEL_COUNT)
        codes = np.clip(np.rint(pressure / self.pressure_lsb_pa), 0, CODE_MAX).astype(np.uint8)
        codes[self._dead] = 0
        for taxel, code in self._stuck_codes.items():
            codes[taxel] = code
        return codes.tobytes()

    def _send_image(self, sim_time: float) -> None:
        if self._stuck and self._last_codes is not None:
            codes = self._last_codes
        else:
            codes = self.quantise(self.source(sim_time))
            self._last_codes = codes
        for payload in split_image(self.image_counter, codes):
            self.transmit(self._segment_id, payload)
        self.image_counter = (self.image_counter + 1) & 0xFF
        self.images_sent += 1

    # -- commands (routing and answering: command_node.py) --------------------------------
    def _execute(self, command: int, argument: int, value: int) -> tuple[FtResult, int]:
        if command == FtCommand.START_STREAM:
            if argument != 0:  # the array free-runs at 38.8 Hz; it has no SYNC mode
                return FtResult.VALUE_OUT_OF_RANGE, self.status_word
            self.streaming = True
            return FtResult.OK, self.status_word
        if command == FtCommand.STOP_STREAM:
            self.streaming = False
            return FtResult.OK, self.status_word
        if command == FtCommand.READ_SERIAL:
            return FtResult.OK, self.serial
        if command == FtCommand.READ_STATUS:
            return FtResult.OK, self.status_word
        if command == FtCommand.READ_SCALE:
            return FtResult.OK, self.pressure_lsb_pa
        return FtResult.UNKNOWN_COMMAND, 0

    # -- fault injection ----------------------------------------------------------------
    def stick(self) -> None:
        """Stuck array: every further image repeats the last codes sent."""
        self._stuck = True

    def dead_taxels(self, indices: Iterable[int]) -> None:
        """Taxels at ``indices`` read zero pressure from now on (broken traces)."""
        idx = np.asarray(list(indices), dtype=int)
        bad = idx[(idx < 0) | (idx >= TAXEL_COUNT)]
        if bad.size:
            raise ValueError(f"tactile array {self.name!r}: taxel indices {bad.tolist()} out of range 0..{TAXEL_COUNT - 1}")
        self._dead[idx] = True

    def stuck_taxels(self, indices: Iterable[int], code: int = CODE_MAX) -> None:
        """Taxels at ``indices`` read ``code`` from now on whatever the load (a shorted element
        or a latched channel; the default 255 is a saturated taxel)."""
        idx = [int(i) for i in indices]
        bad = [i for i in idx if not 0 <= i < TAXEL_COUNT]
        if bad:
            raise ValueError(f"tactile array {self.name!r}: taxel indices {bad} out of range 0..{TAXEL_COUNT - 1}")
        if not 0 <= int(code) <= CODE_MAX:
            raise ValueError(f"tactile array {self.name!r}: stuck code {code} out of range 0..{CODE_MAX}")
        for i in idx:
            self._stuck_codes[i] = int(code)

    def clear_faults(self) -> None:
        self._stuck = False
        self._dead[:] = False
        self._stuck_codes.clear()
