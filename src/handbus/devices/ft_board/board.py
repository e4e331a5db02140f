"""Host driver of a NITTA-style 6-axis F/T amplifier board (docs/protocol.md "F/T amp board").

Bring-up: ``await board.configure()`` (serial -> calibration file, gain registers), then
``await board.start(sync=...)``; samples then arrive from the frame pump's callbacks,
are paired (A+B), converted to a wrench in N / N*m and handed to listeners.

A sample with a saturated gauge or the board fault bit is delivered with ``valid=False``
to listeners that asked for all samples, and to nobody else: ``latest_valid``, tare and
valid-only listeners never see it. A gauge is taken as saturated when the board flags it
*or* its count sits on a rail (0 or 4095), so a clipped reading is caught even if a
board forgot its flag.
"""

from __future__ import annotations

import logging
import numbers
from pathlib import Path
from typing import AsyncIterator, Callable

import can
import numpy as np

from handbus.devices.ft_board.assembly import FtCounters, SampleAssembler
from handbus.devices.ft_board.command_channel import subscribe_command_node
from handbus.devices.ft_board.conversion import WrenchConverter
from handbus.devices.ft_board.errors import CalibrationMismatch, InvalidArgument, NotConfigured, StreamError
from handbus.devices.ft_board.listeners import Collector, ListenerSet, iterate, progress_bar
from handbus.devices.ft_board.sample import FtSample, FtStatus
from handbus.errors import ConfigError, ProtocolError
from handbus.ft_calibration import Calibration, find_calibration
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import (
    ADC_BITS, ADC_MAX, CHANNELS, MAX_RATE_HZ, SATURATION_MASK, STATUS_FAULT, STATUS_SYNC_MODE,
    FtCommand, decode_sample_half,
)

log = logging.getLogger(__name__)

MIN_RATE_HZ = 1
MIN_GAIN_REGISTER, MAX_GAIN_REGISTER = 1, 0xFFFF

# saturation bit pattern -> per-gauge flags, built once instead of per sample
_SATURATED = tuple(tuple(bool(bits >> i & 1) for i in range(CHANNELS)) for bits in range(1 << CHANNELS))


