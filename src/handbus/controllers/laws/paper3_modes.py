"""Third paper (Adaptive Grasping by Multi Fingered Hand ...), eqs. 8-12: position, force and force-constrained position modes with cross-faded switching.

Per contact-frame component (the paper selects the mode on each DOF), with P, P_dot, F
the measured P_CNT, P_dot_CNT, F_CNT (eqs. 6-7) and F the force the fingertip exerts:

    force mode                  F_ref = K_PF (F_cmd - F)                             (8)
    position mode               F_ref = K_PF (F_pos - F)                             (9)
                                F_pos = K_VP (K_PP (P_cmd - P) - P_dot)              (10, 12)
    force-constrained position  F_ref = K_PF (clip(F_pos, -F_max, +F_max) - F)       (11)

(The equations print K_DP for the velocity gain, the text K_VP = 30; one gain.) F_ref goes
through eq. 5 and the disturbance observer: against a wall the observer integrates the
force error, so every mode settles at its target force exactly.

Switching (Fig. 5, SW1/SW2): every mode's target (F_cmd, F_pos, clip(F_pos)) is computed
live every tick and the target fed to the force loop is their weighted sum; a switch ramps
the weights linearly from where they are to the new mode over ``crossfade_time``, so the
target, F_ref and the commanded acceleration stay continuous, also for a switch in the
middle of a fade (SW2's F_max <-> F_cmd transition is the same fade). `reset` starts a
fade from the measured force (F_ref = 0 at activation), so activation never jumps to a
stale target. The paper gives no fade time; 0.1 s is assumed (short against its 4 s
phases, long against the 30 ms force loop).

Units. The paper prints K_PP = 50, K_VP = 30, K_PF = 1500 without units. We read K_PP in
1/s and K_VP in N s/m (F_pos is a force, compared with F_max in eq. 11). A moment
component needs its own K_VP in N m s/rad (gains are per axis): 30 N s/m times the square
of a lever, e.g. (50 mm)^2, keeps its loop like the force components'.
K_PF cannot be the plain N/N ratio: against a rigid wall the fingertip force answers F_ref
at once, so the sampled force loop has gain K_PF per tick and diverges for K_PF >= 1.
The SI gain is kappa = K_PF * ``k_pf_unit``. With the observer of eq. 2 a rigid-wall
force step is first order with time constant (1 + kappa)/(kappa g_dis) (plus an
initial jump of kappa/(1 + kappa) of the step), so the paper's 30 ms at g_dis = 140 rad/s
(the middle of its 120-160) gives kappa = 1/(140 * 0.030 - 1) = 0.3125, i.e. k_pf_unit =
1/4800: calibrated from that one reported number, not derived. The same kappa makes the
free-space position loop s^2 + (kappa K_VP/m) s + kappa K_VP K_PP/m, damping ratio 0.4-0.7
for fingertip masses m of 0.1-0.3 kg (heavier fingertips ring: raise K_VP).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from . import _checks as checks

PAPER_K_PP = 50.0      # 1/s
PAPER_K_VP = 30.0      # N s/m
PAPER_K_PF = 1500.0    # paper units, see k_pf_unit
#: SI newtons of F_ref per newton of force error per paper unit of K_PF (see module doc).
PAPER_K_PF_UNIT = 1.0 / 4800.0
DEFAULT_CROSSFADE_S = 0.1


class Mode(IntEnum):
    """Control mode of one contact-frame component (index into the fade weights)."""
    POSITION = 1
    FORCE_CONSTRAINED_POSITION = 2
    FORCE = 3


_HOLD = 0          # the measured force at activation: the source of the first fade
_SOURCES = 4


class ForcePositionModes:
    """Eqs. 8-12 on ``axes`` contact-frame components: measured state -> F_ref (N, N m).

    ``force_limit`` F_max (N; scalar or per axis, >= 0) is used by the force-constrained
    mode. ``modes``: the initial mode per axis (a Mode or a sequence of them).
    """

    def __init__(self, axes: int = 4, *, k_pp=PAPER_K_PP, k_vp=PAPER_K_VP, k_pf=PAPER_K_PF,
                 k_pf_unit: float = PAPER_K_PF_UNIT, force_limit=1.0,
                 crossfade_time: float = DEFAULT_CROSSFADE_S, modes=Mode.POSITION):
        if isinstance(axes, bool) or not isinstance(axes, int) or axes < 1:
            raise ValueError(f"axes must be a whole number >= 1, got {axes!r}")
        self.axes = axes
        self.k_pp = checks.per_axis("k_pp", k_pp, axes, minimum=0.0, unit="1/s")
        self.k_vp = checks.per_axis("k_vp", k_vp, axes, minimum=0.0, unit="N s/m")
        self.k_pf = checks.per_axis("k_pf", k_pf, axes, minimum=0.0, strict=True)
        self.k_pf_unit = checks.positive("k_pf_unit", k_pf_unit)
        self.force_limit = checks.per_axis("force_limit", force_limit, axes, minimum=0.0, unit="N")
        self.crossfade_time = checks.positive("crossfade_time", crossfade_time, "s")
        self._modes = self._mode_array(modes)
        self.reset(np.zeros(axes), np.zeros(axes), np.zeros(axes))

    @property
    def kappa(self) -> np.ndarray:
        """The SI force-loop gain K_PF * k_pf_unit (N of F_ref per N of force error)."""
        return self.k_pf * self.k_pf_unit

    @property
    def modes(self) -> tuple[Mode, ...]:
        return tuple(Mode(int(m)) for m in self._modes)

    @property
    def fading(self) -> bool:
        return bool(np.any(self._progress < 1.0))

    def _mode_array(self, modes) -> np.ndarray:
        values = [modes] * self.axes if isinstance(modes, (Mode, int)) else list(modes)
        if len(values) != self.axes:
            raise ValueError(f"modes must name one mode per axis ({self.axes}), got {modes!r}")
        try:
            return np.array([int(Mode(v)) for v in values])
        except ValueError:
            raise ValueError(f"modes must be Mode values ({', '.join(m.name for m in Mode)}), "
                             f"got {modes!r}") from None

    def _vector(self, name: str, value) -> np.ndarray:
        return checks.per_axis(name, value, self.axes)

    def reset(self, position, velocity, force, modes=None) -> None:
        """Activate from the measured P_CNT, P_dot_CNT, F_CNT: the position command holds
        the measured position, the force command the measured force, and the target fades
        from the measured force into the modes (``modes`` or the current ones)."""
        self._hold_position = self._vector("position", position)
        self._vector("velocity", velocity)
        self._hold_force = self._vector("force", force)
        if modes is not None:
            self._modes = self._mode_array(modes)
        start = np.zeros((self.axes, _SOURCES))
        start[:, _HOLD] = 1.0
        self._start_weights = start
        self._progress = np.zeros(self.axes)
        self.target = self._hold_force.copy()
        self.force_ref = np.zeros(self.axes)

    def _weights(self) -> np.ndarray:
        end = np.zeros((self.axes, _SOURCES))
        end[np.arange(self.axes), self._modes] = 1.0
        s = self._progress[:, None]
        return (1.0 - s) * self._start_weights + s * end

    def set_modes(self, modes) -> None:
        """Switch the axes whose mode changes; each fades from its present blend."""
        new = self._mode_array(modes)
        changed = new != self._modes
        if not np.any(changed):
            return
        current = self._weights()
        self._start_weights[changed] = current[changed]
        self._progress[changed] = 0.0
        self._modes = np.where(changed, new, self._modes)

    def update(self, position, velocity, force, dt: float, position_cmd=None, force_cmd=None) -> np.ndarray:
        """One tick: measured P_CNT (m, rad), P_dot_CNT (m/s, rad/s), F_CNT (N, N m),
        commands P_cmd and F_cmd (None: hold the values at activation) -> F_ref."""
        dt = checks.period(dt)
        position = self._vector("position", position)
        velocity = self._vector("velocity", velocity)
        force = self._vector("force", force)
        p_cmd = self._hold_position if position_cmd is None else self._vector("position_cmd", position_cmd)
        f_cmd = self._hold_force if force_cmd is None else self._vector("force_cmd", force_cmd)

        progress = self._progress + dt / self.crossfade_time
        # snap what float steps leave a hair short (400 x 0.0025 < 1), so a fade ends on time
        self._progress = np.where(progress > 1.0 - 1e-9, 1.0, progress)
        f_pos = self.k_vp * (self.k_pp * (p_cmd - position) - velocity)          # eqs. 10, 12
        targets = np.empty((self.axes, _SOURCES))
        targets[:, _HOLD] = self._hold_force
        targets[:, Mode.POSITION] = f_pos                                      # eq. 9
        targets[:, Mode.FORCE_CONSTRAINED_POSITION] = np.clip(f_pos, -self.force_limit, self.force_limit)  # eq. 11
        targets[:, Mode.FORCE] = f_cmd                                         # eq. 8
        self.target = np.sum(self._weights() * targets, axis=1)
        self.force_ref = self.kappa * (self.target - force)
        return self.force_ref.copy()
