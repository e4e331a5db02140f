"""The MuJoCo world of the reference rig: plain synchronous physics with typed accessors.

The firmware emulators (servo amplifier, ball-screw table, F/T boards, tactile arrays) are
bound to one :class:`World`. They act on it only through this API: motor torque and table
setpoints go in, joint states, F/T wrenches, tactile images and contact quantities come
out. Servo loops that must run at the physics rate register a pre-step hook, called before
every physics substep.

Threading: a World is not asyncio code and never touches an event loop. The clock module
runs it on a worker thread (``mj_step`` releases the GIL); every public method takes the
world's re-entrant lock, so readers on other threads see whole substeps only.

Time: the world counts substeps; ``time`` is ``substeps * physics_dt`` (no accumulated float
drift), and :meth:`advance` keeps an exact running target so that any sequence of durations
lands on the nearest substep of their exact sum.

Friction: the pads make frictionless MuJoCo contacts; the world adds their Coulomb friction
(an elasto-plastic bristle model, ``friction.py``) before every substep. The object's contact
with the table keeps MuJoCo's elliptic-cone friction.

Derived quantities (contacts, sensors, site poses) are recomputed lazily with ``mj_forward``
when read after a step; that call does not change the trajectory (checked bit for bit).
Calling ``step``/``advance`` from inside a running asyncio event loop raises RuntimeError
(unless ``steps_in_event_loop``: the in-process lock-step link, on purpose).

Where things are: this module has World's state, stepping, hooks, joints, the motor and the
table; loading and binding the model and GraspGeometry are in world_model.py, the readings
(object, fingertips, pad contacts, tactile images, F/T) in world_sensing.py. World,
GraspGeometry, PhysicsError and PreStepHook import from here as before.
"""

from __future__ import annotations

import asyncio
import math
import threading
from fractions import Fraction
from pathlib import Path
from typing import Callable, Iterable

import mujoco
import numpy as np

from handbus.errors import ConfigError, HandbusError
from handbus.protocol.tactile_layout import PAD_HEIGHT_M, PAD_WIDTH_M

from .friction import PadFriction, PadFrictionSet, bristle_gains
# World's construction (loading, binding, the grasp geometry) and its readings (object, pads,
# tactile, F/T) are in their own modules; the names callers import from here stay importable.
from .world_model import _OBJ, _REQUIRED, _SIDES, GraspGeometry, _positive, _WorldModel  # noqa: F401
from .world_sensing import PAD_LAYER_STIFFNESS_N_M, _WorldSensing  # noqa: F401

__all__ = ["World", "GraspGeometry", "PhysicsError", "PreStepHook"]

PreStepHook = Callable[["World", float], None]
_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
_FREE_JOINT = int(mujoco.mjtJoint.mjJNT_FREE)
_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


class PhysicsError(HandbusError):
    """The simulation diverged (MuJoCo reported bad accelerations and reset the state)."""


# every accepted spelling of a side, looked up once (the F/T boards name their site per sample)
_SIDE_OF = {name: s for s in _SIDES for name in (s, f"pad_{s}", f"ft_{s}", f"tip_{s}", f"finger_{s}")}


def _side(name: str) -> str:
    s = _SIDE_OF.get(name) if isinstance(name, str) else None
    if s is not None:
        return s
    raise ConfigError(f"unknown side {name!r}: use 'left' or 'right' (or pad_/ft_ prefixed)")


