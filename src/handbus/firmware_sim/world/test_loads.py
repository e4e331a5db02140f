"""Known test loads on the emulated rig's sensors, for calibration (handctl calibrate).

On the real rig a person hangs weights on the fingertip ("hang 1.0 kg at +Fz") or presses a
pad evenly; on the emulated rig the calibration tool applies the same loads itself, here.

F/T sensor (:class:`FtTestLoad`): a wrench given in the SENSOR frame (Fx Fy Fz [N], Mx My
Mz [N*m] about the sensor origin, the frame ``World.ft_wrench`` reports in) is applied to
the body beyond the sensor (the fingertip) through MuJoCo's ``xfrc_applied``
(``World.set_body_wrench``), and the opposite wrench to the body the sensor is mounted on
(the finger carriage). That is a load frame clamped across the sensor, as a calibration
fixture is: the load reaches the sensor and nothing else, so the finger, the drive train
and the object do not move however large the load (a bare push on the fingertip would
slide the finger open against a disabled motor, and close it onto the object for -Fz).
In statics the sensor then reads exactly the applied wrench; the fingertip spring settles
within a few milliseconds (4e5 N/m on 5 g, damping ratio 0.2).

World-frame force and torque are recomputed from the site's pose before every physics
substep (a pre-step hook), so the load stays fixed in the sensor frame even if the
fingertip turns.

Tactile pad (:class:`PadTestPressure`): a uniform pressure added to what the pad feels, the
emulated counterpart of a pressure bladder pressed evenly on the pad (there is no way to
make MuJoCo contacts cover every taxel evenly). It wraps the array's pressure source.
"""

from __future__ import annotations

import mujoco
import numpy as np

from handbus.firmware_sim.sensor_sources import PRESSURE_SHAPE, PressureSource

__all__ = ["FtTestLoad", "PadTestPressure"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


class FtTestLoad:
    """A known wrench across the F/T sensor at ``site`` of ``world`` (see the module doc).

    ``apply(wrench)`` sets it (sensor frame, N and N*m), ``clear()`` removes it, and
    ``close()`` also unregisters the pre-step hook. ``wrench`` is the load in force now.
    """

    def __init__(self, world, site: str):
        model = world.model
        site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if site_id < 0:
            raise ValueError(f"no site named {site!r} in the model (the F/T sites: ft_left, ft_right)")
        self.world = world
        self.site = site
        self._site = site_id
        self._child = int(model.site_bodyid[site_id])          # the fingertip, beyond the sensor
        self._parent = int(model.body_parentid[self._child])   # the carriage it is mounted on
        if self._parent == 0:
            raise ValueError(f"site {site!r} sits on a body fixed to the world: nothing to load across")
        self._child_name = model.body(self._child).name
        self._parent_name = model.body(self._parent).name
        self.wrench = np.zeros(6)
        self._hook = None

    def apply(self, wrench) -> None:
        """Load the sensor with ``wrench`` (Fx Fy Fz N, Mx My Mz N*m, sensor frame) from now on."""
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"test load must be 6 finite numbers (Fx Fy Fz N, Mx My Mz N*m), got {wrench!r}")
        with self.world.lock:
            self.wrench = w.copy()
            if self._hook is None:
                self._hook = self.world.add_pre_step(self._update)
            self._update(self.world, 0.0)

    def clear(self) -> None:
        """No load from now on (the hook stays until close())."""
        with self.world.lock:
            self.wrench = np.zeros(6)
            self.world.clear_body_wrench(self._child_name)
            self.world.clear_body_wrench(self._parent_name)

    def close(self) -> None:
        with self.world.lock:
            self.clear()
            if self._hook is not None:
                self.world.remove_pre_step(self._hook)
                self._hook = None

    def _update(self, world, dt: float) -> None:
        """Sensor-frame wrench -> world-frame xfrc_applied of fingertip and carriage."""
        d = world.data
        R = d.site_xmat[self._site].reshape(3, 3)     # columns: the sensor axes in the world
        p = d.site_xpos[self._site]
        force = R @ self.wrench[:3]
        torque = R @ self.wrench[3:]                   # about the sensor origin p
        # xfrc_applied acts at each body's centre of mass: move the torque there
        child_com, parent_com = d.xipos[self._child], d.xipos[self._parent]
        on_child = np.concatenate((force, torque + _cross(p - child_com, force)))
        on_parent = np.concatenate((-force, -torque + _cross(p - parent_com, -force)))
        world.set_body_wrench(self._child_name, on_child)
        world.set_body_wrench(self._parent_name, on_parent)


class PadTestPressure:
    """A pressure source: the pad's own (``source``) plus a uniform test pressure in Pa.

    Install it as a tactile array's source (``node.source = PadTestPressure(node.source)``),
    then set ``pressure_pa``; 0 passes the pad's own pressure through unchanged.
    """

    def __init__(self, source: PressureSource):
        self.source = source
        self.pressure_pa = 0.0

    def __call__(self, sim_time: float) -> np.ndarray:
        base = np.asarray(self.source(sim_time), dtype=float)
        if self.pressure_pa:
            return base + np.full(PRESSURE_SHAPE, float(self.pressure_pa))
        return base
