"""Host driver of an 86-taxel tactile array (docs/protocol.md "Tactile array").

Segments arrive from the frame pump's callback and are reassembled into whole images
(``assembly``); each whole image is converted to pressure in Pa (baseline subtracted),
total normal force and centre of pressure, and handed to listeners. Torn images are never
passed on.

Bring-up: ``await array.configure()`` reads the serial and the array's pressure LSB
(READ_SCALE): the sensor's range is built into it, so the host asks instead of trusting a
config file. Until then, and for older firmware that answers READ_SCALE with
UNKNOWN_COMMAND, codes are taken at the default 0.5 kPa (``PRESSURE_LSB_PA``).
"""

from __future__ import annotations

import logging
from typing import AsyncIterator, Callable, NamedTuple

import can
import numpy as np

from handbus.devices.ft_board.command_channel import CommandChannel, subscribe_command_node
from handbus.devices.ft_board.listeners import Collector, ListenerSet, iterate, progress_bar
from handbus.devices.tactile.assembly import ImageAssembler, TactileCounters
from handbus.devices.tactile.errors import CommandRejected, StreamError, TactileError
from handbus.devices.tactile.image import DEFAULT_COP_MIN_FORCE_N, TactileImage, make_image, raw_pressure
from handbus.errors import ProtocolError
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import FtCommand, FtResult
from handbus.protocol.tactile import decode_segment
from handbus.protocol.tactile_layout import CODE_MAX, PRESSURE_LSB_PA, PRESSURE_LSB_RANGE_PA, TAXEL_COUNT

log = logging.getLogger(__name__)


async def request_pressure_lsb(channel: CommandChannel, name: str) -> float:
    """An array's Pa per code (READ_SCALE) on its command ``channel``.

    Firmware older than READ_SCALE answers UNKNOWN_COMMAND: it is a 0.5 kPa array, the
    default. Any other failure (timeout, other rejection) raises, as READ_SERIAL's does; so
    does a value READ_SCALE cannot mean (outside PRESSURE_LSB_RANGE_PA)."""
    try:
        value = await channel.request(FtCommand.READ_SCALE)
    except CommandRejected as exc:
        if exc.result != FtResult.UNKNOWN_COMMAND:
            raise
        log.info("%s: no READ_SCALE (older firmware): taking the default %g Pa per code", name, PRESSURE_LSB_PA)
        return PRESSURE_LSB_PA
    low, high = PRESSURE_LSB_RANGE_PA
    if not low <= value <= high:
        raise TactileError(f"{name}: READ_SCALE answered {value} Pa per code, outside "
                           f"{low}..{high}: the array's firmware is misconfigured (its LSB must be "
                           "a whole number of Pa it can send as a u16); images not converted with it")
    return float(value)



class TactileStatus(NamedTuple):
    """READ_STATUS answer: bit 0 streaming, bit 1 sync mode (same layout as the F/T board)."""

    streaming: bool
    sync_mode: bool

    @classmethod
    def from_value(cls, value: int) -> "TactileStatus":
        return cls(bool(value & 0x01), bool(value & 0x02))