class World(_WorldModel, _WorldSensing):
    """The reference rig in MuJoCo. Build with :meth:`from_file` or :meth:`reference`.

    Other rigs subclass it (``hand_world.HandWorld``): they bind their own names
    (``_bind_names``/``_bind_views``/``_compute_geometry``), name their pads and F/T sites
    (``_pad_keys``/``_ft_keys`` and the ``_pad_key``/``_ft_key`` lookups) and keep the
    rest: stepping, time, hooks, joints, the object, pad friction, tactile images, F/T.

    Where the methods are: construction and binding (``from_file``, ``reference``, ``_bind_*``,
    ``_compute_geometry``) in world_model.py; the object, pads, tactile images and F/T in
    world_sensing.py; stepping, hooks, joints, the motor and the table here.
    """

    #: The pads (pad_<key> geom, pad_<key>_surface site) and F/T sites (ft_<key>) by key.
    _pad_keys: tuple[str, ...] = _SIDES
    _ft_keys: tuple[str, ...] = _SIDES

    @staticmethod
    def _pad_key(name: str) -> str:
        """The pad key of any accepted spelling of a pad ("left", "pad_left", ...)."""
        return _side(name)

    @staticmethod
    def _ft_key(name: str) -> str:
        """The F/T key of any accepted spelling of an F/T site ("left", "ft_left", ...)."""
        return _side(name)

    def __init__(self, model: mujoco.MjModel, *, path: Path, seed: int = 0) -> None:
        self._path = Path(path)
        self.model = model
        self.data = mujoco.MjData(model)
        self._seed = seed
        self._lock = threading.RLock()
        #: Steps may run inside a running asyncio loop: set by the in-process lock-step link
        #: (firmware_sim/runner.py), where the host's loop has nothing else to do during a step.
        self.steps_in_event_loop = False
        self._hooks: list[PreStepHook] = []
        # body id -> (6,) world-frame wrench added to xfrc_applied every substep (set_body_wrench)
        self._body_wrenches: dict[int, np.ndarray] = {}
        self._dt = float(model.opt.timestep)
        self._dt_frac = Fraction(self._dt)
        self._steps = 0
        # Requested time = _requested_steps * dt + _requested_extra (exact). step() only adds
        # whole substeps, so it bumps an int: a Fraction add per substep cost ~10 us, as much
        # as the physics of the substep. advance() keeps the remainder exact.
        self._requested_steps = 0
        self._requested_extra = Fraction(0)
        self._fresh = False
        self._slip_ref: dict[str, np.ndarray] = {}
        self._bind_names()
        self._bind_views()
        self._geometry = self._compute_geometry()
        inertia = float(np.min(model.body_inertia[self._object_body]))
        gains = bristle_gains(self.object_mass, inertia, PAD_WIDTH_M, PAD_HEIGHT_M, self._dt)
        self._pads = {
            s: PadFriction(
                pad_geom=self._pad_geom[s],
                pad_site=self._pad_site[s],
                tip_body=int(model.geom_bodyid[self._pad_geom[s]]),
            )
            for s in self._pad_keys
        }
        self._friction = PadFrictionSet(
            model,
            [self._pads[s] for s in self._pad_keys],
            object_geom=self._object_geom,
            object_body=self._object_body,
            gains=gains,
            mu=self.object_friction,
        )
        self._friction_bodies = frozenset({self._object_body, *(p.tip_body for p in self._pads.values())})
        self.reset()
    # ------------------------------------------------------------------ properties
    @property
    def path(self) -> Path:
        return self._path

    @property
    def physics_dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        """Simulated time (s): substeps taken since construction or reset times physics_dt."""
        return self._steps * self._dt

    @property
    def substeps(self) -> int:
        return self._steps

    @property
    def lock(self) -> threading.RLock:
        """Hold it to read several quantities of one and the same substep from another thread."""
        return self._lock

    @property
    def object_mass(self) -> float:
        return float(self.model.body_subtreemass[self._object_body])

    @property
    def object_friction(self) -> float:
        return float(self.model.geom_friction[self._object_geom, 0])

    def grasp_geometry(self) -> GraspGeometry:
        return self._geometry

    @property
    def pad_friction_gains(self):
        """Bristle gains of the pad friction model (friction.BristleGains, per pad)."""
        return self._friction.gains

    def min_grasp_force(self) -> float:
        """m g / (2 mu): the smallest grasp force per finger that holds the object (eq. 9)."""
        g = float(np.linalg.norm(self.model.opt.gravity))
        return self.object_mass * g / (2.0 * self.object_friction)

    # ------------------------------------------------------------------ external wrenches
    def set_body_wrench(self, body: str, wrench: Iterable[float]) -> None:
        """Apply an external wrench to ``body`` at every substep until cleared: (Fx, Fy, Fz,
        Tx, Ty, Tz) in N and N m, world frame, the torque about the body's centre of mass
        (MuJoCo's xfrc_applied convention). Added after the pad friction, which rewrites the
        fingertips' xfrc_applied entries at every substep. For known test loads
        (handbus.firmware_sim.world.test_loads); the F/T sensors feel it like any other load."""
        b = self._id("body", body)
        w = np.array(list(wrench), dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"body wrench needs 6 finite numbers (N, N m), got {wrench!r}")
        with self._lock:
            self._body_wrenches[b] = w
            self._fresh = False

    def clear_body_wrench(self, body: str | None = None) -> None:
        """Remove the external wrench of ``body`` (None: of every body)."""
        with self._lock:
            bodies = list(self._body_wrenches) if body is None else [self._id("body", body)]
            for b in bodies:
                if self._body_wrenches.pop(b, None) is not None:
                    self.data.xfrc_applied[b] = 0.0   # friction rewrites its own bodies' next
            self._fresh = False

    # ------------------------------------------------------------------ stepping
    def add_pre_step(self, callback: PreStepHook) -> PreStepHook:
        """Run ``callback(world, dt)`` before every physics substep (firmware servo loops)."""
        if not callable(callback):
            raise TypeError(f"pre-step hook must be callable, got {callback!r}")
        with self._lock:
            self._hooks.append(callback)
        return callback

    def remove_pre_step(self, callback: PreStepHook) -> None:
        with self._lock:
            self._hooks.remove(callback)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics substeps (pre-step hooks run before each)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"step count must be a non-negative integer, got {n!r}")
        self._refuse_event_loop()
        with self._lock:
            self._requested_steps += int(n)
            self._run(int(n))

    def advance(self, duration: float) -> int:
        """Advance by ``duration`` seconds of simulated time; returns the substeps taken.

        The world keeps the exact sum of all requested durations and steps to the substep
        nearest to it, so repeated calls (e.g. a 1/38.8 s frame period) never drift.
        """
        dur = float(duration)
        if not math.isfinite(dur) or dur < 0.0:
            raise ValueError(f"duration must be a finite non-negative number of seconds, got {duration!r}")
        self._refuse_event_loop()
        with self._lock:
            self._requested_extra += Fraction(dur)
            n = round(self._requested_steps + self._requested_extra / self._dt_frac) - self._steps
            if n > 0:
                self._run(n)
            return max(n, 0)

    def _refuse_event_loop(self) -> None:
        # asyncio._get_running_loop() (what get_running_loop wraps) returns None instead of
        # raising: this runs at every substep and the raise/catch cost more than the check
        if self.steps_in_event_loop or asyncio._get_running_loop() is None:
            return
        raise RuntimeError(
            "World.step/advance called from inside a running asyncio event loop: physics must "
            "run on a worker thread (e.g. asyncio.to_thread(world.advance, dt))"
        )

    def _run(self, n: int) -> None:
        if n == 0:
            return
        m, d = self.model, self.data
        # a live view of the warning counters: d.warning[i].number builds a wrapper object
        # per access (~1.3 us, twice per substep), indexing the view costs ~0.1 us
        warnings = d.warning.number
        bad = _BADQACC
        before = int(warnings[bad])
        dt = self._dt
        friction = self._friction
        step = mujoco.mj_step
        for _ in range(n):
            for hook in tuple(self._hooks):
                hook(self, dt)
            self._pad_friction(commit=True)
            step(m, d)
            friction.record(d)
            self._steps += 1
            self._fresh = False
            if warnings[bad] != before:
                break
        d.time = self._steps * self._dt
        self._fresh = False
        if warnings[bad] != before:
            raise PhysicsError(
                f"{self._path.name}: simulation diverged at t = {self.time:.6f} s "
                f"(MuJoCo bad qacc warning; state was reset by MuJoCo)"
            )

    def reset(self) -> None:
        """Back to the initial state: fingers open, object on the table, commands zero,
        time 0. Registered pre-step hooks stay registered (their own state is theirs)."""
        with self._lock:
            mujoco.mj_resetData(self.model, self.data)
            self.data.qfrc_applied[:] = 0.0
            self.data.xfrc_applied[:] = 0.0
            self.data.ctrl[:] = 0.0
            self._steps = 0
            self._requested_steps = 0
            self._requested_extra = Fraction(0)
            self.rng = np.random.default_rng(self._seed)
            self._friction.reset()
            mujoco.mj_forward(self.model, self.data)
            self._friction.record(self.data)
            self._fresh = True
            self.mark_slip_reference()

    def _pad_friction(self, *, commit: bool) -> None:
        """Pad friction for the current state into xfrc_applied (see friction.py)."""
        m, d, f = self.model, self.data, self._friction
        if f.in_contact:
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
        f.apply(d, self._dt, commit=commit)
        # after the friction, which rewrites its bodies' entries (object, fingertips) at every
        # substep: add to those; any other body's entry is this wrench alone
        for body, wrench in self._body_wrenches.items():
            if body in self._friction_bodies:
                d.xfrc_applied[body] += wrench
            else:
                d.xfrc_applied[body] = wrench

    def _sync(self) -> None:
        if not self._fresh:
            # the friction a step from here would apply, so that sensors see it (pure)
            self._pad_friction(commit=False)
            mujoco.mj_forward(self.model, self.data)
            self._fresh = True

    # ------------------------------------------------------------------ joints and torques
    def _joint_id(self, name: str) -> int:
        try:
            return self._joint[name]
        except KeyError:
            raise ConfigError(
                f"{self._path.name}: unknown joint {name!r}; joints: {', '.join(sorted(self._joint))}"
            ) from None

    def joint_position(self, name: str) -> float | np.ndarray:
        """Position of a joint (m or rad); a copy of qpos (7,) for the object's free joint."""
        info = self._joint_info.get(name)
        if info is None:
            self._joint_id(name)  # raises the ConfigError that lists the joints
        a, _, t = info
        with self._lock:
            if t in _SCALAR_JOINTS:
                return float(self._qpos[a])
            n = 7 if t == _FREE_JOINT else 4
            return self.data.qpos[a : a + n].copy()

    # joint_position's twin on qvel (its own index and sizes: 6 and 3, not 7 and 4), kept
    # apart: both run for every drive at every physics substep.
    def joint_velocity(self, name: str) -> float | np.ndarray:
        """Velocity of a joint (m/s or rad/s); (6,) for a free joint (linear world, angular local)."""
        info = self._joint_info.get(name)
        if info is None:
            self._joint_id(name)  # raises the ConfigError that lists the joints
        _, a, t = info
        with self._lock:
            if t in _SCALAR_JOINTS:
                return float(self._qvel[a])
            n = 6 if t == _FREE_JOINT else 3
            return self.data.qvel[a : a + n].copy()

    def set_joint_torque(self, name: str, tau: float) -> None:
        """Apply a generalized force (N m on hinges, N on slides) to a joint until changed.

        The motor goes through its <motor> actuator, other scalar joints through qfrc_applied.
        """
        t = float(tau)
        if not math.isfinite(t):
            raise ValueError(f"torque for joint {name!r} must be finite, got {tau!r}")
        info = self._joint_info.get(name)
        if info is None:
            self._joint_id(name)  # raises the ConfigError that lists the joints
        _, dof, jtype = info
        with self._lock:
            ctrl = self._torque_ctrl.get(name)
            if ctrl is not None:
                self._ctrl[ctrl] = t
            elif jtype in _SCALAR_JOINTS:
                self._qfrc_applied[dof] = t
            else:
                raise ConfigError(f"joint {name!r} is not a scalar joint; cannot apply a torque")
            self._fresh = False

    def joint_torque(self, name: str) -> float:
        """The torque last set with :meth:`set_joint_torque` (0 after reset)."""
        j = self._joint_id(name)
        with self._lock:
            if name in self._torque_ctrl:
                return float(self.data.ctrl[self._torque_ctrl[name]])
            return float(self.data.qfrc_applied[self.model.jnt_dofadr[j]])

    def set_motor_angle(self, theta: float) -> None:
        """Teleport the drive train (test and homing helper): motor at ``theta`` rad, both
        fingers at k2 * theta, fingertip springs relaxed, all three at rest."""
        th = float(theta)
        if not math.isfinite(th):
            raise ValueError(f"motor angle must be finite, got {theta!r}")
        m, d, k2 = self.model, self.data, self._geometry.k2
        with self._lock:
            for name, q in (("motor", th), ("finger_left", k2 * th), ("finger_right", k2 * th),
                            ("tip_left", 0.0), ("tip_right", 0.0)):
                j = self._joint[name]
                d.qpos[m.jnt_qposadr[j]] = q
                d.qvel[m.jnt_dofadr[j]] = 0.0
            self._teleported()

    def place_object(self, position: Iterable[float], quaternion: Iterable[float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        """Teleport the object (test and scenario helper) to a world position (m) and
        orientation (w, x, y, z), at rest; the slip reference is re-marked."""
        pos = np.asarray(list(position), dtype=float)
        quat = np.asarray(list(quaternion), dtype=float)
        if pos.shape != (3,) or quat.shape != (4,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
            raise ValueError(f"object pose needs 3 finite coordinates and a quaternion of 4, got {position!r}, {quaternion!r}")
        qn = float(np.linalg.norm(quat))
        if qn <= 0.0:
            raise ValueError("object quaternion must not be zero")
        with self._lock:
            a, v = self._object_qadr, self._object_dadr
            self.data.qpos[a : a + 3] = pos
            self.data.qpos[a + 3 : a + 7] = quat / qn
            self.data.qvel[v : v + 6] = 0.0
            self._teleported()
            self.mark_slip_reference()

    def _teleported(self) -> None:
        """After a state edit: friction bristles relaxed, contacts of the new state."""
        m, d = self.model, self.data
        self._friction.reset()
        d.xfrc_applied[:] = 0.0
        mujoco.mj_forward(m, d)
        self._friction.record(d)
        self._fresh = False

    # ------------------------------------------------------------------ table
    def set_table_target(self, position: float, velocity: float = 0.0, acceleration: float = 0.0) -> None:
        """Setpoint of the ball-screw table servo (m, m/s, m/s^2; up positive, 0 = home).

        The servo is kp (position - z) + kv (velocity - zdot) + m_table * acceleration with
        kp = 1e6 N/m, kv = 2000 N s/m, the table's weight compensated. Measured tracking error
        of a constant-acceleration descent with consistent velocity: below 2.6 um at 2 m/s^2,
        of which 2 um is the static sag under the 0.2 kg object (docs/rig_model.md).
        """
        p, v, a = float(position), float(velocity), float(acceleration)
        if not (math.isfinite(p) and math.isfinite(v) and math.isfinite(a)):
            raise ValueError(f"table target must be finite, got {(position, velocity, acceleration)!r}")
        with self._lock:
            c = self._table_ctrl
            ctrl = self._ctrl
            ctrl[c] = p
            ctrl[c + 1] = v
            ctrl[c + 2] = a * float(self._body_subtreemass[self._table_body])
            self._fresh = False

    def table_position(self) -> float:
        with self._lock:
            return float(self._qpos[self._table_qadr])

    def table_velocity(self) -> float:
        with self._lock:
            return float(self._qvel[self._table_dadr])

    def __repr__(self) -> str:
        return (
            f"World({self._path.name}, t={self.time:.4f} s, dt={self._dt}, "
            f"object {self.object_mass:g} kg mu {self.object_friction:g})"
        )
