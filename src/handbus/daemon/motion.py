"""The daemon's motion (mixed into Daemon, daemon.py): what is running (activities, jogs and
the loop's controllers by name), stopping it (per device, all of it, the e-stop), resetting
faulted and rebooted devices, enabling the table, selecting a controller, live parameters
and the grasp with its hand-over (a two-finger gripper's, or a hand's with the catalog's
procedure). Runs on the control thread (daemon.py's threading rules).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

from handbus.controllers.catalog.paper3_hand_grasp import FAILED
from handbus.controllers.runtime import declaration_of
from handbus.devices.cia402.ball_screw_table import BallScrewTable
from handbus.devices.cia402.servo_amp import ServoAmp
from handbus.errors import HandbusError
from handbus.protocol.cia402 import Mode, PowerState
from handbus.daemon import controllers as ctl
from handbus.daemon.commands import CommandError

# the daemon's logger, as before these methods had a module of their own
log = logging.getLogger("handbus.daemon.daemon")


class DaemonMotion:
    """The half of Daemon's API that moves the rig and stops it (see the module docstring)."""

    # -- motion ----------------------------------------------------------------------------
    @contextlib.contextmanager
    def activity(self, what: str):
        """Something moving outside the loop's controllers (a table move): running."""
        self._activities[what] = self._activities.get(what, 0) + 1
        self._update_activity()
        try:
            yield
        finally:
            self._activities[what] -= 1
            if not self._activities[what]:
                del self._activities[what]
            self._update_activity()

    def _update_activity(self) -> None:
        busy = bool(self.loop.active) or bool(self._activities)
        before = self.state.state
        self.state.activity(busy, ", ".join(list(self.loop.active) + list(self._activities)) or "idle")
        if self.state.state != before:
            self.status_changed()

    def start_jog(self, axis: str, velocity: float, hold_s: float) -> bool:
        jog = self._jogs.get(axis)
        if jog is not None and jog.name in self.loop.active:
            jog.renew(velocity, hold_s)
            return True
        jog = ctl.JogVelocity(axis, velocity, hold_s)
        self._activate(jog)
        self._jogs[axis] = jog
        self._update_activity()
        return False

    def controllers_using(self, device: str) -> list[str]:
        return [name for name in self.loop.active if device in self._declared_devices(name)]

    def _declared_devices(self, name: str) -> set[str]:
        controller = self._controllers.get(name)
        return set(declaration_of(controller).devices) if controller is not None and name in self.loop.active else set()

    def _activate(self, controller) -> None:
        """Start ``controller`` in the loop, remembering the object by its name."""
        self.loop.activate(controller)
        self._controllers[declaration_of(controller).name] = controller

    def _switch(self, old, new) -> None:
        self.loop.switch(old, new)
        self._controllers[declaration_of(new).name] = new

    def stop_controllers_on(self, device: str) -> list[str]:
        """Deactivate (zero command) every controller that reads or writes ``device``."""
        stopped = []
        for name in list(self.loop.active):
            if self.loop.owner_of(device) == name or device in self._declared_devices(name):
                self.loop.deactivate(name)
                stopped.append(name)
        self._update_activity()
        return stopped

    def stop_motion(self, reason: str, *, quick: bool) -> None:
        """Stop every controller (quick: the drives' quick stop) and every drive's target."""
        self.loop.stop_all(reason=reason, quick=quick)
        moving = {what.partition(":")[2] for what in self._activities}    # table moves: "jog:<table>"
        for drv in self.rig.drives:
            if quick or drv.name in moving:
                with contextlib.suppress(Exception):
                    drv.quick_stop()
        self._update_activity()
        self.status_changed()        # the snapshot taken at a fault's state change still listed them

    def estop(self, reason: str) -> None:
        """Control thread: quick-stop every drive now and latch the estop state (``reset``
        ends it). Takes nothing from a payload and awaits nothing. The drives' quick stop
        frames go first; the state, the loop's controllers and the status follow. During
        start-up (no rig or loop yet) it stops the drives there are and latches the state:
        the rig comes up in estop."""
        rig, loop = self.rig, self.loop
        if rig is not None:
            for drv in rig.drives:
                try:
                    drv.quick_stop()
                except Exception:
                    log.exception("estop: the quick stop of %s failed", drv.name)
        self.state.estop(reason if loop is not None else f"estop during start-up ({reason})")
        if loop is not None:
            try:
                loop.stop_all(reason=f"e-stop: {reason}", quick=True)
                self._update_activity()
            except Exception:
                log.exception("estop: stopping the controllers failed (the drives are quick-stopped)")
        self.status_changed()

    async def reset_devices(self) -> list[str]:
        """Configure again and start the nodes that rebooted (node_recovery.py), then
        fault_reset every faulted drive; what is still faulted after it."""
        still = []
        if self._sim_watch is not None and not self._sim.alive:
            return [f"hand-sim: {self._sim_watch.status}; reset again once the daemon's log says it restarted"]
        redone, failed = await self.reboots.reconfigure_rebooted()
        still.extend(failed)
        for name in redone:
            self._homed.discard(name)        # a table that rebooted lost its home: homed again on enable
        for drv in self.rig.drives:
            if drv.fault is not None:
                try:
                    await drv.fault_reset()
                except (HandbusError, asyncio.TimeoutError) as exc:
                    still.append(f"{drv.name}: {exc}")
        for name, drv in self.rig.drivers.items():
            hb = self.rig.presence.get(name)
            if drv not in self.rig.drives and drv.fault is not None:
                still.append(f"{name}: {drv.fault}")
            elif drv not in self.rig.drives and hb is not None and hb.timeouts and not hb.alive:
                still.append(f"{name}: heartbeat still lost")
        self._pending_faults.clear()
        return still

    async def enable_table(self, table: BallScrewTable) -> None:
        if table.name not in self._homed:       # home once per daemon run: where the table stood
            await self.rig.enable(table, Mode.HOMING)
            await table.home(method=35)
            self._homed.add(table.name)
        await self.rig.enable(table, Mode.PROFILE_POSITION)

    def select_controller(self, name: str) -> bool:
        self.selected = name
        current = next((a for a in self.loop.active if a in ctl.CONTROLLERS), None)
        if current is None or current == name:
            self.status_changed()
            return False
        new = ctl.build(name, self.roles, self.params, self.rig.period_s)
        self._switch(current, new)
        self.status_changed()
        return True

    def apply_params_live(self, changed: dict) -> list[str]:
        live = []
        for name in self.loop.active:
            c = self._controllers.get(name)
            if isinstance(c, ctl.ForceHold) and "force" in changed:
                c.reference = changed["force"]
                live.append(f"{name}.force")
            if isinstance(c, ctl.SlipGraspController):
                for key, attr in (("mu", "mu"), ("contact_force", "contact_force"), ("slip_gain", "slip_gain")):
                    if key in changed:
                        setattr(c.law, attr, changed[key])
                        live.append(f"{name}.{key}")
        return live

    async def grasp(self, gripper: ServoAmp, boards: tuple[str, ...], params: dict, controller: str | None = None) -> dict:
        """Close on the object, then hand over (bumpless) to ``controller`` (default: the selected one)."""
        # Refuse a rig without the controller's roles, bad parameters and unstable gains
        # (the catalog entry's own check) before anything moves.
        controller = ctl.build(controller or self.selected, self.roles, params, self.rig.period_s)
        for name in self.stop_controllers_on(gripper.name):
            log.info("grasp: stopped %s first", name)
        close = ctl.closing(self.roles, params, self.rig.period_s)

        def failed() -> str | None:
            if self.sampler.rig_time <= deadline:
                return None
            return (f"the fingers did not touch anything within {params['close_timeout']:g} s (touch = Fz > "
                    f"{params['touch_force']:g} N on {', '.join(boards)}); gripper stopped. Nothing between the "
                    f"fingers? Or a slow machine: handctl daemon set_params close_timeout=30")
        # In rig time: an emulator on a loaded machine runs slower than the wall clock.
        deadline = self.sampler.rig_time + params["close_timeout"]
        await self._until_touched(close, failed, "grasp interrupted while closing (estop, fault or another command "
                                  "stopped it); the gripper is stopped")
        self._switch(close, controller)
        self._update_activity()
        self.status_changed()
        return {"controller": controller.name, "touched_at_position": round(gripper.position, 4),
                "force_target": params["force"] if controller.name in ("force_servo", "pid_grasp") else None}

    async def _until_touched(self, closing, failed, interrupted: str) -> None:
        """Run ``closing`` in the loop until it says ``touched``; CommandError ``interrupted``
        if something else stopped it, asyncio.TimeoutError with what ``failed()`` returns once
        it returns a reason (``closing`` is stopped then)."""
        self._activate(closing)
        self._update_activity()
        self.status_changed()
        while not closing.touched:
            if closing.name not in self.loop.active:
                raise CommandError("wrong_state", interrupted)
            why = failed()
            if why:
                self.loop.deactivate(closing)
                self._update_activity()
                raise asyncio.TimeoutError(why)
            await asyncio.sleep(0.005)

    # -- a multi-finger hand ----------------------------------------------------------------
    async def hand_grasp(self, name: str, params: dict) -> dict:
        """The hand's grasp (the catalog's procedure: approach, contact, hold, then the
        tactile-adaptive force, paper3_hand_grasp.py): its finger joints enabled in cyclic
        synchronous torque, the procedure run in the loop, answered once it adapts."""
        # the controller first: a rig without the roles, bad parameters, an object out of
        # the fingers' reach or unstable gains are refused before anything moves
        procedure = ctl.build(name, self.roles, params, self.rig.period_s)
        await self._torque_mode(self.roles.of(ctl.FINGER_JOINT))

        def failed() -> str | None:
            if procedure.phase != FAILED and self.sampler.rig_time <= deadline:
                return None
            why = (procedure.failure() if procedure.phase == FAILED else
                   f"the hand was still in its {procedure.phase} phase after {params['close_timeout']:g} s")
            return (f"{why}; the hand stopped (zero torque). Nothing between the fingers, or object_radius wrong? "
                    f"Or a slow machine: handctl daemon set_params close_timeout=30")
        deadline = self.sampler.rig_time + params["close_timeout"]
        await self._until_touched(procedure, failed, "grasp interrupted before the hand held the object (estop, "
                                  "fault or another command stopped it); the finger joints are at zero torque")
        self.status_changed()
        hand = procedure.hand
        return {"controller": procedure.name, "phase": procedure.phase,
                "force_target": round(hand.grasp.force, 4),
                "pad_forces": {f.name: round(felt, 4) for f, felt in zip(hand.fingers, procedure.felt)}}

    async def finger_press(self, entry, params: dict, finger: str, timeout_s: float) -> dict:
        """One finger's press (the catalog's finger_press: posture, then the force-constrained
        position mode along the pad normal), its joints in cyclic synchronous torque; answered
        once it presses."""
        procedure = entry.build(self.roles, params, self.rig.period_s)
        joints = procedure.setup.joints
        await self._torque_mode(joints)

        def failed() -> str | None:
            if procedure.phase != "failed" and self.sampler.rig_time <= deadline:
                return None
            why = (procedure.failure() if procedure.phase == "failed" else
                   f"the finger was still in its {procedure.phase} phase after {timeout_s:g} s")
            return f"{why}; the finger stopped (zero torque)"
        deadline = self.sampler.rig_time + timeout_s
        await self._until_touched(procedure, failed, "press interrupted (estop, fault or another command stopped it); "
                                  "the finger joints are at zero torque")
        return {"controller": procedure.name, "finger": finger, "phase": procedure.phase,
                "force": round(procedure.force, 4), "f_max": procedure.f_max}

    async def _torque_mode(self, joints) -> None:
        """Stop what runs on ``joints`` and enable them in cyclic synchronous torque."""
        for joint in joints:
            for running in self.stop_controllers_on(joint):
                log.info("stopped %s first", running)
        for joint in joints:
            drv = self.rig.drivers[joint]
            if drv.power_state != PowerState.OPERATION_ENABLED or drv.mode != Mode.CYCLIC_SYNC_TORQUE:
                await self.rig.enable(drv, Mode.CYCLIC_SYNC_TORQUE)

    async def hand_release(self) -> dict:
        """Let go with the hand: the procedure's fingertips back in position mode to where they
        hung before the grasp (paper3_hand_grasp's release); its controller stops once they
        are there. Answered at once, as the gripper's release is."""
        running = [c for n, c in self._controllers.items() if n in self.loop.active and hasattr(c, "release")]
        if not running:
            return {"stopped": [], "opening_s": 0.0}
        procedure = running[0]
        opening_s = procedure.release()
        self._release_task = asyncio.create_task(self._stop_when_open(procedure, opening_s), name="hand-release")
        return {"stopped": [], "releasing": procedure.name, "opening_s": opening_s}

    async def _stop_when_open(self, procedure, opening_s: float) -> None:
        deadline = self.sampler.rig_time + opening_s + 5.0
        while not procedure.released and procedure.name in self.loop.active and self.sampler.rig_time < deadline:
            await asyncio.sleep(0.01)
        if procedure.name in self.loop.active and self._controllers.get(procedure.name) is procedure:
            self.loop.deactivate(procedure)
            self._update_activity()
