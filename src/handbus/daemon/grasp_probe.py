"""The grasp controller's force against its reference, read from outside the loop.

Both grasp controllers (daemon/controllers.py: force_servo, slip_grasp) keep the per-finger
grasp force F they measured and the reference F_r they track (``force``, ``reference``)
as plain floats updated once per period; reading them from another thread (the MCAP
recorder's writer, the live view's publisher) takes no lock and costs the loop nothing.
Nothing is produced while no grasp controller runs.
"""

from __future__ import annotations

from handbus.recording.mcap_schemas import Message, grasp_force


def grasp_messages(daemon, now_ns: int) -> list[Message]:
    loop, sampler = daemon.loop, daemon.sampler
    if loop is None or sampler is None:
        return []
    for name in loop.active:
        controller = daemon._controllers.get(name)
        if controller is not None and hasattr(controller, "force") and hasattr(controller, "reference"):
            return [grasp_force(sampler.rig_time, controller.force, controller.reference, name, now_ns)]
    return []
