"""``BallScrewTableFirmware``: the ball-screw table drive, CiA 402 pp / pv / homing.

Units: increments of 0x608F per motor revolution, through the gear 0x6091 to the screw,
whose feed 0x6092 (um per screw revolution) makes metres. The profile generator runs at
every physics substep and sends the TablePlant a position set-point in metres with its
velocity and acceleration (the acceleration of that step) as feed-forward;
0x6064 / 0x606C are read back from the plant (counted from power-on, an incremental
encoder, until homing sets them).

Profile position (1), CiA 402-2 section 12:
- a rising edge of controlword bit 4 (new set-point) latches 0x607A (written by RPDO2 or
  SDO); bit 6 makes it relative to the preceding target; bit 5 (change set immediately)
  replaces the running move, otherwise the set-point waits in a one-deep buffer until the
  running move ends (a third set-point while the buffer is full is not acknowledged);
- statusword bit 12 (set-point acknowledge) is 1 from the latch until bit 4 is cleared;
  bit 10 (target reached) when the profile ended and |actual - target| <= the window;
- the trajectory is trapezoidal on 0x6081 profile velocity (limited to 0x6080 max motor
  speed), 0x6083 acceleration and 0x6084 deceleration, triangular when the distance is too
  short to reach the profile velocity; halt (bit 8) stops on 0x6084 and resumes on release;
- a target outside the software position limits 0x607D is replaced by the limit and
  statusword bit 11 (internal limit) is set until a set-point inside the limits.
Profile velocity (3): 0x60FF ramped on 0x6083/0x6084; it brakes on 0x6084 so as to stop
at a software limit (bit 11 set).
Homing (6): bit 4 rising starts it; methods 35 and 37 (current position is home): the
position becomes 0x607C home offset, bit 12 homing attained + bit 10; any other method:
bit 13 homing error.
Quick stop: a stop on 0x6085 (0x6084 for options 1/5). Disabled: the table holds where it is.
The table's torque and current are not modelled: 0x6077 / 0x6078 read 0.
"""

from __future__ import annotations

from typing import Mapping

from handbus.firmware_sim.cia402.drive_node import Cia402Node
from handbus.firmware_sim.cia402.motion_profiles import PositionProfile, plan_move, plan_stop, ramp_toward
from handbus.firmware_sim.cia402.object_dictionary import SdoAbort
from handbus.firmware_sim.cia402.plant import TablePlant
from handbus.firmware_sim.cia402.servo_amp import wrap_int32
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import ControlBit, Mode, PowerState
from handbus.protocol.sdo import AbortCode

#: Homing methods that take the present position as home (CiA 402-2: 35 and its newer number 37).
HOME_HERE_METHODS = (35, 37)


def _bit(word: int, bit: int) -> bool:
    return bool(word >> bit & 1)


