"""``ServoAmpFirmware``: the DC servo amplifier (harmonic-drive gripper motor), CiA 402 pv/csv/cst.

Modes (0x6502 in servo_amp.eds):
- 3 profile velocity: target velocity 0x60FF ramped with 0x6083 (speeding up) / 0x6084
  (slowing down); halt (controlword bit 8) ramps to 0 on 0x6084;
- 9 cyclic synchronous velocity: 0x60FF is the velocity loop's reference directly;
- 10 cyclic synchronous torque: 0x6071 (per mille of 0x6076 rated torque) directly.
Halt is ignored in the cyclic modes (the host owns the trajectory there).

Limits: a target velocity above 0x6080 max motor speed (rpm) is clamped to it; the torque
is limited to min(0x6072 max torque, 0x6073 max current * torque constant). Either sets
statusword bit 11 (internal limit) while it applies.

The inner velocity loop (velocity_loop.py, second paper eq. 7) runs at every physics substep.
Quick stop: the reference ramps to 0 on 0x6085 (0x6084 for options 1/5), then, when the motor
stands still, switch on disabled (options 1/2) or holding zero speed (5/6). Not operation
enabled and not quick-stopping (or no mode selected): zero current, the motor is free to rotate.

The plant's viscous damping B*w (B = 119.2*J, eq. 7) is the motor's back-EMF (B = Kt*Ke/R),
not friction: the drive output u (voltage, in torque units) reaches the plant, which applies
-B*w itself; the winding current is i = (u - B*w)/kt and the electromagnetic torque
tau = u - B*w is what 0x6077/0x6078 report and the current limit bounds. Zero current thus
means u = B*w, and cst (an ideal current loop) applies u = tau_target + B*w.

Objects from the plant: 0x6064 position actual and 0x606C velocity actual (increments per
0x608F, motor side, counted from power-on: an incremental encoder), 0x6077 torque actual
(per mille of rated torque: the electromagnetic torque tau), 0x6078 current actual =
tau / torque constant (per mille of 0x6075 rated current).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Mapping

from handbus.firmware_sim.cia402.drive_node import Cia402Node
from handbus.firmware_sim.cia402.motion_profiles import ramp_toward
from handbus.firmware_sim.cia402.plant import MotorPlant
from handbus.firmware_sim.cia402.velocity_loop import VelocityLoop
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import ControlBit, Mode, PowerState

#: |velocity| below this is "standing still" / "target reached" (pv window), rpm.
VELOCITY_WINDOW_RPM = 10.0
#: A quick stop completes once the speed has stayed inside the window this long with the
#: loop still holding zero (the speed threshold time of CiA 402's 0x6070; a single sample
#: inside the window left a frictionless motor coasting at up to 10 rpm once the power
#: stage went off), s ...
STANDSTILL_DWELL_S = 0.05
#: ... and at the latest this long after its ramp ended (a load may hold the motor off zero
#: speed), s.
STANDSTILL_TIMEOUT_S = 0.2


def wrap_int32(value: int) -> int:
    """Encoder counters roll over like the 32-bit register they are."""
    return (value + (1 << 31)) % (1 << 32) - (1 << 31)


#: Objects the unit factors and limits below are derived from (see ``_DriveUnits``).
UNIT_OBJECTS = (
    (odi.ENCODER_RESOLUTION, 1), (odi.ENCODER_RESOLUTION, 2), (odi.RATED_TORQUE, 0),
    (odi.RATED_CURRENT, 0), (odi.MAX_TORQUE, 0), (odi.MAX_CURRENT, 0), (odi.MAX_MOTOR_SPEED, 0),
    (odi.PROFILE_ACCELERATION, 0), (odi.PROFILE_DECELERATION, 0), (odi.QUICK_STOP_DECELERATION, 0),
)


class _DriveUnits:
    """Unit factors and limits from the OD, computed once per change of UNIT_OBJECTS.

    The control step needs them at every physics substep (4 per SYNC on the reference rig);
    reading and dividing 8-10 OD values each time was a third of the drive's cycle cost.
    """

    __slots__ = ("generation", "torque_constant", "increments_per_rad", "rated_torque",
                 "rated_current", "torque_limit", "max_speed", "accel")

    def __init__(self, od, torque_constant: float):
        self.generation = od.generation
        self.torque_constant = torque_constant
        self.increments_per_rad = od[odi.ENCODER_RESOLUTION, 1] / od[odi.ENCODER_RESOLUTION, 2] / (2.0 * math.pi)
        self.rated_torque = od[odi.RATED_TORQUE, 0] / 1000.0  # mN*m -> N*m
        self.rated_current = od[odi.RATED_CURRENT, 0] / 1000.0  # mA -> A
        by_torque = od[odi.MAX_TORQUE, 0] / 1000.0 * self.rated_torque
        by_current = od[odi.MAX_CURRENT, 0] / 1000.0 * self.rated_current * torque_constant
        self.torque_limit = min(by_torque, by_current)
        self.max_speed = od[odi.MAX_MOTOR_SPEED, 0] * 2.0 * math.pi / 60.0
        # increments/s^2 -> rad/s^2
        self.accel = {index: od[index, 0] / self.increments_per_rad
                      for index in (odi.PROFILE_ACCELERATION, odi.PROFILE_DECELERATION,
                                    odi.QUICK_STOP_DECELERATION)}


def gear_ratio_overrides(ratio: float) -> dict[tuple[int, int], int]:
    """0x6091 motor revolutions : shaft revolutions as the closest small fraction."""
    fraction = Fraction(ratio).limit_denominator(1000)
    if fraction <= 0:
        raise ConfigError(f"gear ratio {ratio} must be > 0 (motor revolutions per output revolution)")
    return {(odi.GEAR_RATIO, 1): fraction.numerator, (odi.GEAR_RATIO, 2): fraction.denominator}


class ServoAmpFirmware(Cia402Node):
    eds_name = "servo_amp.eds"
    _unit_cache: _DriveUnits | None = None
    _torque_constant = 0.0

    def __init__(self, name: str, node_id: int, motor: MotorPlant, *, heartbeat_ms: int | None = None,
                 torque_constant: float | None = None,
                 od_overrides: Mapping[tuple[int, int], int] | None = None):
        """``motor``: the plant (motor side). ``torque_constant`` (N*m/A) defaults to rated
        torque / rated current. 0x6091 gear ratio comes from ``motor.gear_ratio`` when the plant
        has one; ``od_overrides`` ({(index, sub): value}) win over everything."""
        overrides: dict[tuple[int, int], int] = {}
        if getattr(motor, "gear_ratio", None):
            overrides.update(gear_ratio_overrides(motor.gear_ratio))
        overrides.update(od_overrides or {})
        self.motor = motor
        self.loop = VelocityLoop(motor.inertia)
        self.back_emf_damping = float(getattr(motor, "damping", 0.0))
        super().__init__(name, node_id, heartbeat_ms=heartbeat_ms, od_overrides=overrides)
        rated_torque = self.od[odi.RATED_TORQUE, 0] / 1000.0
        rated_current = self.od[odi.RATED_CURRENT, 0] / 1000.0
        # The motor's constant is physics: fixed at construction, whatever 0x6075/0x6076 say later.
        self.torque_constant = float(torque_constant) if torque_constant else rated_torque / rated_current
        if self.torque_constant <= 0.0:
            raise ConfigError(f"{name}: torque constant must be > 0 N*m/A, got {torque_constant}")
        od = self.od
        od.watch(UNIT_OBJECTS)
        od.on_read(odi.POSITION_ACTUAL, 0, self._position_increments)
        od.on_read(odi.VELOCITY_ACTUAL, 0, lambda: round(self.motor.velocity() * self._increments_per_rad()))
        od.on_read(odi.TORQUE_ACTUAL, 0, lambda: round(self.torque / self._rated_torque() * 1000.0))
        od.on_read(odi.CURRENT_ACTUAL, 0, lambda: round(self.current / self._rated_current() * 1000.0))
        self.reset_motion()

    # -- units -------------------------------------------------------------------------
    @property
    def torque_constant(self) -> float:
        """N*m/A of the motor (physics: fixed at construction unless a test changes it)."""
        return self._torque_constant

    @torque_constant.setter
    def torque_constant(self, value: float) -> None:
        self._torque_constant = value
        self._unit_cache = None

    def _units(self) -> _DriveUnits:
        units = self._unit_cache
        if units is None or units.generation != self.od.generation:
            units = self._unit_cache = _DriveUnits(self.od, self._torque_constant)
        return units

    def _increments_per_rad(self) -> float:
        return self._units().increments_per_rad

    def _rated_torque(self) -> float:
        return self._units().rated_torque

    def _rated_current(self) -> float:
        return self._units().rated_current

    def torque_limit(self) -> float:
        """N*m: the smaller of 0x6072 max torque and 0x6073 max current * torque constant."""
        return self._units().torque_limit

    def max_speed(self) -> float:
        """rad/s from 0x6080 (rpm, motor side)."""
        return self._units().max_speed

    def _velocity_window(self) -> float:
        return VELOCITY_WINDOW_RPM * 2.0 * math.pi / 60.0

    def _position_increments(self) -> int:
        return wrap_int32(round((self.motor.position() - self._zero) * self._increments_per_rad()))

    @property
    def current(self) -> float:
        """Winding current in A: i = tau / kt, tau the electromagnetic torque."""
        return self.torque / self.torque_constant

    def _back_emf(self, omega: float) -> float:
        """The plant's damping B*w is the motor's back-EMF (B = Kt*Ke/R), not friction: the
        drive output u must exceed it to drive current, i = (u - B*w)/kt. This is what lets
        the motor run fast at a small current, and what the current limit really bounds."""
        return self.back_emf_damping * omega

    # -- motion ------------------------------------------------------------------------
    def reset_motion(self) -> None:
        self._zero = self.motor.position()
        self.loop.reset()
        self.reference = 0.0          # velocity-loop reference, rad/s
        self.torque = 0.0             # electromagnetic torque tau = u - B*w, N*m
        self._velocity_clamped = False
        self._stopped = False
        self._ramp_end_time = None
        self._standstill_since = None
        self._time = 0.0
        self._set_torque(0.0, False)

    def output_off(self) -> None:
        self._set_torque(0.0, False)

    def _set_torque(self, torque: float, saturated: bool, omega: float | None = None) -> None:
        """Electromagnetic torque ``torque`` (N*m) on the shaft at speed ``omega`` (rad/s, read
        from the motor when not given). The plant applies -B*w itself, so it gets the drive
        output u = torque + B*w. Zero torque is zero current: the motor is free to rotate, the
        back-EMF drives no current (u = 0 would short the winding and brake it at -B*w while
        0x6078 said 0)."""
        if omega is None:
            omega = self.motor.velocity()
        self.torque = torque
        self._torque_saturated = saturated
        self.motor.apply_torque(torque + self._back_emf(omega))

    def _bumpless_loop(self, omega: float) -> None:
        """Velocity loop restarted at the present speed: reference = w and an integral that
        already supplies the back-EMF, so the first output is zero current, not a brake."""
        self.reference = omega
        self.loop.reset(self._back_emf(omega))

    def _target_velocity(self) -> tuple[float, bool]:
        """0x60FF in rad/s clamped to the max motor speed, and whether it was clamped."""
        units = self._units()
        target = self.od[odi.TARGET_VELOCITY, 0] / units.increments_per_rad
        limit = units.max_speed
        return max(-limit, min(limit, target)), abs(target) > limit

    def _halted(self) -> bool:
        return bool(self.od[odi.CONTROLWORD, 0] >> ControlBit.HALT & 1)

    def _accel(self, index: int) -> float:
        units = self._units()
        accel = units.accel.get(index)  # increments/s^2 -> rad/s^2
        return accel if accel is not None else self.od[index, 0] / units.increments_per_rad

    def control(self, dt: float) -> None:
        self._time += dt
        omega = self.motor.velocity()
        state = self.psm.state
        if state == PowerState.OPERATION_ENABLED:
            self._operation_enabled_step(omega, dt)
        elif state == PowerState.QUICK_STOP_ACTIVE:
            self._quick_stop_step(omega, dt)
        else:
            self.reference = omega  # bumpless: a later enable ramps from the present speed
            self.loop.reset()
            self._velocity_clamped = False
            self._set_torque(0.0, False, omega)

    def _operation_enabled_step(self, omega: float, dt: float) -> None:
        mode = self.mode_display
        if mode == Mode.PROFILE_VELOCITY:
            target, self._velocity_clamped = self._target_velocity()
            if self._halted():
                target = 0.0
            self.reference = ramp_toward(self.reference, target, self._accel(odi.PROFILE_ACCELERATION),
                                         self._accel(odi.PROFILE_DECELERATION), dt)
            self._run_loop(omega, dt)
        elif mode == Mode.CYCLIC_SYNC_VELOCITY:
            self.reference, self._velocity_clamped = self._target_velocity()
            self._run_loop(omega, dt)
        elif mode == Mode.CYCLIC_SYNC_TORQUE:
            limit = self.torque_limit()
            demanded = self.od[odi.TARGET_TORQUE, 0] / 1000.0 * self._rated_torque()
            self._velocity_clamped = False
            self.reference = omega
            self.loop.reset()
            # Current mode: the current loop overcomes the back-EMF, the shaft gets the demand.
            self._set_torque(max(-limit, min(limit, demanded)), abs(demanded) > limit, omega)
        else:  # no mode selected: the power stage is on but commands nothing (zero current)
            self.reference = omega
            self._set_torque(0.0, False, omega)

    def _run_loop(self, omega: float, dt: float) -> None:
        emf = self._back_emf(omega)
        output, saturated = self.loop.update(self.reference, omega, self.torque_limit(), dt, offset=emf)
        self._set_torque(output - emf, saturated, omega)

    def _quick_stop_step(self, omega: float, dt: float) -> None:
        option = self.psm.quick_stop_option
        decel_index = odi.PROFILE_DECELERATION if option in (1, 5) else odi.QUICK_STOP_DECELERATION
        decel = self._accel(decel_index)
        self._velocity_clamped = False
        self.reference = ramp_toward(self.reference, 0.0, decel, decel, dt)
        self._run_loop(omega, dt)
        if self.reference == 0.0 and not self._stopped:
            if self._ramp_end_time is None:
                self._ramp_end_time = self._time
            if abs(omega) > self._velocity_window():
                self._standstill_since = None
            elif self._standstill_since is None:
                self._standstill_since = self._time
            still = self._standstill_since is not None and self._time - self._standstill_since >= STANDSTILL_DWELL_S
            if still or self._time - self._ramp_end_time >= STANDSTILL_TIMEOUT_S:
                self._stopped = True
                self.psm.quick_stop_complete()
                if self.psm.state != PowerState.QUICK_STOP_ACTIVE:
                    self._set_torque(0.0, False, omega)

    def on_power_state(self, old: PowerState, new: PowerState, number: int) -> None:
        if new == PowerState.QUICK_STOP_ACTIVE:
            self._stopped = False
            self._ramp_end_time = None
            self._standstill_since = None
            self.reference = self.motor.velocity()  # the stop ramp starts from the present speed
        if new == PowerState.OPERATION_ENABLED and old != PowerState.QUICK_STOP_ACTIVE:
            self._bumpless_loop(self.motor.velocity())  # the motor may still be coasting
        if new not in (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE):
            self._set_torque(0.0, False)

    def on_mode_change(self, old: Mode, new: Mode) -> None:
        if new != Mode.CYCLIC_SYNC_TORQUE and old == Mode.CYCLIC_SYNC_TORQUE:
            self._bumpless_loop(self.motor.velocity())

    # -- statusword --------------------------------------------------------------------
    def motion_status(self) -> dict[str, bool]:
        state, mode = self.psm.state, self.mode_display
        status = {"internal_limit": self._velocity_clamped or self._torque_saturated}
        if state == PowerState.QUICK_STOP_ACTIVE:
            status["target_reached"] = self._stopped
        elif state == PowerState.OPERATION_ENABLED:
            if mode == Mode.PROFILE_VELOCITY:
                # read only here: the statusword goes out in TPDO1 at every SYNC
                window = self._velocity_window()
                omega = self.motor.velocity()
                target = 0.0 if self._halted() else self._target_velocity()[0]
                status["target_reached"] = self.reference == target and abs(omega - target) <= window
                status["op_specific_12"] = abs(omega) <= window            # pv: speed = 0
            elif mode in (Mode.CYCLIC_SYNC_VELOCITY, Mode.CYCLIC_SYNC_TORQUE):
                status["op_specific_12"] = True                            # drive follows the command
        return status
