"""The daemon's commands for a multi-finger hand (the three-finger rig, role finger_joint):
``grasp`` and ``release`` when the rig has no gripper (the catalog's hand procedure,
motion.py's hand_grasp / hand_release), and, under --sim, ``sim_arm``: the emulated
manipulator the hand hangs on, which is not on the hand's bus (the third paper's arm has its
own controller), lifted or lowered so a grasp can be seen to hold (the reply carries where
the object is: the emulator's ground truth).

CommandHandlers takes these from ``HandCommands``; they use its device lookup and checks and
the daemon (``self.d``).
"""

from __future__ import annotations

from handbus.daemon import controllers as ctl
from handbus.daemon.command_replies import CommandError
from handbus.daemon.sim_child import SimControlError


class HandCommands:
    """The hand's commands of CommandHandlers (see the module docstring)."""

    def _is_hand(self) -> bool:
        return bool(self.d.roles.of(ctl.FINGER_JOINT)) and not self.d.roles.of("gripper")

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
                "sim_time": reply["sim_time"]}