class BallScrewTableFirmware(Cia402Node):
    eds_name = "ball_screw_table.eds"

    def __init__(self, name: str, node_id: int, table: TablePlant, *, heartbeat_ms: int | None = None,
                 position_window: int = 10, od_overrides: Mapping[tuple[int, int], int] | None = None):
        """``table``: the plant. ``position_window``: increments within which the target
        counts as reached (bit 10). ``od_overrides``: {(index, sub): value} over the EDS defaults."""
        self.table = table
        self.position_window = int(position_window)
        super().__init__(name, node_id, heartbeat_ms=heartbeat_ms, od_overrides=od_overrides)
        od = self.od
        od.on_read(odi.POSITION_ACTUAL, 0, self._position_increments)
        od.on_read(odi.VELOCITY_ACTUAL, 0, lambda: round(self.table.velocity() / self.metres_per_increment()))
        od.on_read(odi.TORQUE_ACTUAL, 0, lambda: 0)
        od.on_read(odi.CURRENT_ACTUAL, 0, lambda: 0)
        od.on_write(odi.SOFTWARE_POSITION_LIMIT, 1, validate=self._check_min_limit)
        od.on_write(odi.SOFTWARE_POSITION_LIMIT, 2, validate=self._check_max_limit)
        self.reset_motion()

    # -- units -------------------------------------------------------------------------
    def metres_per_increment(self) -> float:
        od = self.od
        screw_m_per_rev = od[odi.FEED_CONSTANT, 1] * 1e-6 / od[odi.FEED_CONSTANT, 2]
        screw_rev_per_motor_rev = od[odi.GEAR_RATIO, 2] / od[odi.GEAR_RATIO, 1]
        motor_rev_per_increment = od[odi.ENCODER_RESOLUTION, 2] / od[odi.ENCODER_RESOLUTION, 1]
        return screw_m_per_rev * screw_rev_per_motor_rev * motor_rev_per_increment

    def _actual(self) -> float:
        """Table position in increments (unrounded)."""
        return (self.table.position() - self._zero) / self.metres_per_increment()

    def _position_increments(self) -> int:
        return wrap_int32(round(self._actual()))

    def _max_speed(self) -> float:
        """0x6080 (rpm) in increments/s."""
        od = self.od
        return od[odi.MAX_MOTOR_SPEED, 0] / 60.0 * od[odi.ENCODER_RESOLUTION, 1] / od[odi.ENCODER_RESOLUTION, 2]

    def _limits(self) -> tuple[int, int]:
        return self.od[odi.SOFTWARE_POSITION_LIMIT, 1], self.od[odi.SOFTWARE_POSITION_LIMIT, 2]

    def _check_min_limit(self, value: int) -> None:
        if value > self._limits()[1]:
            raise SdoAbort(AbortCode.MAX_BELOW_MIN, f"min limit {value} above max limit {self._limits()[1]}")

    def _check_max_limit(self, value: int) -> None:
        if value < self._limits()[0]:
            raise SdoAbort(AbortCode.MAX_BELOW_MIN, f"max limit {value} below min limit {self._limits()[0]}")

    # -- motion state ------------------------------------------------------------------
    def reset_motion(self) -> None:
        self._zero = self.table.position()
        self.demand_position = 0.0    # increments
        self.demand_velocity = 0.0    # increments/s
        self.target = 0               # latched absolute target, increments
        self.profile: PositionProfile | None = None
        self._buffered: int | None = None
        self._setpoint_ack = False
        self._limited = False         # target / velocity limited (bit 11)
        self._halted = False
        self._stopped = False
        self._pv_target = 0.0         # effective pv target of the last step, increments/s
        self.homing_attained = False
        self.homing_error = False
        self._hold = self.table.position()
        self.table.command(self._hold, 0.0)

    def output_off(self) -> None:
        self.table.command(self._hold, 0.0)

    def _follow_actual(self) -> None:
        """Disabled: the set-point tracks the table, so enabling does not make it jump."""
        self.demand_position = self._actual()
        self.demand_velocity = 0.0
        self.target = round(self.demand_position)
        self.profile = None
        self._buffered = None

    def _stop_profile(self, decel_index: int) -> PositionProfile:
        return plan_stop(self.demand_position, self.demand_velocity, float(self.od[decel_index, 0]))

    def _profile_velocity(self) -> float:
        velocity = float(self.od[odi.PROFILE_VELOCITY, 0])
        limit = self._max_speed()
        if velocity > limit:
            self._limited = True
            return limit
        return velocity

    def _start_move(self, target: int) -> None:
        self.target = target
        self.profile = plan_move(self.demand_position, self.demand_velocity, float(target),
                                 self._profile_velocity(), float(self.od[odi.PROFILE_ACCELERATION, 0]),
                                 float(self.od[odi.PROFILE_DECELERATION, 0]))

    def _moving(self) -> bool:
        return self.profile is not None and not self.profile.done

    # -- control -----------------------------------------------------------------------
    def control(self, dt: float) -> None:
        state = self.psm.state
        previous_velocity = self.demand_velocity
        if state == PowerState.OPERATION_ENABLED:
            if self.mode_display == Mode.PROFILE_VELOCITY:
                self._profile_velocity_step(dt)
            else:
                self._advance_profile(dt)
                if (self.mode_display == Mode.PROFILE_POSITION and not self._moving()
                        and self._buffered is not None and not self._halted):
                    target, self._buffered = self._buffered, None
                    self._start_move(target)
        elif state == PowerState.QUICK_STOP_ACTIVE:
            self._advance_profile(dt)
            if not self._moving() and not self._stopped:
                self._stopped = True
                self.psm.quick_stop_complete()
        else:
            self._follow_actual()
            self.table.command(self._hold, 0.0)
            return
        mpi = self.metres_per_increment()
        self._hold = self._zero + self.demand_position * mpi
        # The acceleration of this step, fed forward so the table servo does not lag the profile.
        acceleration = (self.demand_velocity - previous_velocity) / dt if dt > 0.0 else 0.0
        self.table.command(self._hold, self.demand_velocity * mpi, acceleration * mpi)

    def _advance_profile(self, dt: float) -> None:
        if self.profile is None:
            self.demand_velocity = 0.0
            return
        self.demand_position, self.demand_velocity = self.profile.advance(dt)

    def _profile_velocity_step(self, dt: float) -> None:
        od = self.od
        accel, decel = float(od[odi.PROFILE_ACCELERATION, 0]), float(od[odi.PROFILE_DECELERATION, 0])
        limit = self._max_speed()
        raw = float(od[odi.TARGET_VELOCITY, 0])
        target = max(-limit, min(limit, raw))
        self._limited = raw != target
        if _bit(od[odi.CONTROLWORD, 0], ControlBit.HALT):
            target = 0.0
        low, high = self._limits()
        v, p = self.demand_velocity, self.demand_position
        braking = v * v / (2.0 * decel)
        if (v > 0.0 and high - p <= braking) or (v < 0.0 and p - low <= braking) or \
                (target > 0.0 and p >= high) or (target < 0.0 and p <= low):
            target, self._limited = 0.0, True  # stop at the software limit
        self._pv_target = target
        new_v = ramp_toward(v, target, accel, decel, dt)
        p += 0.5 * (v + new_v) * dt
        if p > high or p < low:  # the last braking step went past: the limit holds
            p, new_v = min(max(p, low), high), 0.0
        self.demand_position, self.demand_velocity = p, new_v

    # -- controlword bits --------------------------------------------------------------
    def on_controlword(self, controlword: int, previous: int) -> None:
        if not self.psm.operation_enabled:
            return
        rising = _bit(controlword, ControlBit.NEW_SET_POINT) and not _bit(previous, ControlBit.NEW_SET_POINT)
        falling = _bit(previous, ControlBit.NEW_SET_POINT) and not _bit(controlword, ControlBit.NEW_SET_POINT)
        mode = self.mode_display
        if mode == Mode.PROFILE_POSITION:
            self._halt_bit(_bit(controlword, ControlBit.HALT))
            if rising:
                self._new_set_point(controlword)
            if falling:
                self._setpoint_ack = False
        elif mode == Mode.HOMING and rising:
            self._home()

    def _new_set_point(self, controlword: int) -> None:
        raw = self.od[odi.TARGET_POSITION, 0]
        preceding = self._buffered if self._buffered is not None else self.target
        target = preceding + raw if _bit(controlword, ControlBit.ABS_REL) else raw
        low, high = self._limits()
        self._limited = not low <= target <= high
        target = min(max(target, low), high)
        if _bit(controlword, ControlBit.CHANGE_SET_IMMEDIATELY) or not self._moving():
            self._buffered = None
            if self._halted:
                self.target = target  # taken now, run when the halt is released
            else:
                self._start_move(target)
        elif self._buffered is None:
            self._buffered = target
        else:
            return  # buffer full: not acknowledged, the host must retry
        self._setpoint_ack = True

    def _halt_bit(self, halt: bool) -> None:
        if halt and not self._halted:
            self._halted = True
            self.profile = self._stop_profile(odi.PROFILE_DECELERATION)
        elif not halt and self._halted:
            self._halted = False
            if round(self.demand_position) != self.target or self.demand_velocity != 0.0:
                self._start_move(self.target)  # resume the interrupted move

    def _home(self) -> None:
        method = self.od[odi.HOMING_METHOD, 0]
        self.homing_attained = self.homing_error = False
        if method not in HOME_HERE_METHODS:
            self.homing_error = True
            return
        offset = self.od[odi.HOME_OFFSET, 0]
        self._zero = self.table.position() - offset * self.metres_per_increment()
        self.demand_position, self.demand_velocity = float(offset), 0.0
        self.target, self.profile, self._buffered = offset, None, None
        self.homing_attained = True

    # -- state and mode changes --------------------------------------------------------
    def on_power_state(self, old: PowerState, new: PowerState, number: int) -> None:
        if new == PowerState.QUICK_STOP_ACTIVE:
            option = self.psm.quick_stop_option
            decel = odi.PROFILE_DECELERATION if option in (1, 5) else odi.QUICK_STOP_DECELERATION
            self.profile, self._buffered, self._stopped = self._stop_profile(decel), None, False
        elif new == PowerState.OPERATION_ENABLED and old != PowerState.QUICK_STOP_ACTIVE:
            self._follow_actual()
            self._halted = _bit(self.od[odi.CONTROLWORD, 0], ControlBit.HALT)
        elif new == PowerState.OPERATION_ENABLED:
            self.target, self.profile = round(self.demand_position), None
        if new not in (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE):
            self._hold = self.table.position()
            self._setpoint_ack = False

    def on_mode_change(self, old: Mode, new: Mode) -> None:
        self._buffered = None
        self._setpoint_ack = False
        if self.demand_velocity != 0.0:
            self.profile = self._stop_profile(odi.PROFILE_DECELERATION)
            self.target = round(self.profile.end)
        else:
            self.profile = None
            self.target = round(self.demand_position)

    # -- statusword --------------------------------------------------------------------
    def motion_status(self) -> dict[str, bool]:
        state, mode = self.psm.state, self.mode_display
        status = {"internal_limit": self._limited}
        if state == PowerState.QUICK_STOP_ACTIVE:
            status["target_reached"] = self._stopped
        elif state == PowerState.OPERATION_ENABLED:
            if mode == Mode.PROFILE_POSITION:
                settled = not self._moving() and abs(self._actual() - self.demand_position) <= self.position_window
                at_target = abs(self.demand_position - self.target) <= self.position_window
                status["target_reached"] = settled and (self._halted or (at_target and self._buffered is None))
                status["op_specific_12"] = self._setpoint_ack
            elif mode == Mode.PROFILE_VELOCITY:
                actual = self.table.velocity() / self.metres_per_increment()
                window = self._velocity_window()
                status["target_reached"] = (self.demand_velocity == self._pv_target
                                            and abs(actual - self._pv_target) <= window)
                status["op_specific_12"] = abs(actual) <= window  # pv: speed = 0
            elif mode == Mode.HOMING:
                status["op_specific_12"] = self.homing_attained
                status["op_specific_13"] = self.homing_error
                status["target_reached"] = not self._moving()
        return status

    def _velocity_window(self) -> float:
        """pv 'target reached' / 'speed 0' window: 1 % of the max motor speed, increments/s."""
        return 0.01 * self._max_speed()