class FtBoard:
    def __init__(self, pump, node_id: int, *, name: str, calibration: Calibration | None = None,
                 calibration_dir: Path | str | None = None, response_timeout_s: float = 0.3):
        self.name = name
        self.node_id = node_id
        self._pump = pump
        self._calibration = calibration
        self._calibration_dir = None if calibration_dir is None else Path(calibration_dir)
        self._sample_a_id = cob_id(Function.FT_SAMPLE_A, node_id)
        self._sample_b_id = cob_id(Function.FT_SAMPLE_B, node_id)
        self.counters = FtCounters()
        self._assembler = SampleAssembler(self.counters)
        self._converter: WrenchConverter | None = None
        self._listeners: ListenerSet[FtSample] = ListenerSet(name)
        self._streaming = False
        self._sync_stream = False     # streaming one sample per SYNC (started with sync=True)
        self.serial: int | None = None
        self.latest: FtSample | None = None
        self.latest_valid: FtSample | None = None
        self._commands, self._unsubscribers = subscribe_command_node(
            pump, node=name, command_id=cob_id(Function.FT_COMMAND, node_id),
            response_id=cob_id(Function.FT_RESPONSE, node_id), timeout_s=response_timeout_s,
            streams={self._sample_a_id: self._on_sample_a, self._sample_b_id: self._on_sample_b})

    def close(self) -> None:
        """Stop listening on the bus (the board itself keeps whatever state it has)."""
        while self._unsubscribers:
            self._unsubscribers.pop()()

    def __repr__(self) -> str:
        return f"FtBoard({self.name!r}, node {self.node_id}, serial {self.serial})"

    # -- state ----------------------------------------------------------------------------
    @property
    def configured(self) -> bool:
        return self._converter is not None

    @property
    def sync_stream(self) -> bool:
        """Streaming one sample per SYNC (as this driver started it)."""
        return self._streaming and self._sync_stream

    @property
    def streaming(self) -> bool:
        """Whether the stream is on, as far as this driver's commands (or READ_STATUS) know."""
        return self._streaming

    @property
    def fault(self) -> str | None:
        """Why the board's data cannot be trusted now, None when it can (handbus.devices.interfaces).

        Set while the latest sample carries the board fault bit (status bit 7). A missing
        node is the heartbeat monitor's business (handbus.devices.network), not this driver's.
        """
        latest = self.latest
        if latest is not None and latest.fault:
            return f"{self.name}: the board flags a fault in its samples (status bit 7)"
        return None

    @property
    def faulted(self) -> bool:
        return self.fault is not None

    @property
    def calibration(self) -> Calibration | None:
        return self._calibration

    @property
    def gain_registers(self) -> tuple[int, ...] | None:
        """The board's gain registers as last read or written; used in the conversion."""
        return None if self._converter is None else self._converter.gain_registers

    @property
    def tare_offset(self) -> np.ndarray:
        return self._require_converter("read the tare").tare.copy()

    @property
    def stray_responses(self) -> int:
        return self._commands.stray_responses

    # -- commands -------------------------------------------------------------------------
    async def read_serial(self) -> int:
        return await self._commands.request(FtCommand.READ_SERIAL)

    async def read_status(self) -> FtStatus:
        status = FtStatus.from_value(await self._commands.request(FtCommand.READ_STATUS))
        self._streaming = status.streaming
        return status

    async def start(self, sync: bool) -> None:
        """Start streaming: ``sync=True`` one sample per SYNC, False free-running at the set rate."""
        self._require_converter("start the stream")
        self._assembler.reset()  # a restarted stream may restart its sequence counter
        await self._commands.request(FtCommand.START_STREAM, 1 if sync else 0)
        self._streaming = True
        self._sync_stream = bool(sync)

    async def stop(self) -> None:
        await self._commands.request(FtCommand.STOP_STREAM)
        self._streaming = False
        self._sync_stream = False
        self._assembler.reset()

    async def set_rate(self, hz: int) -> int:
        """Free-running sample rate in Hz (whole number 1..2000); only while stopped."""
        if isinstance(hz, bool) or not isinstance(hz, numbers.Integral) or not MIN_RATE_HZ <= hz <= MAX_RATE_HZ:
            raise InvalidArgument(f"{self.name}: sample rate must be a whole number of Hz "
                                  f"{MIN_RATE_HZ}..{MAX_RATE_HZ}, got {hz!r}")
        return await self._commands.request(FtCommand.SET_RATE, 0, int(hz))

    async def read_gain(self, channel: int) -> int:
        """Gain register of ``channel`` (gain = register / 100)."""
        self._check_channel(channel)
        register = await self._commands.request(FtCommand.READ_GAIN, channel)
        if not MIN_GAIN_REGISTER <= register <= MAX_GAIN_REGISTER:
            raise ProtocolError(f"{self.name}: board reports gain register {register} on channel "
                                f"{channel}, outside {MIN_GAIN_REGISTER}..{MAX_GAIN_REGISTER}")
        return register

    async def read_gains(self) -> tuple[int, ...]:
        return tuple([await self.read_gain(channel) for channel in range(CHANNELS)])

    async def write_gain(self, channel: int, register: int) -> None:
        """Set a gain register (only while stopped); the conversion follows the new gain."""
        self._check_channel(channel)
        if (isinstance(register, bool) or not isinstance(register, numbers.Integral)
                or not MIN_GAIN_REGISTER <= register <= MAX_GAIN_REGISTER):
            raise InvalidArgument(f"{self.name}: gain register must be an integer "
                                  f"{MIN_GAIN_REGISTER}..{MAX_GAIN_REGISTER} (gain = register / 100), "
                                  f"got {register!r}")
        await self._commands.request(FtCommand.WRITE_GAIN, channel, int(register))
        if self._converter is not None:
            self._converter.with_gain(channel, int(register))

    async def write_gains(self, registers, *, sync: bool, rate_hz: int | None = None) -> None:
        """All six gain registers of a streaming board: stop the stream (the amp takes gains
        only while stopped), write them, and start it again (``sync``; free-running at
        ``rate_hz`` if given) whatever happened in between, so a refused register never
        leaves the board silent."""
        registers = tuple(registers)
        if len(registers) != CHANNELS:
            raise InvalidArgument(f"{self.name}: give {CHANNELS} gain registers, got {len(registers)}")
        await self.stop()
        try:
            for channel, register in enumerate(registers):
                await self.write_gain(channel, register)
        finally:
            if not sync and rate_hz is not None:
                await self.set_rate(rate_hz)
            await self.start(sync=sync)

    def _check_channel(self, channel: int) -> None:
        if isinstance(channel, bool) or not isinstance(channel, numbers.Integral) or not 0 <= channel < CHANNELS:
            raise InvalidArgument(f"{self.name}: gauge channel must be an integer 0..{CHANNELS - 1}, got {channel!r}")

    # -- bring-up -------------------------------------------------------------------------
    async def configure(self) -> None:
        """Read the serial, pick and check the calibration, read the actual gain registers.

        Also reads the status, so a board found already streaming is known to be. A stopped
        board whose gain registers differ from the calibration's gets the calibration's: the
        amp's gain registers are volatile (a reset restores the factory set), and the file is
        where `handctl calibrate ft` keeps the gains it tuned, with the excitation offsets
        measured at them. A board found streaming keeps its gains (they can only be written
        while stopped) and is converted with them.
        """
        serial = await self.read_serial()
        calibration = self._calibration
        if calibration is None:
            if self._calibration_dir is None:
                raise ConfigError(f"{self.name}: no calibration given and no calibration directory to "
                                  f"look for ft_{serial}.toml in: pass calibration= or calibration_dir=")
            calibration = find_calibration(self._calibration_dir, serial)
        if calibration.serial != serial:
            raise CalibrationMismatch(
                f"{self.name}: the board on node {self.node_id} reports serial {serial} but the "
                f"calibration {calibration.source} is for serial {calibration.serial}: use the file "
                f"of sensor {serial} (ft_{serial}.toml) or check which sensor is wired to this node")
        if calibration.adc_bits != ADC_BITS:
            raise CalibrationMismatch(
                f"{self.name}: calibration {calibration.source} is for a {calibration.adc_bits}-bit ADC, "
                f"the board has a {ADC_BITS}-bit ADC: fix adc_bits in the file")
        gains = await self.read_gains()
        await self.read_status()
        if gains != calibration.gain_registers and not self._streaming:
            log.info("%s: gain registers %s -> the calibration's %s", self.name, gains, calibration.gain_registers)
            for channel, (now, wanted) in enumerate(zip(gains, calibration.gain_registers)):
                if now != wanted:
                    await self._commands.request(FtCommand.WRITE_GAIN, channel, int(wanted))
            gains = await self.read_gains()
        if gains != calibration.gain_registers:
            log.info("%s: gain registers %s differ from the calibration's %s; converting with the "
                     "board's actual gains", self.name, gains, calibration.gain_registers)
        tare = None if self._converter is None else self._converter.tare
        converter = WrenchConverter(calibration, gains)
        if tare is not None and self._converter.calibration is calibration:
            converter.set_tare(tare)
        self._calibration = calibration
        self.serial = serial
        self._converter = converter

    async def use_calibration(self, calibration: Calibration) -> None:
        """Convert with ``calibration`` from now on (a new file from `handctl calibrate ft`,
        installed without a restart): checked against the board as configure() checks it
        (serial, ADC bits). The tare is cleared (it was made with the old calibration): tare
        again. On a refusal the previous calibration stays in use."""
        previous = self._calibration
        self._calibration = calibration
        try:
            await self.configure()
        except BaseException:
            self._calibration = previous
            raise

    def _require_converter(self, action: str) -> WrenchConverter:
        if self._converter is None:
            raise NotConfigured(f"{self.name}: cannot {action} before configure(): "
                                "await board.configure() first (reads serial and gains)")
        return self._converter

    # -- samples (hot path: runs in the pump callback) ------------------------------------
    def _on_sample_a(self, msg: can.Message) -> None:
        try:
            half = decode_sample_half(msg.data)
        except ProtocolError as exc:
            self.counters.malformed_frames += 1
            log.debug("%s: dropping malformed sample A: %s", self.name, exc)
            return
        self._assembler.on_a(half, msg.timestamp)

    def _on_sample_b(self, msg: can.Message) -> None:
        try:
            half_b = decode_sample_half(msg.data)
        except ProtocolError as exc:
            self.counters.malformed_frames += 1
            log.debug("%s: dropping malformed sample B: %s", self.name, exc)
            return
        whole = self._assembler.on_b(half_b)
        if whole is None:
            return
        half_a, timestamp = whole
        converter = self._converter
        if converter is None:
            self.counters.unconverted_samples += 1
            return
        counts = half_a.counts + half_b.counts
        status = half_a.status
        saturation = status & SATURATION_MASK
        if 0 in counts or ADC_MAX in counts:
            for gauge, count in enumerate(counts):
                if count == 0 or count == ADC_MAX:
                    saturation |= 1 << gauge
        fault = bool(status & STATUS_FAULT)
        valid = not saturation and not fault
        sample = FtSample(converter.wrench(counts), counts, _SATURATED[saturation], fault,
                          bool(status & STATUS_SYNC_MODE), valid, half_a.sequence, timestamp)
        counters = self.counters
        counters.samples += 1
        if saturation:
            counters.saturated_samples += 1
        if fault:
            counters.fault_samples += 1
        self.latest = sample
        if valid:
            self.latest_valid = sample
        self._listeners.dispatch(sample, valid)

    # -- consumers ------------------------------------------------------------------------
    def add_listener(self, callback: Callable[[FtSample], object], *, valid_only: bool = True):
        """Call ``callback(sample)`` for each sample (only valid ones unless valid_only=False).

        Runs in the event-loop thread inside the pump's dispatch: keep it short. Returns the
        callback, for ``remove_listener``.
        """
        return self._listeners.add(callback, valid_only=valid_only)

    def remove_listener(self, callback) -> None:
        self._listeners.remove(callback)

    @property
    def listener_errors(self) -> int:
        return self._listeners.errors

    def samples(self, *, valid_only: bool = True, maxlen: int = 1024) -> AsyncIterator[FtSample]:
        """``async for sample in board.samples()``; a slow consumer loses the oldest samples."""
        return iterate(self._listeners, valid_only=valid_only, maxlen=maxlen)

    # -- tare -----------------------------------------------------------------------------
    def set_tare(self, wrench) -> None:
        """Set the offset subtracted from every wrench (N, N*m); zeros to clear."""
        self._require_converter("set the tare").set_tare(np.asarray(wrench, dtype=float))

    def clear_tare(self) -> None:
        self.set_tare(np.zeros(6))

    async def tare(self, n: int = 100, *, progress: bool | None = None, timeout_s: float = 1.0) -> np.ndarray:
        """Average ``n`` valid samples (unloaded sensor) and subtract that from now on.

        ``timeout_s`` is how long without a valid sample before giving up. Returns the new
        offset (N, N*m).
        """
        converter = self._require_converter("tare")
        if not self._streaming:
            raise StreamError(f"{self.name}: cannot tare, the stream is not running: start the "
                              "stream first (await board.start(sync=...))")
        invalid_before = self.counters.saturated_samples + self.counters.fault_samples
        raw: list[np.ndarray] = []
        bar = progress_bar(progress, n, f"{self.name} tare")
        collector = Collector(self._listeners, n, valid_only=True, idle_timeout_s=timeout_s, progress_bar=bar)
        # Record the untared wrench as each sample arrives: the tare in force then is known.
        collect_raw = self._listeners.add(lambda s: raw.append(converter.untared(s.wrench)), valid_only=True)
        try:
            await collector.run(lambda got: self._stall_error("tare", got, n, timeout_s, invalid_before))
        finally:
            self._listeners.remove(collect_raw)
        offset = np.mean(raw[:n], axis=0)
        converter.set_tare(offset)
        return offset.copy()

    def _stall_error(self, what: str, got: int, n: int, timeout_s: float, invalid_before: int) -> StreamError:
        invalid = self.counters.saturated_samples + self.counters.fault_samples - invalid_before
        if invalid:
            why = (f"{invalid} samples arrived invalid (saturated gauge or board fault): unload the "
                   "sensor or lower the gain registers, and check the board's fault bit")
        else:
            why = ("samples stopped arriving: check the stream is running (in sync mode the rig must "
                   "send SYNC) and the board is powered and operational (NMT start)")
        return StreamError(f"{self.name}: {what} got {got} of {n} valid samples, then none for "
                           f"{timeout_s:g} s; {why}")
