"""One handler per command of the API (docs/mqtt_api.md), each checking its parameters
before anything moves.

Order of checks for every request: the payload (``bad_json``: not one JSON object within the
limits of api/payload.py), command name (``unknown_command``), parameters against the schema
(``bad_params``, api/schema.py), the device names (``unknown_device``: arming would not make
a typo right), the state machine (``not_armed``, ``wrong_state``), then the limits from the
rig file (``bad_params``), and only then an action. Hints say what to type next in
handctl's syntax (daemon.hints).

Concurrency: quick commands run at once. Commands that take a while (enable, disable,
grasp, tare, ft_gains, table jogs, recording) hold the daemon's "long command" slot; a
second one meanwhile is refused with ``busy`` (naming the one in progress) rather than
queued behind it. ``estop`` never waits for anything: the daemon stops the rig when the MQTT
link receives it, before its payload is looked at, and ``estop_reply`` only answers.

Every request gets exactly one reply with a code of api/schema.py's ERROR_CODES: an
exception nobody expected is answered ``internal`` (and logged), never left unanswered.

The F/T calibration through the daemon (handctl calibrate ft; the procedure is
handbus.calibration.ft_procedure with its DaemonBoard): ``ft_info``, ``ft_capture``
(raw counts), ``ft_gains`` (new gain registers), ``ft_calibration`` (install a new file in
the running driver) and, under --sim, ``sim_load`` (a known test load on the emulated
sensor, through the hand-sim child's control socket).

Where things are: the dispatch, the checks and the motion commands are here; the calibration
commands (tactile_capture, ft_*, sim_load) in calibration_commands.py; the reply shapes
(``ok``, ``error``) and CommandError in command_replies.py (importable from here as before).
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import TYPE_CHECKING

from handbus.controllers.catalog import CATALOG
from handbus.controllers.runtime.errors import ControlLoopError
from handbus.devices.cia402.ball_screw_table import BallScrewTable
from handbus.devices.cia402.servo_amp import VELOCITY_MODES, ServoAmp
from handbus.devices.ft_board import FtBoard
from handbus.devices.tactile import TactileArray
from handbus.errors import HandbusError
from handbus.protocol.cia402 import Mode, PowerState
from handbus.daemon import hints
from handbus.daemon.api import schema
from handbus.daemon.api.payload import PayloadError
from handbus.daemon.api.topics import LONG_COMMANDS
from handbus.daemon import controllers as ctl
from handbus.daemon.state_machine import RigState, StateError
# The reply shapes and CommandError, and the calibration commands, are their own modules;
# their names stay importable from here.
from handbus.daemon.command_replies import MAX_MESSAGE, CommandError, _shown, error, ok, parse_payload  # noqa: F401
from handbus.daemon.calibration_commands import CalibrationCommands
from handbus.daemon.hand_commands import HandCommands
from handbus.daemon.request_check import check_request

if TYPE_CHECKING:
    from handbus.daemon.daemon import Daemon

log = logging.getLogger(__name__)

TABLE_SPEED_M_S = 0.01        # default table jog speed
TABLE_ACCEL_M_S2 = 0.5

class CommandHandlers(CalibrationCommands, HandCommands):
    def __init__(self, daemon: "Daemon"):
        self.d = daemon
        self._long: str | None = None      # the long command in progress

    # -- dispatch --------------------------------------------------------------------------
    async def handle(self, name: str, payload: bytes) -> dict:
        """The reply to one request: always one, with a documented code (never raises).
        The daemon itself calls ``parse`` on its main thread and ``execute`` on the control
        thread; this is the two in one, for callers on one thread."""
        params, refusal = self.parse(name, payload)
        return refusal if refusal is not None else await self.execute(name, params)

    def parse(self, name: str, payload: bytes) -> tuple[dict | None, dict | None]:
        """The checks that need no rig: the payload (api/payload.py), command name, schema.
        ``(params, None)``, or ``(None, error reply)``; never raises. The daemon runs this on
        its main thread, so decoding a flood of requests never costs the control thread
        anything (control_thread.py)."""
        try:
            return check_request(name, payload)
        except Exception as exc:         # a bug in the checks: still an answer, and a log line
            log.exception("checking %s failed", _shown(name))
            return None, error("internal", f"{_shown(name)}: internal error {type(exc).__name__}: {exc}")

    async def execute(self, name: str, params: dict) -> dict:
        """The reply to a request that passed ``parse`` (never raises); on the control thread."""
        handler = getattr(self, f"cmd_{name}")
        try:
            if name in LONG_COMMANDS or (name == "jog" and self._is_table(params.get("axis"))):
                if self._long is not None:
                    raise CommandError("busy", f"{name} refused: '{self._long}' is still in progress; "
                                       f"retry when it has answered (estop is always accepted)")
                self._long = name
                try:
                    return ok(await handler(params))
                finally:
                    self._long = None
            return ok(await handler(params))
        except CommandError as exc:
            return error(exc.code, exc.message)
        except StateError as exc:
            return error(exc.code, exc.message)
        except (ValueError, OverflowError) as exc:   # a law or a driver refusing a value: nothing sent
            return error("bad_params", f"{name}: {exc}")
        except asyncio.TimeoutError as exc:
            return error("timeout", f"{name}: timed out ({exc or 'no answer in time'})")
        except HandbusError as exc:
            return error("device_fault", f"{name}: {exc}")
        except ControlLoopError as exc:
            return error("wrong_state", f"{name}: {exc}")
        except Exception as exc:         # a bug: still an answer, and a log line
            log.exception("command %s failed", name)
            return error("internal", f"{name}: internal error {type(exc).__name__}: {exc}")

    def estop_reply(self, payload: bytes, *, retained: bool) -> dict:
        """The reply to ``cmd/estop``, made after the stop: ``estop_check`` then
        ``estop_result`` (the daemon runs the first on its main thread, the second on the
        control thread, after the stop)."""
        reason, warnings = self.estop_check(payload, retained=retained)
        return self.estop_result(reason, warnings)

    @staticmethod
    def estop_check(payload: bytes, *, retained: bool) -> tuple[str | None, list[str]]:
        """What the reply to ``cmd/estop`` says about its payload, which the stop never
        needed (Daemon.emergency_stop ran when the MQTT link received it, before this):
        ``(reason or None, warnings)``. Needs no rig: main thread."""
        warnings, reason = [], None
        try:
            params = parse_payload(payload)
            schema.check_params("estop", params)
        except (PayloadError, schema.SchemaError) as exc:
            warnings.append(f"the payload was not used ({exc}); the stop does not depend on it")
        except Exception as exc:         # a bug in the checks: the stop happened all the same
            log.exception("checking an estop payload failed")
            warnings.append(f"the payload could not be checked ({type(exc).__name__}); the stop does not depend on it")
        else:
            reason = params.get("reason")
        if retained:
            warnings.append("the estop was published retained: it stopped the rig, but the broker keeps it; "
                            "clear it with an empty retained message (mosquitto_pub -r -n -t <topic>)")
        return reason, warnings

    def estop_result(self, reason: str | None, warnings: list[str]) -> dict:
        """Control thread, after the stop: always ``ok`` with the state, plus a ``warning``
        saying what was wrong with the payload. A valid ``reason`` becomes the estop's
        reason in the status."""
        warnings = list(warnings)
        if reason is not None and self.d.state.state == RigState.ESTOP:
            self.d.state.reason = reason
            self.d.status_changed()
        if self.d.rig is None or self.d.loop is None:
            warnings.append("the rig is still coming up: it comes up in estop; send reset once the status says estop")
        result = {"state": self.d.state.state.value}
        if warnings:
            result["warning"] = "; ".join(warnings)
        return ok(result)

    # -- helpers ---------------------------------------------------------------------------
    def _is_table(self, axis) -> bool:
        return isinstance(self.d.rig.drivers.get(axis), BallScrewTable) if isinstance(axis, str) else False

    def _device(self, name: str, kinds: tuple[type, ...], what: str):
        drv = self.d.rig.drivers.get(name)
        if drv is None or not isinstance(drv, kinds):
            names = [n for n, dv in self.d.rig.drivers.items() if isinstance(dv, kinds)]
            raise CommandError("unknown_device", f"no {what} named '{name}' on rig '{self.d.rig_id}' "
                               f"(on this rig: {', '.join(names) or 'none'})")
        return drv

    def _motion(self, command: str) -> None:
        self.d.state.require_motion(command)

    def _gripper(self) -> ServoAmp:
        """The servo playing the rig's gripper role."""
        missing = self.d.roles.missing("gripper", 1)
        if missing:
            raise CommandError("unknown_device", f"grasping needs a gripper: {missing}")
        return self._device(self.d.roles.of("gripper")[0], (ServoAmp,), "servo")

    def _boards(self) -> tuple[str, ...]:
        """The F/T boards at the fingertips (role finger_ft)."""
        boards = self.d.roles.of("finger_ft")
        if not boards:
            raise CommandError("unknown_device", "grasping needs F/T boards at the fingertips (role finger_ft); "
                               f"rig '{self.d.rig_id}' has none")
        return boards

    @staticmethod
    def _require_enabled_velocity(drv: ServoAmp) -> None:
        if drv.fault is not None:
            raise CommandError("device_fault", f"{drv.name} is faulted ({drv.fault}): {hints.cli('reset')}, then "
                               f"{hints.cli('enable', device=drv.name)}")
        if drv.power_state != PowerState.OPERATION_ENABLED or drv.mode not in VELOCITY_MODES:
            state = drv.power_state.name if drv.power_state else "unknown"
            raise CommandError("wrong_state", f"{drv.name} is not enabled for velocity ({state}): "
                               f"first: {hints.cli('enable', device=drv.name)}")

    def _sensing(self, command: str, drv) -> None:
        """The checks of a command that reads a sensor's stream: its health (``device_fault``:
        lost heartbeat, stream off), then the state (``wrong_state`` in fault/estop: the
        samples cannot be trusted)."""
        hb = self.d.rig.presence.get(drv.name)
        if hb is not None and hb.timeouts and not hb.alive:
            raise CommandError("device_fault", f"{command} refused: {drv.name}'s heartbeat is lost; "
                               f"check its cable and power, then reset")
        if not drv.streaming:
            raise CommandError("device_fault", f"{command} refused: {drv.name} is not streaming "
                               f"(restart the daemon to bring it up again)")
        state = self.d.state.state
        if state not in (RigState.READY, RigState.ARMED, RigState.RUNNING):
            raise StateError("wrong_state", f"{command} refused: the rig is in {state.value} "
                             f"({self.d.state.reason}); first: {hints.cli('reset')}")

    # -- commands --------------------------------------------------------------------------
    async def cmd_info(self, p: dict) -> dict:
        return self.d.info()

    async def cmd_arm(self, p: dict) -> dict:
        self.d.state.arm()
        self.d.status_changed()
        return {"state": self.d.state.state.value}

    async def cmd_disarm(self, p: dict) -> dict:
        self.d.stop_motion("disarmed", quick=False)
        self.d.state.disarm()
        self.d.status_changed()
        return {"state": self.d.state.state.value}

    async def cmd_enable(self, p: dict) -> dict:
        # the name before the state: an unknown drive is not "not armed" (arming would not help)
        drives = ([self._device(p["device"], (ServoAmp, BallScrewTable), "drive")] if "device" in p
                  else list(self.d.rig.drives))
        self._motion("enable")
        done = {}
        for drv in drives:
            if isinstance(drv, ServoAmp):
                await self.d.rig.enable(drv, Mode.CYCLIC_SYNC_VELOCITY)
                done[drv.name] = "CYCLIC_SYNC_VELOCITY"
            else:
                await self.d.enable_table(drv)
                done[drv.name] = "PROFILE_POSITION"
        return {"enabled": done}

    async def cmd_disable(self, p: dict) -> dict:
        drives = ([self._device(p["device"], (ServoAmp, BallScrewTable), "drive")] if "device" in p
                  else list(self.d.rig.drives))
        for drv in drives:
            self.d.stop_controllers_on(drv.name)
        for drv in drives:
            await drv.disable()
        return {"disabled": [d.name for d in drives]}

    async def cmd_select_controller(self, p: dict) -> dict:
        name = p["name"]
        self._grasp_entry("select_controller", name)
        switched = self.d.select_controller(name)
        return {"controller": name, "switched_live": switched}

    def _grasp_entry(self, command: str, name: str):
        """The catalog grasp controller ``name``, if this rig has its device roles."""
        try:
            entry = ctl.entry_of(name)
        except ValueError as exc:
            raise CommandError("bad_params", f"{command}: {exc}") from None
        missing = ctl.why_not(entry, self.d.roles, inputs_fresh=self.d.inputs_fresh)
        if missing:
            raise CommandError("unknown_device", f"{command}: controller '{name}' cannot run on rig "
                               f"'{self.d.rig_id}': " + "; ".join(missing)
                               + " (handctl daemon controllers lists what this rig serves)")
        return entry

    async def cmd_grasp(self, p: dict) -> dict:
        """Close on the object, then run ``controller`` (default: the selected one) with the
        daemon's parameters and this request's overrides (each checked against the controller's
        own spec; they last for this grasp only)."""
        self._motion("grasp")
        p = dict(p)
        name = p.pop("controller", self.d.selected)
        entry = self._grasp_entry("grasp", name)
        params = dict(self.d.params)
        if "force" in p:
            force = ctl.PARAMS["force"].check(p.pop("force"))
            params["force"] = force
            # API v1: force is also slip_grasp's Fi (within its range)
            params["contact_force"] = min(force, ctl.PARAMS["contact_force"].maximum)
        for key, value in p.items():
            if key in ("approach_speed", "touch_force", "close_timeout"):
                params[key] = ctl.PARAMS[key].check(value)
                continue
            try:
                params[key] = entry.param(key).check(value)
            except ValueError as exc:
                raise CommandError("bad_params", f"grasp: {exc}; nothing moved") from None
        if ctl.is_hand_controller(entry):
            return await self.d.hand_grasp(name, params)
        gripper = self._gripper()
        if gripper.fault is None and (gripper.power_state != PowerState.OPERATION_ENABLED
                                      or gripper.mode not in VELOCITY_MODES):
            # A grasp on a fresh (armed) daemon enables the gripper itself: the documented
            # `handctl daemon arm; handctl daemon grasp force=2.0` works without a jog first.
            await self.d.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
        self._require_enabled_velocity(gripper)
        return await self.d.grasp(gripper, self._boards(), params, controller=name)

    async def cmd_controllers(self, p: dict) -> dict:
        """The catalog: every controller with its paper, parameters (unit, default, range, help)
        and device roles, and whether this rig serves it (else the missing roles)."""
        return {"rig": self.d.rig_id, "roles": self.d.roles.describe(), "selected": self.d.selected,
                "grasp_controllers": [n for n in ctl.CONTROLLERS if not self._why_not(ctl.entry_of(n))],
                "controllers": [self._with_values(self._described(e)) for e in CATALOG.values()]}

    def _why_not(self, entry) -> list[str]:
        return ctl.why_not(entry, self.d.roles, inputs_fresh=self.d.inputs_fresh)

    def _described(self, entry) -> dict:
        described = entry.describe(self.d.roles)
        described["missing"] = self._why_not(entry)
        described["servable"] = not described["missing"]
        return described

    def _with_values(self, described: dict) -> dict:
        """Each parameter's value in this daemon (set_params; what a grasp uses unless the
        request overrides it) next to the catalog's default."""
        for p in described["params"]:
            if p["name"] in self.d.params:
                p["value"] = self.d.params[p["name"]]
        return described

    async def cmd_release(self, p: dict) -> dict:
        self._motion("release")
        if self._is_hand():
            return await self.d.hand_release()
        gripper = self._gripper()
        self._require_enabled_velocity(gripper)
        stopped = self.d.stop_controllers_on(gripper.name)
        opening = self.d.params["open_time"] > 0
        if opening:
            self.d.start_jog(gripper.name, -self.d.params["open_speed"], self.d.params["open_time"])
        return {"stopped": stopped, "opening_s": self.d.params["open_time"] if opening else 0.0}

    async def cmd_set_params(self, p: dict) -> dict:
        checked = {}
        for key, value in p.items():
            spec = ctl.PARAMS.get(key)
            if spec is None:
                raise CommandError("bad_params", f"set_params: no parameter '{key}' (parameters: "
                                   f"{', '.join(ctl.PARAMS)})")
            if value is None:
                if spec.default is not None:
                    raise CommandError("bad_params", f"set_params: {key} cannot be null (default {spec.default:g})")
                checked[key] = None
            else:
                try:
                    checked[key] = spec.check(value)
                except ValueError as exc:
                    raise CommandError("bad_params", f"set_params: {exc}; nothing changed") from None
        self.d.params.update(checked)
        live = self.d.apply_params_live(checked)
        return {"params": dict(self.d.params), "applied_live": live}

    async def cmd_tare(self, p: dict) -> dict:
        drv = self._device(p["device"], (FtBoard, TactileArray), "F/T board or tactile array")
        users = self.d.controllers_using(drv.name)
        if users:
            raise CommandError("busy", f"tare refused: {drv.name} is read by {', '.join(users)}; release first")
        if isinstance(drv, FtBoard):
            offset = await drv.tare(p.get("samples", 100), progress=False, timeout_s=self.d.sensor_idle_timeout_s)
            if drv.name in self.d.untared:
                self.d.untared.remove(drv.name)
            return {"device": drv.name, "offset": [round(float(v), 6) for v in offset]}
        await drv.capture_baseline(p.get("samples", 10), progress=False, timeout_s=self.d.sensor_idle_timeout_s)
        if drv.name in self.d.untared:
            self.d.untared.remove(drv.name)
        return {"device": drv.name, "baseline_images": p.get("samples", 10)}

    async def cmd_jog(self, p: dict) -> dict:
        drv = self._device(p["axis"], (ServoAmp, BallScrewTable), "axis")   # before the state, as enable
        self._motion("jog")
        if isinstance(drv, ServoAmp):
            return self._jog_servo(drv, p)
        return await self._jog_table(drv, p)

    def _jog_servo(self, drv: ServoAmp, p: dict) -> dict:
        extra = sorted({"to", "by", "speed"} & p.keys())
        if extra:
            raise CommandError("bad_params", f"jog {drv.name}: {', '.join(extra)} are for the table; a servo "
                               f"jogs with velocity (rad/s) and hold_s (s)")
        if "velocity" not in p:
            raise CommandError("bad_params", f"jog {drv.name}: missing velocity (rad/s, |v| <= "
                               f"{drv.limits.max_velocity:g})")
        velocity = float(p["velocity"])
        if abs(velocity) > drv.limits.max_velocity:
            raise CommandError("bad_params", f"jog {drv.name}: velocity {velocity:g} rad/s exceeds the limit "
                               f"{drv.limits.max_velocity:g} rad/s of the rig file; nothing moved")
        hold_s = float(p.get("hold_s", 0.3))
        self._require_enabled_velocity(drv)
        owner = self.d.loop.owner_of(drv.name)
        if owner is not None and not owner.startswith("jog:"):
            raise CommandError("busy", f"jog {drv.name}: the axis is driven by '{owner}'; first: {hints.cli('release')}")
        renewed = self.d.start_jog(drv.name, velocity, hold_s)
        return {"axis": drv.name, "velocity": velocity, "hold_s": hold_s, "renewed": renewed}

    async def _jog_table(self, drv: BallScrewTable, p: dict) -> dict:
        extra = sorted({"velocity", "hold_s"} & p.keys())
        if extra:
            raise CommandError("bad_params", f"jog {drv.name}: {', '.join(extra)} are for a servo; the table "
                               f"jogs with to (m) or by (m), optionally speed (m/s)")
        if ("to" in p) == ("by" in p):
            raise CommandError("bad_params", f"jog {drv.name}: give exactly one of to (m, absolute) or by (m, relative)")
        if drv.power_state != PowerState.OPERATION_ENABLED or drv.mode != Mode.PROFILE_POSITION:
            raise CommandError("wrong_state", f"{drv.name} is not enabled; first: {hints.cli('enable', device=drv.name)}")
        target = float(p["to"]) if "to" in p else drv.position + float(p["by"])
        lo, hi = drv.allowed_range()
        if not lo <= target <= hi:
            raise CommandError("bad_params", f"jog {drv.name}: target {target:.4f} m is outside the travel "
                               f"[{lo:.4f}, {hi:.4f}] m; nothing moved")
        speed = float(p.get("speed", TABLE_SPEED_M_S))
        if speed > drv.limits.max_velocity:
            raise CommandError("bad_params", f"jog {drv.name}: speed {speed:g} m/s exceeds the limit "
                               f"{drv.limits.max_velocity:g} m/s; nothing moved")
        started = time.monotonic()
        with self.d.activity(f"jog:{drv.name}"):
            await drv.move_to(target, velocity=speed, acceleration=TABLE_ACCEL_M_S2)
        return {"axis": drv.name, "position": round(drv.position, 6), "target": round(target, 6),
                "wall_s": round(time.monotonic() - started, 3)}

    async def cmd_record_start(self, p: dict) -> dict:
        return await self.d.start_recording(None, p.get("format", "blf"), requested=p.get("dir"))  # checked: recording_paths.py

    async def cmd_record_stop(self, p: dict) -> dict:
        return await self.d.stop_recording()

    async def cmd_estop(self, p: dict) -> dict:
        """Only for callers of ``handle`` on the control thread (the daemon serves cmd/estop
        itself: ``emergency_stop`` on receipt, then ``estop_check``/``estop_result``)."""
        self.d.estop(p.get("reason", "estop command"))
        return {"state": self.d.state.state.value}
    async def cmd_reset(self, p: dict) -> dict:
        if self.d.state.state not in (RigState.FAULT, RigState.ESTOP):
            raise StateError("wrong_state", f"reset is for fault or estop; the rig is {self.d.state.state.value}")
        still = await self.d.reset_devices()
        self.d.state.reset(still)
        self.d.status_changed()
        return {"state": self.d.state.state.value}
