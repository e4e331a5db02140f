"""Gear friction with presliding for the hand's geared hinge joints (LuGre without Stribeck).

Why: MuJoCo's ``frictionloss`` is Coulomb friction as a soft constraint: inside its band a
joint creeps at a few mrad/s, and a joint that must reverse by a few mrad (the distal joints
in wall-push's force step) sticks until the full 0.08 N m has flipped. A real planetary gear
has presliding instead: below breakaway it deflects elastically (tooth and bearing
compliance, Table I's 0.6 deg of backlash), so mrad-scale motions meet a stiffness, not a
wall, and the friction torque reaches the Coulomb level only over a presliding displacement
``theta_p`` (Dahl 1968; the bristle of the LuGre model, Canudas de Wit et al. 1995).

The model (per joint, joint side, SI): the LuGre bristle without Stribeck and without the
viscous term (the joint's damping already is the motor's back-EMF)::

    dz/dt = w - |w| z / theta_p            (theta_p = Fc / sigma0)
    F     = sat_Fc(sigma0 z + sigma1 dz/dt)  (the torque on the joint is -F)

The saturation at the Coulomb level is ours: in LuGre the damping term adds to the bristle's
force while it is still being strained after a reversal, so the friction passes Fc at speed
(by 2 zeta (dz/dt) / (w_n theta_p) of Fc: 39 % in a 2 Hz, 20 mrad sweep at zeta = 1), which no
breakaway measurement of a gear shows. The cap keeps the damping inside presliding and stays
dissipative (when it acts, dz/dt and w have the same sign and F opposes the motion).

Why LuGre and not Dahl: with Fc constant Dahl's model is the same bristle without sigma1, so
in presliding it is a pure spring on the joint's armature: a 17-45 Hz oscillator per joint at
theta_p = 1 mrad (sigma0 = 80 N m/rad on 1-7 g m^2), undamped at small amplitudes (the
hysteresis loop's area falls as the amplitude cubed), and the servo amps' torque steps at
111 Hz excite it. The bristle damping sigma1 gives that mode a damping ratio
(``damping_ratio`` against the joint's armature; 1 by default: measured in wall-push at
physics_dt 1 ms, 0.2-0.5 let the freed distal joints rock the flat pad off the wall for single
substeps during the force step, 1 does not up to theta_p = 2 mrad (once at 3-5 mrad); Dahl's
0 lost the contact at 227 ticks and failed the 0.5 N hold).
In steady sliding dz/dt = 0 and F = Fc exactly.

Integration, once per physics substep before MuJoCo's step (a World pre-step hook): for the
joint velocity w at the start of the substep the bristle equation is linear in theta
(dz/dtheta = 1 - sgn(w) z / theta_p), so z is advanced exactly over the substep's angle
w dt (an exponential approach to sgn(w) theta_p: never beyond theta_p, whatever the speed);
the torque -F is written to ``qfrc_applied`` of the joint's dof and held through the substep.
Only the linear presliding regime then bounds the step (see :func:`stability_index`).

Nothing else writes ``qfrc_applied`` of the finger joints: their motor torques go through the
<motor> actuators' ``ctrl`` (World.set_joint_torque), World.reset zeroes the array (and
this model's state is zeroed with it), experiments only push the object's free joint.

The world option ``gear_friction="presliding"`` (HandWorld) zeroes the finger joints'
``frictionloss`` in the model spec and stores Fc (the frictionloss it replaced), theta_p and
the damping ratio in the numeric ``handbus_gear_presliding``; the compiled world finds it and
installs this model as its first pre-step hook.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import mujoco
import numpy as np

from handbus.errors import ConfigError

__all__ = ["GEAR_FRICTION_MODELS", "DEFAULT_PRESLIDING_RAD", "DEFAULT_DAMPING_RATIO", "SPEC_NUMERIC",
           "PreslidingSettings", "PreslidingGearFriction", "parse_options", "configure_spec",
           "stability_index", "STABILITY_LIMIT"]

#: World option ``gear_friction``: MuJoCo's Coulomb frictionloss (unchanged model) or this one.
GEAR_FRICTION_MODELS = ("coulomb", "presliding")
#: Presliding displacement theta_p = Fc / sigma0 at the joint (rad) unless ``presliding_rad``.
#: 1 mrad: the order of the elastic wind-up of a small planetary gear under its rated torque,
#: and a tenth of Table I's 0.6 deg (10.5 mrad) backlash.
DEFAULT_PRESLIDING_RAD = 1.0e-3
#: Bristle damping sigma1 as a damping ratio of the presliding spring on the joint's armature:
#: sigma1 = 2 zeta sqrt(sigma0 J_armature). Critical: lighter damping lets the pad chatter on
#: the wall at physics_dt 1 ms (module docstring).
DEFAULT_DAMPING_RATIO = 1.0
#: Numeric element carrying the settings from the spec into the compiled model:
#: [theta_p, damping ratio, Fc of each joint in the order the world names them].
SPEC_NUMERIC = "handbus_gear_presliding"
#: Largest accepted stability index 2a + b (explicit update stable below 4): half the bound.
STABILITY_LIMIT = 2.0


@dataclass(frozen=True)
class PreslidingSettings:
    presliding_rad: float
    damping_ratio: float = DEFAULT_DAMPING_RATIO


def _finite_positive(name: str, value: object, where: str, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{where}: {name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{where}: {name} must be a finite number {bound}, got {value!r}")
    return v


def parse_options(options: dict, where: str) -> PreslidingSettings | None:
    """Take ``gear_friction``, ``presliding_rad`` and ``presliding_damping_ratio`` out of a
    world's ``options`` (the dict is changed); None for the default Coulomb friction."""
    model = options.pop("gear_friction", "coulomb")
    given = {k: options.pop(k) for k in ("presliding_rad", "presliding_damping_ratio") if k in options}
    if model not in GEAR_FRICTION_MODELS:
        raise ConfigError(f"{where}: gear_friction must be one of {', '.join(GEAR_FRICTION_MODELS)}, got {model!r}")
    if model == "coulomb":
        if given:
            raise ConfigError(f"{where}: {', '.join(sorted(given))} needs gear_friction='presliding' "
                              f"(the Coulomb frictionloss has no presliding)")
        return None
    theta = _finite_positive("presliding_rad", given.get("presliding_rad", DEFAULT_PRESLIDING_RAD), where)
    zeta = _finite_positive("presliding_damping_ratio", given.get("presliding_damping_ratio", DEFAULT_DAMPING_RATIO),
                            where, allow_zero=True)
    return PreslidingSettings(theta, zeta)


