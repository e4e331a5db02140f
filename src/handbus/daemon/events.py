"""Events: what happened on the rig that a client should hear about once, not poll for.

Kinds (topics events/<kind>, api/topics.py EVENT_KINDS): ``fault`` (a device faulted,
with the reason; device ``bus`` for a bus off), ``emcy`` (an EMCY frame from a drive,
decoded; published before the ``fault`` it causes), ``bus_error`` (an error frame or a new
transmit drop on the bus), ``overrun`` (control periods whose work took longer than the
period, reported at most once a second with the count since the last report), ``state``
(every state change), ``recorder`` (the recorder is behind: it says so instead of dropping
silently). Each event: {"kind", "time" (unix s), "t" (rig time, s), ...fields}.

What faults the rig (the daemon stops every axis, then waits for ``reset``): a drive fault,
any EMCY with a non-zero code (the driver latches it, even a warning such as 0x8210 that
the drive itself only flags; the drive's error-reset EMCY 0x0000 does not unlatch it), a
sensor fault or lost heartbeat, and a bus off. Other error frames (error passive, protocol
violations...) and transmit drops are reported only.

Driver callbacks run inside the frame pump's dispatch: they only hand the event on
(``emit`` queues it); the daemon reacts to faults from its own task.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

from handbus.devices.network.emcy import describe_emcy
from handbus.bus.bus_errors import BusErrorKind

log = logging.getLogger(__name__)

Emit = Callable[[str, dict], None]


class EventSource:
    def __init__(self, rig, emit: Emit, rig_time: Callable[[], float], on_fault: Callable[[str, str], None]):
        self._rig = rig
        self._emit = emit
        self._rig_time = rig_time
        self._on_fault = on_fault
        self._undo: list[Callable[[], None]] = []
        self._last_overruns = 0
        self._last_tx_dropped = 0
        self.counts: dict[str, int] = {}
        for drv in rig.drives:
            drv.add_fault_listener(self._drive_fault)
            self._undo.append(lambda d=drv: d.remove_fault_listener(self._drive_fault))
            self._wrap_emcy(drv)
        self._undo.append(rig.pump.subscribe_errors(self._bus_error))
        self._faulted_sensors: set[str] = set()

    def emit(self, kind: str, **fields) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self._emit(kind, {"kind": kind, "time": round(time.time(), 3), "t": round(self._rig_time(), 6), **fields})

    # -- sources -------------------------------------------------------------------------
    def _drive_fault(self, drive, reason: str) -> None:
        self.emit("fault", device=drive.name, reason=str(reason))
        self._on_fault(drive.name, str(reason))

    def _wrap_emcy(self, drive) -> None:
        consumer = drive.emcy
        original = consumer.on_emcy

        def on_emcy(emcy, original=original, name=drive.name):
            # The event is queued before the driver reacts (it latches a fault, whose listener
            # queues the ``fault`` event), so clients hear the cause before the effect; the
            # ``finally`` keeps the latch even if queueing the event failed.
            try:
                self.emit("emcy", device=name, code=f"0x{int(emcy.code):04X}", register=int(emcy.error_register),
                          description=describe_emcy(emcy))
            finally:
                if original is not None:
                    original(emcy)

        consumer.on_emcy = on_emcy
        self._undo.append(lambda: setattr(consumer, "on_emcy", original))

    def _bus_error(self, err) -> None:
        self.emit("bus_error", kinds=sorted(k.value for k in err.kinds), description=str(err))
        if BusErrorKind.BUS_OFF in err.kinds:
            # Bus off: nothing the loop sends arrives and its feedback goes stale. A controller
            # left running would integrate on that stale feedback and send the result the moment
            # the controller rejoins (SocketCAN restart-ms: often before any heartbeat timeout),
            # so the rig faults now, like for a device fault, and waits for a reset.
            reason = (f"bus off: the CAN controller left the bus ({err}); check the wiring and "
                      f"termination, then reset")
            self.emit("fault", device="bus", reason=reason)
            self._on_fault("bus", reason)

    def poll(self, loop_stats, recorder_stats=None) -> None:
        """Once a second from the daemon: overruns, transmit drops, sensor faults."""
        overruns = loop_stats.overruns
        if overruns > self._last_overruns:
            self.emit("overrun", count=overruns - self._last_overruns, total=overruns,
                      period_s=loop_stats.period_s)
            self._last_overruns = overruns
        dropped = self._rig.pump.counters.tx_dropped
        if dropped > self._last_tx_dropped:
            self.emit("bus_error", kinds=["tx_dropped"], count=dropped - self._last_tx_dropped,
                      description="frames given up by the transmit backlog (bus busy or down)")
            self._last_tx_dropped = dropped
        # Sensors have no fault listener: poll them (a board fault bit, a lost heartbeat).
        for name, drv in self._rig.drivers.items():
            if drv in self._rig.drives:
                continue
            hb = self._rig.presence.get(name)
            reason = drv.fault or (f"{name}: heartbeat lost" if hb is not None and hb.timeouts and not hb.alive else None)
            if reason and name not in self._faulted_sensors:
                self._faulted_sensors.add(name)
                self.emit("fault", device=name, reason=reason)
                self._on_fault(name, reason)
            elif not reason:
                self._faulted_sensors.discard(name)

    def recorder_behind(self, stats) -> None:
        self.emit("recorder", behind=True, backlog=getattr(stats, "backlog", None),
                  dropped=getattr(stats, "dropped", None), frames=getattr(stats, "frames", None))

    def close(self) -> None:
        for undo in self._undo:
            try:
                undo()
            except Exception:
                pass
        self._undo.clear()
