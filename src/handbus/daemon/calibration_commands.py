"""The daemon's sensor calibration commands (commands.py; handctl calibrate): tactile_capture,
and the F/T calibration through the daemon (the procedure is handbus.calibration.ft_procedure
with its DaemonBoard): ``ft_info``, ``ft_capture`` (raw counts), ``ft_gains`` (new gain
registers), ``ft_calibration`` (install a new file in the running driver) and, under --sim,
``sim_load`` (a known test load on the emulated sensor, through the hand-sim child's control
socket).

CommandHandlers takes these from ``CalibrationCommands``; they use its device lookup and
checks (``_device``, ``_sensing``) and the daemon (``self.d``).
"""

from __future__ import annotations

import time

import numpy as np

from handbus.devices.ft_board import FtBoard
from handbus.devices.tactile import TactileArray
from handbus.errors import ConfigError
from handbus.daemon import hints
from handbus.daemon.command_replies import CommandError
from handbus.calibration.calibration_text import calibration_from_toml, calibration_to_toml
from handbus.calibration.ft_procedure import CalibrationFailed, collect
from handbus.calibration.tactile_check import CODE_MAX
from handbus.calibration.tactile_procedure import TactileCheckFailed, collect_codes
from handbus.daemon.sim_child import SimControlError
from handbus.daemon.state_machine import StateError