def configure_spec(spec, joints: Sequence[str], settings: PreslidingSettings, where: str) -> None:
    """Move the friction of ``joints`` (hinges of ``spec``) from MuJoCo's frictionloss to this
    model: record each joint's frictionloss as its Coulomb level Fc, then zero it."""
    coulomb = []
    for name in joints:
        joint = spec.joint(name)
        if joint is None or joint.type != mujoco.mjtJoint.mjJNT_HINGE:
            raise ConfigError(f"{where}: gear friction needs a hinge joint named {name!r}")
        coulomb.append(float(joint.frictionloss))
        joint.frictionloss = 0.0
    spec.add_numeric(name=SPEC_NUMERIC, data=[settings.presliding_rad, settings.damping_ratio] + coulomb)


def stability_index(stiffness: np.ndarray, damping: np.ndarray, inertia: np.ndarray, dt: float) -> np.ndarray:
    """2a + b per joint, a = dt sigma1 / J, b = dt^2 sigma0 / J: the explicit update is stable
    while it is below 4 (and a < 2).

    Why: in presliding (|w dt|, |z| << theta_p) the update is z' = z + dt w, then MuJoCo's
    step w' = w - dt (sigma0 z' + sigma1 w) / J with the torque held; in (z, dt w) its matrix
    [[1, 1], [-b, 1 - a - b]] has determinant 1 - a and trace 2 - a - b, and Jury's test gives
    a < 2 and 2a + b < 4. J is taken as the joint's armature: the mass matrix is the links'
    (positive semi-definite) plus diag(armature), so (M^-1)_ii <= 1 / armature, the worst case.
    With sigma1 = 2 zeta sqrt(sigma0 J): (w_n dt)^2 + 4 zeta w_n dt < 4, w_n = sqrt(sigma0 / J).
    At dt = 1 ms and STABILITY_LIMIT (2, half the bound) the lightest joint (flex 3, 1.06 g m^2)
    accepts theta_p down to 0.37 mrad with zeta = 1 (0.066 mrad with zeta = 0.2). Saturation
    needs no bound: the exponential update keeps |z| <= theta_p at any speed, and the cap at Fc
    only ever lowers the torque."""
    return 2.0 * dt * damping / inertia + dt * dt * stiffness / inertia