class TactileArray:
    def __init__(self, pump, node_id: int, *, name: str, response_timeout_s: float = 0.3,
                 cop_min_force_n: float = DEFAULT_COP_MIN_FORCE_N):
        self.name = name
        self.node_id = node_id
        self.cop_min_force_n = float(cop_min_force_n)
        self.counters = TactileCounters()
        self._assembler = ImageAssembler(self.counters)
        self._listeners: ListenerSet[TactileImage] = ListenerSet(name)
        self._baseline: np.ndarray | None = None
        self._streaming = False
        self.latest: TactileImage | None = None
        #: Pa per pressure code: the default until read_pressure_lsb() (configure) asks the array.
        self.pressure_lsb_pa = PRESSURE_LSB_PA
        self.serial: int | None = None
        self._segment_id = cob_id(Function.TACTILE_SEGMENT, node_id)
        self._commands, self._unsubscribers = subscribe_command_node(
            pump, node=name, command_id=cob_id(Function.TACTILE_COMMAND, node_id),
            response_id=cob_id(Function.TACTILE_RESPONSE, node_id), timeout_s=response_timeout_s,
            streams={self._segment_id: self._on_segment})

    def close(self) -> None:
        """Stop listening on the bus."""
        while self._unsubscribers:
            self._unsubscribers.pop()()

    def __repr__(self) -> str:
        return f"TactileArray({self.name!r}, node {self.node_id})"

    @property
    def streaming(self) -> bool:
        """Whether the stream is on, as far as this driver's commands (or READ_STATUS) know."""
        return self._streaming

    @property
    def fault(self) -> str | None:
        """Always None: the array's protocol has no fault flag (handbus.devices.interfaces.Faultable);
        a missing node is the heartbeat monitor's business (handbus.devices.network)."""
        return None

    @property
    def faulted(self) -> bool:
        return False

    @property
    def stray_responses(self) -> int:
        return self._commands.stray_responses

    # -- commands -------------------------------------------------------------------------
    async def configure(self) -> None:
        """Bring-up: the serial, then the pressure LSB every code is converted with."""
        await self.read_serial()
        await self.read_pressure_lsb()

    async def read_serial(self) -> int:
        self.serial = await self._commands.request(FtCommand.READ_SERIAL)
        return self.serial

    async def read_pressure_lsb(self) -> float:
        """Ask the array its Pa per code (:func:`request_pressure_lsb`) and convert with it
        from now on; on an error the LSB held so far stays."""
        self.pressure_lsb_pa = await request_pressure_lsb(self._commands, self.name)
        return self.pressure_lsb_pa

    @property
    def pressure_range_pa(self) -> float:
        """The top code's pressure (Pa): 255 x the LSB."""
        return CODE_MAX * self.pressure_lsb_pa

    async def read_status(self) -> TactileStatus:
        status = TactileStatus.from_value(await self._commands.request(FtCommand.READ_STATUS))
        self._streaming = status.streaming
        return status

    async def start(self) -> None:
        self._assembler.reset()  # a restarted stream may restart its image counter
        await self._commands.request(FtCommand.START_STREAM)
        self._streaming = True

    async def stop(self) -> None:
        await self._commands.request(FtCommand.STOP_STREAM)
        self._streaming = False
        self._assembler.reset()

    # -- images (hot path: runs in the pump callback) -------------------------------------
    def _on_segment(self, msg: can.Message) -> None:
        try:
            segment = decode_segment(msg.data)
        except ProtocolError as exc:
            self.counters.malformed_frames += 1
            log.debug("%s: dropping malformed segment: %s", self.name, exc)
            return
        whole = self._assembler.on_segment(segment, msg.timestamp)
        if whole is None:
            return
        image = make_image(*whole, self._baseline, self.cop_min_force_n, self.pressure_lsb_pa)
        self.latest = image
        self._listeners.dispatch(image)

    # -- consumers ------------------------------------------------------------------------
    def add_listener(self, callback: Callable[[TactileImage], object]):
        """Call ``callback(image)`` for every whole image, in the event-loop thread; keep it short."""
        return self._listeners.add(callback)

    def remove_listener(self, callback) -> None:
        self._listeners.remove(callback)

    @property
    def listener_errors(self) -> int:
        return self._listeners.errors

    def images(self, *, maxlen: int = 64) -> AsyncIterator[TactileImage]:
        """``async for image in array.images()``; a slow consumer loses the oldest images."""
        return iterate(self._listeners, valid_only=False, maxlen=maxlen)

    # -- baseline -------------------------------------------------------------------------
    @property
    def baseline(self) -> np.ndarray | None:
        """Per-taxel pressure (Pa) subtracted from every image, None when not set."""
        return None if self._baseline is None else self._baseline.copy()

    def set_baseline(self, baseline) -> None:
        if baseline is None:
            self._baseline = None
            return
        baseline = np.array(baseline, dtype=float)
        if baseline.shape != (TAXEL_COUNT,) or not np.all(np.isfinite(baseline)):
            raise ValueError(f"{self.name}: baseline must be {TAXEL_COUNT} finite pressures in Pa, "
                             f"got shape {baseline.shape}")
        self._baseline = baseline

    def clear_baseline(self) -> None:
        self._baseline = None

    async def capture_baseline(self, n: int = 10, progress: bool | None = None, *,
                               timeout_s: float = 1.0) -> np.ndarray:
        """Mean raw pressure of ``n`` whole images (unloaded pad) becomes the baseline.

        ``timeout_s`` is how long without a whole image before giving up. Returns it (Pa).
        """
        if not self._streaming:
            raise StreamError(f"{self.name}: cannot capture a baseline, the stream is not running: "
                              "start the stream first (await array.start())")
        torn_before = self.counters.torn_images
        bar = progress_bar(progress, n, f"{self.name} baseline")
        collector = Collector(self._listeners, n, valid_only=False, idle_timeout_s=timeout_s, progress_bar=bar)

        def stalled(got: int) -> StreamError:
            torn = self.counters.torn_images - torn_before
            why = (f"{torn} images arrived torn (segments lost: check bus load and errors)" if torn else
                   "images stopped arriving: check the stream is running (in lock-step the rig must "
                   "send SYNC) and the array is powered and operational (NMT start)")
            return StreamError(f"{self.name}: baseline got {got} of {n} whole images, then none for "
                               f"{timeout_s:g} s; {why}")

        images = await collector.run(stalled)
        baseline = np.mean([raw_pressure(image.codes, self.pressure_lsb_pa) for image in images], axis=0)
        self._baseline = baseline
        return baseline.copy()
