"""The rig under test: the experiments' emulated rig (handbus.experiments.runner.open_rig),
host drivers and emulator in this process, lock-step.

Everything a validation measures goes through the drivers (``handbus.devices.rig.Rig``) and
CAN frames; each ``await session.step()`` is one SYNC, one control period of simulated time.
The MuJoCo world is exposed too, for ground truth the drivers cannot see (object slip) and
for the drive-train constants (``World.grasp_geometry()``): this package is test tooling,
not a controller.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import AsyncIterator

from handbus.experiments.runner import EmulatedRig, open_rig
from handbus.rig_catalog import packaged_rig

#: The reference rig file of the repository (rigs/reference.toml next to src/).
REFERENCE_RIG = packaged_rig("reference")

#: One brought-up rig: ``rig`` (host), ``host`` (emulator), ``world``, ``spec``; ``prepare()``
#: homes the table, tares the F/T boards, baselines the arrays and enables the gripper.
Session = EmulatedRig


@contextlib.asynccontextmanager
async def emulated_rig(rig_path: Path | str | None = None, *, period_s: float | None = None,
                       object_mass: float | None = None,
                       object_friction: float | None = None) -> AsyncIterator[Session]:
    """The emulated rig of ``rig_path`` (default: the reference rig), brought up, torn down on
    leaving. ``period_s`` overrides the rig file's SYNC period; the object's mass and friction
    the rig file's [sim]."""
    session = await open_rig(rig_path=rig_path or REFERENCE_RIG, period_s=period_s,
                             object_mass=object_mass, object_friction=object_friction)
    try:
        yield session
    finally:
        await session.close()
