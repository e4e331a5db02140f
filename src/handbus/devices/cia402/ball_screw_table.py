"""Ball-screw table (CiA 402 profile position + homing), SI at the carriage (m, m/s, m/s^2).

Positive positions are up: the table's software range (0x607D) runs from -0.15 m to +0.01 m
around the home position with the packaged EDS, so ``move_down`` moves towards negative
positions. Every target is checked against both the rig's limits (TableLimits) and the
drive's own software limits (0x607D, read at configure) before anything is sent.
"""

from __future__ import annotations

import asyncio
import math

from handbus.devices.cia402.drive import Cia402Drive
from handbus.devices.cia402.limits import TableLimits
from handbus.devices.cia402.units import DriveScaling, linear_scale, per_mille_scale
from handbus.devices.network.errors import DeviceFault, LimitError
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Command, ControlBit, Mode, PowerState, StatusBit

BIT4 = 1 << ControlBit.NEW_SET_POINT        # pp: new set-point; homing: start
TARGET_REACHED = 1 << StatusBit.TARGET_REACHED
BIT12 = 1 << StatusBit.OP_SPECIFIC_12       # pp: set-point acknowledge; homing: attained
BIT13 = 1 << StatusBit.OP_SPECIFIC_13       # pp: following error; homing: homing error
ENABLED = int(Command.ENABLE_OPERATION)


def _finite(value: float, what: str, name: str, *, positive: bool = False) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {what} must be a number, got {value!r}") from None
    if not math.isfinite(value) or (positive and value <= 0):
        need = "a positive finite number" if positive else "finite"
        raise ValueError(f"{name}: {what} must be {need}, got {value!r}; nothing sent")
    return value