class PreslidingGearFriction:
    """The gear friction of a set of hinge joints, a World pre-step hook (module docstring).

    Build with :meth:`from_model` (the settings :func:`configure_spec` compiled into the model)
    and :meth:`install` on the world; :meth:`reset` zeroes the bristles (the world calls it on
    reset and teleport)."""

    def __init__(self, model: mujoco.MjModel, joints: Sequence[str], coulomb: Sequence[float], *,
                 presliding_rad: float, damping_ratio: float = DEFAULT_DAMPING_RATIO, where: str = "model"):
        self.joints = tuple(joints)
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.joints]
        missing = [j for j, i in zip(self.joints, ids) if i < 0]
        if missing:
            raise ConfigError(f"{where}: gear friction for unknown joint(s) {', '.join(missing)}")
        self.dofs = np.array([int(model.jnt_dofadr[i]) for i in ids], dtype=int)
        self.coulomb = np.asarray(coulomb, dtype=float)
        if self.coulomb.shape != (len(self.joints),) or np.any(~np.isfinite(self.coulomb)) or np.any(self.coulomb < 0):
            raise ConfigError(f"{where}: gear friction needs one finite Fc >= 0 (N m) per joint, got {coulomb!r}")
        self.presliding_rad = _finite_positive("presliding_rad", presliding_rad, where)
        self.damping_ratio = _finite_positive("presliding_damping_ratio", damping_ratio, where, allow_zero=True)
        self.armature = np.array(model.dof_armature[self.dofs], dtype=float)
        if np.any(self.armature <= 0.0):
            raise ConfigError(f"{where}: gear friction needs an armature > 0 on every joint (the rotor inertia)")
        self.stiffness = self.coulomb / self.presliding_rad                      # sigma0, N m/rad
        self.damping = 2.0 * self.damping_ratio * np.sqrt(self.stiffness * self.armature)   # sigma1, N m s/rad
        self.dt = float(model.opt.timestep)
        index = stability_index(self.stiffness, self.damping, self.armature, self.dt)
        worst = int(np.argmax(index))
        if index[worst] > STABILITY_LIMIT:
            smallest = self._smallest_presliding(worst)
            raise ConfigError(
                f"{where}: presliding_rad {self.presliding_rad:g} rad is too small for physics_dt {self.dt:g} s: "
                f"joint {self.joints[worst]} (Fc {self.coulomb[worst]:g} N m, armature {self.armature[worst]:g} "
                f"kg m^2) would have stability index {index[worst]:.2f} > {STABILITY_LIMIT:g}; use presliding_rad "
                f">= {smallest:.3g} rad (or a smaller physics_dt, or a smaller presliding_damping_ratio)")
        self.bristle = np.zeros(len(self.joints))            # z, rad
        self.torque = np.zeros(len(self.joints))             # last torque on the joints, N m (-F)
        self._qvel = self._qfrc = None

    def _smallest_presliding(self, i: int) -> float:
        """The theta_p at which joint i's stability index is STABILITY_LIMIT (w_n dt solved)."""
        zeta, limit = self.damping_ratio, STABILITY_LIMIT
        wn_dt = -2.0 * zeta + math.sqrt(4.0 * zeta * zeta + limit)
        stiffness = wn_dt * wn_dt * self.armature[i] / (self.dt * self.dt)
        return float(self.coulomb[i] / stiffness)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, joints: Sequence[str], *,
                   where: str = "model") -> "PreslidingGearFriction | None":
        """The model configure_spec compiled into ``model`` (None if it has none)."""
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, SPEC_NUMERIC)
        if i < 0:
            return None
        a, n = int(model.numeric_adr[i]), int(model.numeric_size[i])
        data = np.array(model.numeric_data[a:a + n], dtype=float)
        if n != 2 + len(joints):
            raise ConfigError(f"{where}: numeric {SPEC_NUMERIC} needs theta_p, the damping ratio and "
                              f"{len(joints)} Coulomb levels, has {n} values")
        return cls(model, joints, data[2:], presliding_rad=float(data[0]), damping_ratio=float(data[1]),
                   where=where)

    def install(self, world) -> "PreslidingGearFriction":
        """Register as a pre-step hook of ``world`` (views of its qvel/qfrc_applied: MuJoCo
        never reallocates them for the life of its MjData)."""
        self._qvel, self._qfrc = world.data.qvel, world.data.qfrc_applied
        world.add_pre_step(self)
        return self

    def reset(self) -> None:
        """Bristles relaxed, no torque (after a world reset or a teleport of the joints)."""
        self.bristle[:] = 0.0
        self.torque[:] = 0.0
        if self._qfrc is not None:
            self._qfrc[self.dofs] = 0.0

    def update(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Advance the bristles over ``dt`` at joint speeds ``velocity`` (rad/s, held over the
        substep); returns the torque on the joints (N m, -F)."""
        theta_p = self.presliding_rad
        angle = np.asarray(velocity, dtype=float) * dt
        target = np.copysign(theta_p, angle)
        target[angle == 0.0] = 0.0                 # at rest the bristle holds (decay 1 below)
        # exact over the substep's angle: z -> sgn(w) theta_p as exp(-|dtheta| / theta_p)
        z = target + (self.bristle - target) * np.exp(-np.abs(angle) / theta_p)
        rate = (z - self.bristle) / dt
        self.bristle = z
        # at most the Coulomb level: the damping acts inside presliding only (module docstring)
        self.torque = -np.clip(self.stiffness * z + self.damping * rate, -self.coulomb, self.coulomb)
        return self.torque

    def __call__(self, world, dt: float) -> None:
        self._qfrc[self.dofs] = self.update(self._qvel[self.dofs], dt)

    def torques(self) -> Mapping[str, float]:
        """The gear friction torque last applied to each joint (N m; opposes the motion)."""
        return dict(zip(self.joints, self.torque.tolist()))

    def __repr__(self) -> str:
        return (f"PreslidingGearFriction({len(self.joints)} joints, theta_p {self.presliding_rad:g} rad, "
                f"zeta {self.damping_ratio:g}, Fc {', '.join(f'{c:g}' for c in np.unique(self.coulomb))} N m)")
