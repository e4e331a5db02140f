"""DC servo amplifier (CiA 402 pv/csv/cst) with an SI interface on the MOTOR SHAFT.

Commands are checked and limited on the host before a frame is sent: NaN/inf raise
ValueError, values beyond ``DriveLimits`` are clamped to the limit and counted in
``limited_commands``, and a drive that is not OPERATION_ENABLED (or is faulted) raises
NotReady. Each command goes out at once in one PDO: velocity in RPDO1 (with the controlword
that keeps operation enabled), torque in RPDO2 (the drive keeps the controlword it has).
"""

from __future__ import annotations

import math

from handbus.devices.cia402.drive import Cia402Drive
from handbus.devices.cia402.limits import DriveLimits
from handbus.devices.cia402.units import DriveScaling, per_mille_scale, rotary_scale
from handbus.devices.network.errors import NotReady
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import Command, Mode

I32_MAX = (1 << 31) - 1
I16_MAX = (1 << 15) - 1
VELOCITY_MODES = (Mode.PROFILE_VELOCITY, Mode.CYCLIC_SYNC_VELOCITY)
TORQUE_MODES = (Mode.CYCLIC_SYNC_TORQUE,)


def _finite(value: float, what: str, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {what} must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name}: {what} must be finite, got {value!r}; nothing sent")
    return value


class ServoAmp(Cia402Drive):
    """The rig's DC servo amplifier. ``limits`` are motor-shaft limits (rad/s, A, N*m)."""

    DRIVER_MODES = frozenset({Mode.PROFILE_VELOCITY, Mode.CYCLIC_SYNC_VELOCITY,
                              Mode.CYCLIC_SYNC_TORQUE})

    def __init__(self, pump, node_id: int, *, name: str, eds="servo_amp.eds",
                 limits: DriveLimits, **kwargs):
        if not isinstance(limits, DriveLimits):
            raise ConfigError(f"{name}: ServoAmp needs DriveLimits, got {type(limits).__name__}")
        super().__init__(pump, node_id, name=name, eds=eds, limits=limits, **kwargs)
        self.limited_commands = 0
        self._velocity_limit_raw = 0
        self._torque_limit_raw: int | None = None

    def _make_scaling(self, f: dict[str, int]) -> DriveScaling:
        return DriveScaling(
            position=rotary_scale(f["encoder_increments"], f["encoder_motor_revolutions"]),
            current=per_mille_scale(f["rated_current_ma"], "current (A per mille unit)"),
            torque=per_mille_scale(f["rated_torque_mnm"], "torque (N*m per mille unit)"),
        )

    async def _configure_more(self) -> None:
        s = self.scaling
        self._velocity_limit_raw = min(s.position.limit_raw(self.limits.max_velocity), I32_MAX)
        torque_limit = self.limits.torque_limit()
        self._torque_limit_raw = (None if torque_limit is None
                                  else min(s.torque.limit_raw(torque_limit), I16_MAX))
        if self.limits.max_torque is not None and self.od.get(odi.MAX_TORQUE) is not None:
            await self.sdo.write(odi.MAX_TORQUE, 0, self._torque_limit_raw)

    async def enable(self, mode: Mode | int, *, timeout_s: float | None = None) -> None:
        if Mode(mode) == Mode.CYCLIC_SYNC_TORQUE and self.configured and self._torque_limit_raw is None:
            raise ConfigError(f"{self.name}: torque mode needs a torque limit: set "
                              f"DriveLimits.max_torque or torque_constant")
        await super().enable(mode, timeout_s=timeout_s)

    # -- feedback (SI, motor shaft) ----------------------------------------------------------
    def _si(self, scale_name: str, raw: int) -> float:
        if self.scaling is None or not self.has_feedback:
            return math.nan
        return getattr(self.scaling, scale_name).to_si(raw)

    @property
    def position(self) -> float:
        """Motor shaft angle, rad (NaN before configure and the first feedback)."""
        return self._si("position", self.position_raw)

    @property
    def velocity(self) -> float:
        """Motor shaft speed, rad/s."""
        return self._si("position", self.velocity_raw)

    @property
    def current(self) -> float:
        """Motor current, A."""
        return self._si("current", self.current_raw)

    @property
    def torque(self) -> float:
        """Motor torque, N*m."""
        return self._si("torque", self.torque_raw)

    # -- commands ------------------------------------------------------------------------
    def _clamp(self, raw: int, value: float, si_limit: float, raw_limit: int) -> int:
        if abs(value) > si_limit:
            self.limited_commands += 1
        return max(-raw_limit, min(raw_limit, raw))

    def command_velocity(self, rad_s: float) -> bool:
        """Target motor speed (rad/s) in pv or csv, clamped to ``max_velocity``. Returns False
        if the pump could not queue the frame."""
        value = _finite(rad_s, "velocity command (rad/s)", self.name)
        self.require_enabled(VELOCITY_MODES, "command velocity")
        raw = self.scaling.position.to_raw(value)
        self.target_velocity_raw = self._clamp(raw, value, self.limits.max_velocity,
                                               self._velocity_limit_raw)
        return self.send_rpdo1(int(Command.ENABLE_OPERATION))

    def command_torque(self, n_m: float) -> bool:
        """Target motor torque (N*m) in cst, clamped to the torque limit (``max_torque`` and
        ``max_current * torque_constant``). Returns False if the frame was not queued."""
        value = _finite(n_m, "torque command (N*m)", self.name)
        self.require_enabled(TORQUE_MODES, "command torque")
        if self._torque_limit_raw is None:
            raise ConfigError(f"{self.name}: no torque limit configured (DriveLimits.max_torque "
                              f"or torque_constant); torque command refused")
        raw = self.scaling.torque.to_raw(value)
        self.target_torque_raw = self._clamp(raw, value, self.limits.torque_limit(),
                                             self._torque_limit_raw)
        return self.send_rpdo2()

    async def set_profile_acceleration(self, rad_s2: float) -> None:
        """Profile velocity mode ramp (0x6083), rad/s^2 on the motor shaft."""
        value = _finite(rad_s2, "profile acceleration (rad/s^2)", self.name)
        if value <= 0:
            raise ValueError(f"{self.name}: profile acceleration must be > 0 rad/s^2, got {value}")
        if self.scaling is None:
            raise NotReady(f"{self.name}: configure() the drive before setting its acceleration")
        await self.sdo.write(odi.PROFILE_ACCELERATION, 0,
                             max(1, self.scaling.position.to_raw(value)))
