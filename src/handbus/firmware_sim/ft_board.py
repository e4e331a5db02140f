"""Emulated NITTA-style F/T amp board: six strain-gauge channels behind a 12-bit ADC.

Signal chain (docs/protocol.md "F/T amp board"), the inverse of the host's::

    true wrench -> gauge = C^-1 wrench -> x gain (current registers) -> + excitation offset
    -> + noise -> 12-bit ADC (round, clip to 0..4095, flag saturation) -> counts

``calibration`` is the sensor's TRUE calibration; the host may hold a different (wrong,
stale) file and will then read wrong forces, exactly as with a real sensor.

Sampling: free-running at ``rate_hz`` on the simulated-time grid (``on_sim_step``), or one
sample per SYNC (``on_sync``). Samples flow only while NMT operational and streaming.
Fault hooks for tests and the rig's fault scenarios: ``stick``, ``saturate``,
``set_board_fault``, ``clear_faults``. Injected faults model the hardware, so they survive
a node reset; only ``clear_faults`` removes them.
"""

from __future__ import annotations

import logging

import numpy as np

from handbus.ft_calibration import Calibration
from handbus.protocol import ft_board as wire
from handbus.protocol.cob_id import SYNC_ID, Function, cob_id
from handbus.protocol.ft_board import FtCommand, FtResult

from handbus.firmware_sim.command_node import CommandNode
from handbus.firmware_sim.sensor_sources import SampleClock, WrenchSource

log = logging.getLogger(__name__)