class BallScrewTable(Cia402Drive):
    DRIVER_MODES = frozenset({Mode.PROFILE_POSITION, Mode.HOMING})

    def __init__(self, pump, node_id: int, *, name: str, eds="ball_screw_table.eds",
                 limits: TableLimits, **kwargs):
        if not isinstance(limits, TableLimits):
            raise ConfigError(f"{name}: BallScrewTable needs TableLimits, got {type(limits).__name__}")
        super().__init__(pump, node_id, name=name, eds=eds, limits=limits, **kwargs)
        self.drive_position_limits: tuple[float, float] | None = None  # 0x607D, m
        self._motion_lock = asyncio.Lock()
        self._profile_written: dict[int, int] = {}  # what 0x6081/83/84 hold, to skip rewrites

    def _make_scaling(self, f: dict[str, int]) -> DriveScaling:
        if "feed_um" not in f:
            raise ConfigError(f"{self.name}: the EDS has no 0x6092 feed constant; a ball-screw "
                              f"table needs it to convert increments to metres")
        return DriveScaling(
            position=linear_scale(f["encoder_increments"], f["encoder_motor_revolutions"],
                                  f["gear_motor_revolutions"], f["gear_shaft_revolutions"],
                                  f["feed_um"], f["feed_shaft_revolutions"]),
            current=per_mille_scale(f["rated_current_ma"], "current (A per mille unit)"),
            torque=per_mille_scale(f["rated_torque_mnm"], "torque (N*m per mille unit)"),
        )

    async def _configure_more(self) -> None:
        lo = await self.sdo.read(odi.SOFTWARE_POSITION_LIMIT, 1)
        hi = await self.sdo.read(odi.SOFTWARE_POSITION_LIMIT, 2)
        to_m = self.scaling.position.to_si
        self.drive_position_limits = (to_m(lo), to_m(hi))
        self._profile_written.clear()  # a reconfigured (maybe rebooted) drive: rewrite all

    # -- feedback ------------------------------------------------------------------------
    @property
    def position(self) -> float:
        """Carriage position, m (NaN before configure and the first feedback)."""
        if self.scaling is None or not self.has_feedback:
            return math.nan
        return self.scaling.position.to_si(self.position_raw)

    @property
    def velocity(self) -> float:
        """Carriage velocity, m/s."""
        if self.scaling is None or self.tpdo1_received == 0:
            return math.nan
        return self.scaling.position.to_si(self.velocity_raw)

    @property
    def current(self) -> float:
        """Motor current, A."""
        if self.scaling is None or not self.has_feedback:
            return math.nan
        return self.scaling.current.to_si(self.current_raw)

    def allowed_range(self) -> tuple[float, float]:
        """Where targets may lie: the intersection of the rig's and the drive's limits, m."""
        lo, hi = self.limits.min_position, self.limits.max_position
        if self.drive_position_limits is not None:
            lo = max(lo, self.drive_position_limits[0])
            hi = min(hi, self.drive_position_limits[1])
        return lo, hi

    # -- checks (all before anything is sent) ----------------------------------------------
    def _check_target(self, target_m: float) -> None:
        lo, hi = self.allowed_range()
        if not lo <= target_m <= hi:
            drive = ("not read yet" if self.drive_position_limits is None else
                     "[{:.4f}, {:.4f}] m".format(*self.drive_position_limits))
            raise LimitError(
                f"{self.name}: target {target_m:.4f} m is outside the allowed range "
                f"[{lo:.4f}, {hi:.4f}] m (rig limits [{self.limits.min_position:.4f}, "
                f"{self.limits.max_position:.4f}] m, drive software limits 0x607D {drive}); "
                f"nothing sent")

    def _check_profile(self, velocity: float, acceleration: float, deceleration: float) -> None:
        if velocity > self.limits.max_velocity:
            raise LimitError(f"{self.name}: profile velocity {velocity:.4f} m/s exceeds the "
                             f"limit {self.limits.max_velocity:.4f} m/s; nothing sent")
        for what, value in (("acceleration", acceleration), ("deceleration", deceleration)):
            if value > self.limits.max_acceleration:
                raise LimitError(f"{self.name}: profile {what} {value:.4f} m/s^2 exceeds the "
                                 f"limit {self.limits.max_acceleration:.4f} m/s^2; nothing sent")

    # -- motion ----------------------------------------------------------------------------
    async def _enter_mode(self, mode: Mode, timeout_s: float) -> None:
        """Switch modes while enabled: 0x6060 travels in RPDO1; wait for 0x6061 to follow."""
        self.require_enabled(self.DRIVER_MODES, f"switch to {mode.name}")
        if self.mode == mode and self.mode_display == int(mode):
            return
        self.mode = mode
        self.send_rpdo1(ENABLED)
        await self.wait_status(lambda: self.mode_display == int(mode), f"switch to {mode.name}",
                               timeout_s)

    def _still_enabled(self, what: str) -> None:
        if self.power_state != PowerState.OPERATION_ENABLED:
            raise DeviceFault(f"{self.name}: left OPERATION_ENABLED during {what}: "
                              f"{self.power_state.name} (statusword 0x{self.statusword:04X})")

    async def home(self, method: int = 35, *, timeout_s: float = 10.0) -> None:
        """Run homing ``method`` (0x6098; 35 = the current position is home).

        Controlword bit 4 starts it; statusword bit 12 with bit 10 means attained, bit 13 a
        homing error (DeviceFault). The first TPDO1 after the start edge is not trusted: in
        free-running it may have been sampled before the drive saw the edge and still show
        the previous homing's "attained".
        """
        async with self._motion_lock:
            self.require_enabled(self.DRIVER_MODES, "home")
            await self.sdo.write(odi.HOMING_METHOD, 0, method)
            await self._enter_mode(Mode.HOMING, timeout_s)
            start = self.tpdo1_received + 1

            def attained() -> bool:
                if self.tpdo1_received <= start:
                    return False
                self._still_enabled("homing")
                if self.statusword & BIT13:
                    raise DeviceFault(f"{self.name}: homing method {method} failed: drive "
                                      f"reports homing error (statusword 0x{self.statusword:04X})")
                return self.statusword & (BIT12 | TARGET_REACHED) == BIT12 | TARGET_REACHED

            self.send_rpdo1(ENABLED | BIT4)
            try:
                await self.wait_status(attained, f"homing (method {method})", timeout_s)
            finally:
                if self.power_state == PowerState.OPERATION_ENABLED:
                    self.send_rpdo1(ENABLED)  # bit 4 low again: ready for the next start

    async def move_to(self, position_m: float, *, velocity: float, acceleration: float,
                      deceleration: float | None = None, wait: bool = True,
                      timeout_s: float | None = None) -> None:
        """Profile-position move to ``position_m`` (m) at ``velocity`` (m/s) with
        ``acceleration``/``deceleration`` (m/s^2; deceleration defaults to acceleration).
        With ``wait`` returns when the drive reports target reached."""
        target = _finite(position_m, "target position (m)", self.name)
        v = _finite(velocity, "profile velocity (m/s)", self.name, positive=True)
        a = _finite(acceleration, "profile acceleration (m/s^2)", self.name, positive=True)
        d = a if deceleration is None else _finite(deceleration, "profile deceleration (m/s^2)",
                                                   self.name, positive=True)
        self._check_target(target)
        self._check_profile(v, a, d)
        self.require_enabled(self.DRIVER_MODES, "move")
        scale = self.scaling.position
        v_raw = min(scale.to_raw(v), scale.limit_raw(self.limits.max_velocity))
        await self._move_raw(scale.to_raw(target), max(1, v_raw), max(1, scale.to_raw(a)),
                             max(1, scale.to_raw(d)), wait,
                             timeout_s or self._estimate_timeout(abs(target - scale.to_si(self.position_raw)), v, a, d))

    async def move_down(self, acceleration: float, distance: float, *,
                        deceleration: float | None = None, wait: bool = True,
                        timeout_s: float | None = None) -> None:
        """The first paper's slip experiment: move the table down by ``distance`` (m),
        accelerating at ``acceleration`` (m/s^2) all along.

        The profile acceleration is ``acceleration``; the profile velocity is set to
        v = sqrt(2 a d), rounded UP to whole increments/s, which is the speed reached after
        accelerating at a over the whole distance. Any trapezoid planner then limits the peak
        by the distance, never by v, so the drive never cruises: it accelerates at a until
        it has to brake for the target. Braking uses ``deceleration``, by default the rig's
        maximum acceleration, so the accelerating phase covers d * a_dec / (a + a_dec) of the
        distance, as much of it as the limits allow.
        """
        a = _finite(acceleration, "acceleration (m/s^2)", self.name, positive=True)
        dist = _finite(distance, "distance (m)", self.name, positive=True)
        dec = (self.limits.max_acceleration if deceleration is None else
               _finite(deceleration, "deceleration (m/s^2)", self.name, positive=True))
        self.require_enabled(self.DRIVER_MODES, "move down")
        scale = self.scaling.position
        target = self.scaling.position.to_si(self.position_raw) - dist
        self._check_target(target)
        a_raw = max(1, scale.to_raw(a))
        d_raw = abs(scale.to_raw(dist))
        v_raw = math.ceil(math.sqrt(2.0 * a_raw * d_raw))
        self._check_profile(scale.to_si(v_raw), a, dec)
        await self._move_raw(scale.to_raw(target), v_raw, a_raw, max(1, scale.to_raw(dec)), wait,
                             timeout_s or self._estimate_timeout(dist, scale.to_si(v_raw), a, dec))

    @staticmethod
    def _estimate_timeout(distance: float, v: float, a: float, d: float) -> float:
        # A safety net against a drive that never arrives, not a speed check: the timer runs
        # on wall time, and a lock-step world on a loaded machine may take many times the
        # trapezoid's duration to simulate it (seen: > 3x at a load average of 14 on 2 cores).
        duration = distance / v + v / a + v / d
        return 20.0 * duration + 10.0

    async def _write_profile(self, index: int, value: int) -> None:
        if self._profile_written.get(index) != value:
            await self.sdo.write(index, 0, value)
            self._profile_written[index] = value

    async def _move_raw(self, target_raw: int, v_raw: int, a_raw: int, d_raw: int,
                        wait: bool, timeout_s: float) -> None:
        async with self._motion_lock:
            await self._enter_mode(Mode.PROFILE_POSITION, timeout_s)
            await self._write_profile(odi.PROFILE_VELOCITY, v_raw)
            await self._write_profile(odi.PROFILE_ACCELERATION, a_raw)
            await self._write_profile(odi.PROFILE_DECELERATION, d_raw)
            # The drive takes a new set-point only with bit 12 low (previous one released).
            await self.wait_status(lambda: not self.statusword & BIT12,
                                   "set-point acknowledge release", timeout_s, check_now=True)
            self.target_position_raw = target_raw
            self.target_torque_raw = 0
            self.send_rpdo2()                       # target first, then the edge that takes it
            self.send_rpdo1(ENABLED | BIT4)
            try:
                def acknowledged() -> bool:
                    self._still_enabled("the set-point handshake")
                    return bool(self.statusword & BIT12)

                await self.wait_status(acknowledged, "set-point acknowledge", timeout_s)
                ack_at = self.tpdo1_received
            finally:
                if self.power_state == PowerState.OPERATION_ENABLED:
                    self.send_rpdo1(ENABLED)        # bit 4 low: handshake done
            if not wait:
                return

            def arrived() -> bool:
                if self.tpdo1_received <= ack_at:
                    return False
                self._still_enabled("the move")
                if self.statusword & BIT13:
                    raise DeviceFault(f"{self.name}: following error during the move "
                                      f"(statusword 0x{self.statusword:04X})")
                return bool(self.statusword & TARGET_REACHED)

            await self.wait_status(arrived, "move to target", timeout_s)
