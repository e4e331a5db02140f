"""The daemon's commands for a multi-finger hand (the three-finger rig, role finger_joint):
``grasp`` and ``release`` when the rig has no gripper (the catalog's hand procedure,
motion.py's hand_grasp / hand_release), ``press`` (one finger's force-constrained position
mode, the catalog's finger_press), and, under --sim, ``sim_arm``: the emulated manipulator
the hand hangs on, which is not on the hand's bus (the third paper's arm has its own
controller), lifted or lowered so a grasp can be seen to hold (the reply carries where the
object is and each pad's contact force: the emulator's ground truth), and ``sim_wall``: the
emulated wall plate put ahead of a finger's pad at its start posture.

CommandHandlers takes these from ``HandCommands``; they use its device lookup and checks and
the daemon (``self.d``).
"""

from __future__ import annotations

import numpy as np

from handbus.controllers.catalog import CATALOG
from handbus.controllers.catalog.paper3_force_position import START_POSTURE
from handbus.controllers.catalog.paper3_hand_layout import FINGERS
from handbus.daemon import controllers as ctl
from handbus.daemon.command_replies import CommandError
from handbus.daemon.sim_child import SimControlError
from handbus.rig_binding import finger_setup

PRESS = "finger_press"


class HandCommands:
    """The hand's commands of CommandHandlers (see the module docstring)."""

    def _is_hand(self) -> bool:
        return bool(self.d.roles.of(ctl.FINGER_JOINT)) and not self.d.roles.of("gripper")

    async def cmd_press(self, p: dict) -> dict:
        """One finger to its start posture, then pressing along its pad normal with at most
        ``f_max`` (catalog finger_press); answered once it presses, or with ``timeout`` when
        it met nothing within ``travel``."""
        self._motion("press")
        entry = CATALOG[PRESS]
        missing = ctl.why_not(entry, self.d.roles, inputs_fresh=self.d.inputs_fresh)
        if missing:
            raise CommandError("unknown_device", f"press: rig '{self.d.rig_id}' cannot: " + "; ".join(missing))
        params = {"g_dis": self.d.params["g_dis"]}        # the daemon's observer cut-off (controllers.py)
        for key, value in p.items():
            if key == "finger":
                params[key] = float(FINGERS.index(value))
                continue
            try:
                params[key] = entry.param(key).check(value)
            except ValueError as exc:
                raise CommandError("bad_params", f"press: {exc}; nothing moved") from None
        return await self.d.finger_press(entry, params, p.get("finger", FINGERS[0]), self.d.params["close_timeout"])

    async def cmd_sim_wall(self, p: dict) -> dict:
        """The emulated wall plate ``gap`` m ahead of ``finger``'s pad at its start posture
        (where ``press`` takes it), facing it; the grasp object moved out of the way. --sim only."""
        self._motion("sim_wall")
        sim = self.d.sim_child
        if sim is None:
            raise CommandError("not_sim", "sim_wall refused: this daemon drives a real rig (started without --sim)")
        finger = p.get("finger", FINGERS[0])
        try:
            setup = finger_setup(self.d.spec, finger)
        except ValueError as exc:
            raise CommandError("unknown_device", f"sim_wall: {exc}") from None
        q = np.asarray(START_POSTURE)
        pad = setup.kinematics().forward(q)[0]
        push = setup.contact_frame(q)[:, 0]           # CNT x: the pad normal, the way the finger pushes
        face = pad + float(p.get("gap", 0.005)) * push
        try:
            reply = await sim.control({"op": "wall", "face": face.tolist(), "normal": push.tolist(),
                                       "clear_object": True})
        except SimControlError as exc:
            raise CommandError("unknown_device" if "no wall" in str(exc) else "device_fault", f"sim_wall: {exc}") from None
        return {"finger": finger, "face": reply["face"], "sim_time": reply["sim_time"]}

    async def cmd_sim_arm(self, p: dict) -> dict:
        """Move the emulated arm (and the hand on it) to ``height`` m above home over
        ``time_s``; answered when it is there, with the object's position. --sim only."""
        self._motion("sim_arm")
        sim = self.d.sim_child
        if sim is None:
            raise CommandError("not_sim", "sim_arm refused: this daemon drives a real rig (started without --sim); "
                               "the arm the hand hangs on has its own controller there")
        time_s = float(p.get("time_s", 1.0))
        try:
            reply = await sim.control({"op": "arm_move", "height": float(p["height"]), "time_s": time_s},
                                      timeout_s=30.0 + 10.0 * time_s)
        except SimControlError as exc:
            raise CommandError("unknown_device" if "no manipulator arm" in str(exc) else "device_fault",
                               f"sim_arm: {exc}") from None
        return {"arm_height": reply["arm_position"], "object_position": reply["object_position"],
                "contact_forces": reply["contact_forces"], "sim_time": reply["sim_time"]}