STREAM_FREE_RUNNING = 0
STREAM_SYNC = 1
STATUS_STREAMING = 0x01
STATUS_SYNC_MODE = 0x02
class FtBoardFirmware(CommandNode):
    """F/T amp board. The runner passes the sensor's true calibration and its wrench source."""

    sync_order = 1
    kind = "F/T board"

    def __init__(
        self,
        name: str,
        node_id: int,
        serial: int,
        calibration: Calibration,
        source: WrenchSource,
        *,
        noise_counts: float = 0.3,
        seed: int | None = None,
        rate_hz: float = 1000.0,
        heartbeat_ms: int = 100,
    ):
        super().__init__(name, node_id, serial, command=Function.FT_COMMAND, response=Function.FT_RESPONSE,
                         heartbeat_ms=heartbeat_ms)
        if calibration.adc_bits != wire.ADC_BITS:
            raise ValueError(f"F/T board {name!r}: calibration {calibration.source} is for a {calibration.adc_bits}-bit ADC; the board has {wire.ADC_BITS} bits")
        if not 1 <= rate_hz <= wire.MAX_RATE_HZ:
            raise ValueError(f"F/T board {name!r}: rate {rate_hz} Hz out of range 1..{wire.MAX_RATE_HZ}")
        if noise_counts < 0:
            raise ValueError(f"F/T board {name!r}: noise_counts must be >= 0, got {noise_counts}")
        self.calibration = calibration
        self.source = source
        self.noise_counts = float(noise_counts)
        self.power_on_rate_hz = float(rate_hz)
        self.rng = np.random.default_rng(seed)
        self.samples_sent = 0
        self._sample_a_id = cob_id(Function.FT_SAMPLE_A, node_id)
        self._sample_b_id = cob_id(Function.FT_SAMPLE_B, node_id)
        self._lsb_volts = calibration.lsb_volts
        self._adc_max = calibration.adc_max
        self._clock = SampleClock(rate_hz)
        self._sim_time = 0.0  # last simulated time seen; physics starts at 0
        # Faults (hardware: not reset by reset_application).
        self._stuck = False
        self._forced: dict[int, int] = {}  # channel -> forced count (0 or ADC max)
        self._board_fault = False
        self._last: tuple[list[int], int] | None = None  # last (counts, saturation bits)
        self.reset_application()

    # -- application state --------------------------------------------------------------
    def reset_application(self) -> None:
        self.gain_registers = np.asarray(self.calibration.gain_registers, dtype=np.int64)
        self.rate_hz = self.power_on_rate_hz
        self.streaming = False
        self.sync_mode = False
        self.sequence = 0
        self._clock.rate_hz = self.rate_hz

    @property
    def gains(self) -> np.ndarray:
        return self.gain_registers / wire.GAIN_REGISTER_SCALE

    @property
    def status_word(self) -> int:
        return (STATUS_STREAMING if self.streaming else 0) | (STATUS_SYNC_MODE if self.sync_mode else 0)


    # -- wiring -------------------------------------------------------------------------
    def rx_ids(self):
        # SYNC is listed so the runner knows this node consumes it; the sample itself is
        # taken in on_sync, which the runner calls (node.py hook order).
        return (*super().rx_ids(), SYNC_ID)

    # -- sampling -----------------------------------------------------------------------
    def on_sim_step(self, sim_time: float) -> None:
        previous, self._sim_time = self._sim_time, sim_time
        # sync_mode first: in sync mode (the reference rig) that settles it without the
        # alive/operational properties, at every substep
        if self.sync_mode or not (self.alive and self.operational and self.streaming):
            self._clock.stop()
            return
        if not self._clock.running:
            # The stream became active since the previous step: its grid starts there.
            self._clock.start(previous)
        for instant in self._clock.due(sim_time):
            self._send_sample(instant)

    def on_sync(self, counter: int | None, sim_time: float) -> None:
        if self.alive and self.operational and self.streaming and self.sync_mode:
            self._send_sample(sim_time)

    def convert(self, wrench: np.ndarray) -> tuple[np.ndarray, int]:
        """One ADC conversion of ``wrench``: (6,) counts and the saturation bits 0-5."""
        counts, saturation = self._convert(wrench)
        return np.asarray(counts, dtype=np.int64), saturation

    def _convert(self, wrench: np.ndarray) -> tuple[list[int], int]:
        """``convert`` with the counts as a list: the ADC step (round, clip, flag) runs on six
        Python floats, ~4x cheaper than the numpy calls on 6-element arrays it replaces,
        and gives the same integers (round() rounds half to even like np.rint)."""
        volts = self.calibration.wrench_to_volts(wrench, self.gains)
        noise = self.rng.standard_normal(6)
        lsb, sigma, adc_max = self._lsb_volts, self.noise_counts, self._adc_max
        counts: list[int] = []
        saturation = 0
        try:
            # volts / lsb + sigma * noise, elementwise as numpy would (same IEEE operations)
            for channel, (v, z) in enumerate(zip(volts.tolist(), noise.tolist())):
                count = round(v / lsb + sigma * z)
                if count < 0:
                    count = 0
                    saturation |= 1 << channel
                elif count > adc_max:
                    count = adc_max
                    saturation |= 1 << channel
                counts.append(count)
        except (ValueError, OverflowError):  # NaN or inf: keep what the numpy chain did
            return self._convert_numpy(volts / lsb + sigma * noise)
        for channel, rail in self._forced.items():
            counts[channel] = rail
            saturation |= 1 << channel
        return counts, saturation

    def _convert_numpy(self, analog: np.ndarray) -> tuple[list[int], int]:
        counts = np.rint(analog)
        clipped = (counts < 0) | (counts > self._adc_max)
        counts = np.clip(counts, 0, self._adc_max).astype(np.int64)
        for channel, rail in self._forced.items():
            counts[channel] = rail
            clipped[channel] = True
        saturation = int(np.dot(clipped, 1 << np.arange(6)))
        return counts.tolist(), saturation

    def _send_sample(self, sim_time: float) -> None:
        if self._stuck and self._last is not None:
            counts, saturation = self._last
        else:
            counts, saturation = self._convert(self.source(sim_time))
            self._last = (counts, saturation)
        status = saturation | (wire.STATUS_SYNC_MODE if self.sync_mode else 0) | (wire.STATUS_FAULT if self._board_fault else 0)
        c = counts
        self.transmit(self._sample_a_id, wire.encode_sample_half(c[0], c[1], c[2], self.sequence, status))
        self.transmit(self._sample_b_id, wire.encode_sample_half(c[3], c[4], c[5], self.sequence, status))
        self.sequence = (self.sequence + 1) & 0xFF
        self.samples_sent += 1

    # -- commands (routing and answering: command_node.py) --------------------------------
    def _execute(self, command: int, argument: int, value: int) -> tuple[FtResult, int]:
        if command == FtCommand.START_STREAM:
            if argument not in (STREAM_FREE_RUNNING, STREAM_SYNC):
                return FtResult.VALUE_OUT_OF_RANGE, self.status_word
            self.streaming, self.sync_mode = True, argument == STREAM_SYNC
            return FtResult.OK, self.status_word
        if command == FtCommand.STOP_STREAM:
            self.streaming = self.sync_mode = False
            return FtResult.OK, self.status_word
        if command == FtCommand.SET_RATE:
            if self.streaming:
                return FtResult.BUSY_STREAMING, int(self.rate_hz)
            if not 1 <= value <= wire.MAX_RATE_HZ:
                return FtResult.VALUE_OUT_OF_RANGE, int(self.rate_hz)
            self.rate_hz = float(value)
            self._clock.rate_hz = self.rate_hz
            return FtResult.OK, value
        if command in (FtCommand.READ_GAIN, FtCommand.WRITE_GAIN):
            if not 0 <= argument < wire.CHANNELS:
                return FtResult.BAD_CHANNEL, 0
            if command == FtCommand.WRITE_GAIN:
                if self.streaming:
                    return FtResult.BUSY_STREAMING, int(self.gain_registers[argument])
                if not 1 <= value <= 0xFFFF:
                    return FtResult.VALUE_OUT_OF_RANGE, int(self.gain_registers[argument])
                self.gain_registers[argument] = value
            return FtResult.OK, int(self.gain_registers[argument])
        if command == FtCommand.READ_SERIAL:
            return FtResult.OK, self.serial
        if command == FtCommand.READ_STATUS:
            return FtResult.OK, self.status_word
        return FtResult.UNKNOWN_COMMAND, 0

    # -- fault injection ----------------------------------------------------------------
    def stick(self) -> None:
        """Stuck sensor: every further sample repeats the last counts and flags sent."""
        self._stuck = True

    def saturate(self, channel: int, high: bool = True) -> None:
        """Force gauge ``channel`` to the top (``high``) or bottom ADC rail, flagged saturated."""
        if not 0 <= channel < wire.CHANNELS:
            raise ValueError(f"F/T board {self.name!r}: channel {channel} out of range 0..{wire.CHANNELS - 1}")
        self._forced[channel] = self._adc_max if high else 0

    def set_board_fault(self, fault: bool = True) -> None:
        """Raise (or drop) the board-fault bit 7 in every sample's status byte."""
        self._board_fault = bool(fault)

    def clear_faults(self) -> None:
        self._stuck = False
        self._forced.clear()
        self._board_fault = False