class CalibrationCommands:
    """The calibration commands of CommandHandlers (see the module docstring)."""

    async def cmd_tactile_capture(self, p: dict) -> dict:
        """The mean and spread of ``images`` raw images of a tactile array, for calibration
        (handctl calibrate tactile). It only listens to the stream the driver already
        receives, so it moves nothing and needs no arming, and is no long command: captures
        of both arrays may run at once. Checks: the device (``unknown_device``), its health
        (``device_fault``: lost heartbeat, stream off), then the state (``wrong_state``
        outside ready/armed/running: after a fault the images cannot be trusted)."""
        drv = self._device(p["device"], (TactileArray,), "tactile array")
        self._sensing("tactile_capture", drv)
        n = p.get("images", 20)
        try:
            # discard=1: the first image after the request may have been scanned half before it.
            codes = await collect_codes(drv, n, discard=1, timeout_s=self.d.sensor_idle_timeout_s)
        except TactileCheckFailed as exc:
            raise CommandError("device_fault", f"tactile_capture: {exc}") from None
        lsb = drv.pressure_lsb_pa  # the array's own (READ_SCALE at bring-up), not a constant
        pressure = codes * lsb
        return {"device": drv.name, "images": n, "pressure_lsb_pa": lsb,
                "mean": [round(float(v), 1) for v in pressure.mean(axis=0)],
                "std": [round(float(v), 1) for v in pressure.std(axis=0)],
                "saturated": [int(t) for t in np.flatnonzero((codes >= CODE_MAX).any(axis=0))],
                "timestamp": round(time.time(), 3)}

    # -- F/T calibration ---------------------------------------------------------------
    def _not_read_by_controllers(self, command: str, drv) -> None:
        users = self.d.controllers_using(drv.name)
        if users:
            raise StateError("wrong_state", f"{command} refused: {drv.name} is read by {', '.join(users)} "
                             f"(running); first: {hints.cli('release')} (or {hints.cli('disarm')})")

    async def cmd_ft_info(self, p: dict) -> dict:
        """What handctl calibrate ft needs to compute with: the serial, the board's gain
        registers, the calibration the driver converts with (the file's TOML text) and the
        tare. Reads nothing from the bus; any state."""
        drv = self._device(p["device"], (FtBoard,), "F/T board")
        cal = drv.calibration
        return {"device": drv.name, "serial": drv.serial, "gain_registers": list(drv.gain_registers),
                "streaming": drv.streaming, "tare": [round(float(v), 6) for v in drv.tare_offset],
                "calibration": calibration_to_toml(cal), "calibration_source": cal.source,
                "sim": self.d.sim_child is not None}

    async def cmd_ft_capture(self, p: dict) -> dict:
        """The next ``samples`` raw samples of an F/T board after ``discard`` were let go by:
        counts and saturation flags per gauge, saturated samples included (a clipped channel
        is what the gain tuning must see). Moves nothing, not a long command."""
        drv = self._device(p["device"], (FtBoard,), "F/T board")
        self._sensing("ft_capture", drv)
        n, discard = p.get("samples", 40), p.get("discard", 0)
        try:
            m = await collect(drv, n, discard=discard, timeout_s=self.d.sensor_idle_timeout_s)
        except CalibrationFailed as exc:
            raise CommandError("device_fault", f"ft_capture: {exc}") from None
        return {"device": drv.name, "samples": n, "counts": m.counts.astype(int).tolist(),
                "saturated": m.saturated.tolist(), "gain_registers": list(drv.gain_registers),
                "t": round(self.d.sampler.rig_time, 6), "timestamp": round(time.time(), 3)}

    async def cmd_ft_gains(self, p: dict) -> dict:
        """Write the six gain registers: stop the board's stream (it takes gains only while
        stopped), write them, start it again as the rig does (SYNC or free-running at the rig
        file's rate). Refused while a controller reads the board: its forces would jump."""
        drv = self._device(p["device"], (FtBoard,), "F/T board")
        self._sensing("ft_gains", drv)
        self._not_read_by_controllers("ft_gains", drv)
        node = self.d.rig.spec.node(drv.name)
        sync = self.d.rig.ft_samples_on_sync(node)
        previous = list(drv.gain_registers)
        await drv.write_gains([int(r) for r in p["registers"]], sync=sync, rate_hz=None if sync else node.rate_hz)
        return {"device": drv.name, "gain_registers": list(drv.gain_registers), "previous": previous}

    async def cmd_ft_calibration(self, p: dict) -> dict:
        """Install a calibration (the TOML text of docs/calibration.md) in the running driver:
        checked by the file loader, then against the board (serial, ADC). The tare is cleared
        (it belonged to the old calibration): send tare with the sensor unloaded."""
        drv = self._device(p["device"], (FtBoard,), "F/T board")
        self._not_read_by_controllers("ft_calibration", drv)
        try:
            cal = calibration_from_toml(p["calibration"], source=f"ft_calibration for {drv.name}")
        except ConfigError as exc:
            raise CommandError("bad_params", f"ft_calibration: {exc}; nothing changed") from None
        if cal.serial != drv.serial:
            raise CommandError("bad_params", f"ft_calibration: the calibration is for sensor serial {cal.serial}, "
                               f"but {drv.name} is serial {drv.serial}; nothing changed")
        try:
            await drv.use_calibration(cal)
        except ConfigError as exc:
            raise CommandError("bad_params", f"ft_calibration: {exc}; nothing changed") from None
        if drv.name not in self.d.untared:
            self.d.untared.append(drv.name)
        return {"device": drv.name, "serial": cal.serial, "gain_registers": list(drv.gain_registers),
                "calibration_source": cal.source, "tared": False}

    async def cmd_sim_load(self, p: dict) -> dict:
        """A known test load across the emulated F/T sensor (a load frame: the sensor feels it,
        nothing moves), or none (``wrench: null``). Only under --sim; the reply comes once the
        emulator has stepped past the change (handbus.firmware_sim.control_socket)."""
        sim = self.d.sim_child
        if sim is None:
            raise CommandError("not_sim", "sim_load refused: this daemon drives a real rig (started without "
                               "--sim); a person applies the loads there (handctl calibrate ft prompts for each)")
        drv = self._device(p["device"], (FtBoard,), "F/T board")
        wrench = p["wrench"]
        request = ({"op": "ft_unload", "node": drv.name} if wrench is None
                   else {"op": "ft_load", "node": drv.name, "wrench": [float(v) for v in wrench]})
        try:
            reply = await sim.control(request)
        except SimControlError as exc:
            raise CommandError("device_fault", f"sim_load: {exc}") from None
        return {"device": drv.name, "wrench": reply["wrench"], "sim_time": reply["sim_time"]}
