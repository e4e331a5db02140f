"""Third paper (Adaptive Grasping by Multi Fingered Hand ...), eqs. 14-22: slip-adaptive grasp-force update (Table II) and its constant-gain alternative.

Desired thumb grasp force F = F_CNTy^cmd, fingers i = 0..N_f-1 (0 the thumb), f_i the
normal force each pad's pressure sensor feels, e_Sxi, e_Syi the slip extractor values
(eq. 15) and e_bar their moving averages (`paper3_slip_extractor`):

    F(k) = F(k-1) + F_slip(k) + F_nc(k) + F_sp(k)                                 (14)
    F_slip = sum_i f_i G_Sxi(e_Sxi) e_Sxi + (same in y)                            (16)
    G_S(e) = m_i/T_c (C_Sc + G_S / (1 + exp(-e + O_S)))                            (17)
    F_nc   = sum_i f_i G_Sn(e_Sxi) (e_Sxi - C_sn) + (same in y)                    (18)
    G_Sn(e) = m_i/T_c  G_sn / (1 + exp(a_sn (e - O_sn)))                           (19)
    F_sp   = sum_i f_i m_i/T_c [G_px (e_bar_Sxi - h_pxi) + G_py (e_bar_Syi - h_pyi)]
             over the fingers with e_bar_Sxi < h_pxi and e_bar_Syi < h_pyi         (20)
    F_nc and F_sp only when F_slip < h_slip.

Alternative (eqs. 21-22), the paper's early method, used for the slippery cube:
    F(k) = F(k-1) + F_slip(k) - sum_i G_o f_i(k),   G_o = C_o m_i/T_c,
with the constant gain of its comparison: C_Sc = 0.20, G_S = 0, C_o = 0.017.

Reconstructions and assumptions (the text is garbled or silent here):
- Time base. The increments are per control step of the paper (0.25 ms, Table I): the
  slip values change at the tactile rate, F every control step, and T_c = 500 is the
  paper's "adjustment between the control cycle and the measurement cycle". Our loop runs
  at another rate, so each update applies the paper-step increment times dt / 0.25 ms:
  the force rate in N/s is the paper's whatever the period. h_slip compares the
  paper-step F_slip.
- Eq. 20's condition is printed without the finger index; with per-finger thresholds
  h_px0..2 we read it per finger (a finger contributes its suppression while its own slip
  average is below its thresholds).
- "F must be less than or equal to initial grasp force" cannot be right (F rises to
  several times the 0.3 N start in Fig. 13); we read it as a floor: F never falls below
  ``minimum_force`` (the initial grasp force). F is also capped at ``maximum_force``
  (Table I: 4.0 N at the thumb).
- alpha = 1.5 ("a constant value greater than 1") is listed in Table II but the equation
  that used it did not survive; it is kept, checked, and enters nothing.
- G_py = 0 in Table II, so only the x slip average suppresses: x must be the pad axis
  along which the load slips (gravity when lifting).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from . import _checks as checks

#: The paper's control step, the time base of the per-step increments.
PAPER_STEP_S = 0.25e-3


@dataclass(frozen=True)
class GraspForceParameters:
    """Table II (defaults) for N_f fingers; arrays are per finger (0 = thumb)."""
    m: tuple[float, ...] = (2.5, 1.25, 1.25)          # finger weights m_i
    t_c: float = 500.0
    c_sc: float = 0.002
    g_s: float = 0.013
    o_s: float = 2.0
    h_slip: float = 0.005                             # N per paper step
    c_sn: float = 0.04
    g_sn: float = 0.015
    o_sn: float = 0.012
    a_sn: float = 1000.0
    h_px: tuple[float, ...] = (0.075, 0.025, 0.005)
    h_py: tuple[float, ...] = (0.075, 0.025, 0.005)
    g_px: float = 0.15
    g_py: float = 0.0
    alpha: float = 1.5                                # unused: its equation is lost
    c_o: float = 0.017                                # eq. 22 (alternative law)

    def __post_init__(self):
        fingers = len(self.m)
        if fingers < 1:
            raise ValueError("m must give one weight per finger (at least one)")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                arr = checks.array(f.name, value)
                if arr.shape != (fingers,):
                    raise ValueError(f"{f.name} must have one value per finger ({fingers}), got {value!r}")
                if np.any(arr < 0.0):
                    raise ValueError(f"{f.name} must be >= 0 for every finger, got {value!r}")
            else:
                checks.finite(f.name, value)
        checks.positive("t_c", self.t_c)
        for name in ("c_sc", "g_s", "h_slip", "g_sn", "a_sn", "g_px", "g_py", "c_o"):
            checks.non_negative(name, getattr(self, name))
        if self.alpha <= 1.0:
            raise ValueError(f"alpha must be > 1 (Table II: 1.5), got {self.alpha!r}")

    @property
    def fingers(self) -> int:
        return len(self.m)


#: Table II.
TABLE_II = GraspForceParameters()
#: The constant-gain comparison of eqs. 21-22 (C_Sc = 0.20, G_S = 0, C_o = 0.017).
CONSTANT_GAIN = GraspForceParameters(c_sc=0.20, g_s=0.0, c_o=0.017)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    # 1 / (1 + exp(-x)) without overflow warnings for large |x| (a_sn = 1000 makes them common).
    return 0.5 * (1.0 + np.tanh(0.5 * x))


@dataclass
class GraspForceTerms:
    """The last update's terms in N per paper step (Fig. 12), and the force."""
    slip: float = 0.0
    noise_cancel: float = 0.0
    suppression: float = 0.0
    decrease: float = 0.0          # eq. 21's sum G_o f_i (alternative law)
    force: float = 0.0
    per_finger_slip: np.ndarray = field(default_factory=lambda: np.zeros(0))


class _GraspForceUpdate:
    def __init__(self, params: GraspForceParameters, minimum_force: float, maximum_force: float,
                 paper_step: float):
        if not isinstance(params, GraspForceParameters):
            raise ValueError(f"params must be a GraspForceParameters, got {type(params).__name__}")
        self.params = params
        self.minimum_force = checks.non_negative("minimum_force", minimum_force, "N")
        self.maximum_force = checks.positive("maximum_force", maximum_force, "N")
        if self.maximum_force < self.minimum_force:
            raise ValueError(f"maximum_force ({self.maximum_force} N) must be >= minimum_force "
                             f"({self.minimum_force} N)")
        self.paper_step = checks.positive("paper_step", paper_step, "s")
        self._m = np.array(params.m, dtype=float)
        self._h_px = np.array(params.h_px, dtype=float)
        self._h_py = np.array(params.h_py, dtype=float)
        self.reset(self.minimum_force)

    def reset(self, grasp_force) -> None:
        """Start from the measured (or commanded) thumb grasp force, N."""
        force = checks.non_negative("grasp_force", grasp_force, "N")
        self.force = min(force, self.maximum_force)
        self.terms = GraspForceTerms(force=self.force)

    def _fingers(self, name: str, value) -> np.ndarray:
        return checks.per_axis(name, value, self.params.fingers)

    def _slip(self, f: np.ndarray, e: np.ndarray) -> np.ndarray:
        p = self.params
        gain = self._m / p.t_c * (p.c_sc + p.g_s * _sigmoid(e - p.o_s))            # eq. 17
        return f * gain * e                                                         # eq. 16

    def _apply(self, increment: float, dt: float) -> float:
        previous = self.force
        force = previous + increment * dt / self.paper_step
        force = max(force, min(self.minimum_force, previous))   # decreases stop at the floor
        self.force = float(min(force, self.maximum_force))
        return self.force


class SlipAdaptiveGraspForce(_GraspForceUpdate):
    """Eqs. 14-20 with Table II: per-finger slip values in, desired thumb grasp force out."""

    def __init__(self, params: GraspForceParameters = TABLE_II, *, minimum_force: float = 0.3,
                 maximum_force: float = 4.0, paper_step: float = PAPER_STEP_S):
        super().__init__(params, minimum_force, maximum_force, paper_step)

    def update(self, normal_force, e_sx, e_sy, e_bar_sx, e_bar_sy, dt: float) -> float:
        dt = checks.period(dt)
        p = self.params
        f = self._fingers("normal_force", normal_force)
        e_sx, e_sy = self._fingers("e_sx", e_sx), self._fingers("e_sy", e_sy)
        e_bar_sx, e_bar_sy = self._fingers("e_bar_sx", e_bar_sx), self._fingers("e_bar_sy", e_bar_sy)
        per_finger = self._slip(f, e_sx) + self._slip(f, e_sy)
        slip = float(np.sum(per_finger))
        noise = suppression = 0.0
        if slip < p.h_slip:
            scale = self._m / p.t_c
            for e in (e_sx, e_sy):                                                  # eqs. 18-19
                gain = scale * p.g_sn * _sigmoid(-p.a_sn * (e - p.o_sn))
                noise += float(np.sum(f * gain * (e - p.c_sn)))
            still = (e_bar_sx < self._h_px) & (e_bar_sy < self._h_py)               # eq. 20
            terms = f * scale * (p.g_px * (e_bar_sx - self._h_px) + p.g_py * (e_bar_sy - self._h_py))
            suppression = float(np.sum(np.where(still, terms, 0.0)))
        force = self._apply(slip + noise + suppression, dt)
        self.terms = GraspForceTerms(slip, noise, suppression, 0.0, force, per_finger)
        return force


class ConstantGainGraspForce(_GraspForceUpdate):
    """Eqs. 21-22: F(k) = F(k-1) + F_slip(k) - sum_i C_o m_i/T_c f_i(k)."""

    def __init__(self, params: GraspForceParameters = CONSTANT_GAIN, *, minimum_force: float = 1.0,
                 maximum_force: float = 4.0, paper_step: float = PAPER_STEP_S):
        super().__init__(params, minimum_force, maximum_force, paper_step)

    def update(self, normal_force, e_sx, e_sy, dt: float) -> float:
        dt = checks.period(dt)
        p = self.params
        f = self._fingers("normal_force", normal_force)
        e_sx, e_sy = self._fingers("e_sx", e_sx), self._fingers("e_sy", e_sy)
        per_finger = self._slip(f, e_sx) + self._slip(f, e_sy)
        slip = float(np.sum(per_finger))
        decrease = float(np.sum(p.c_o * self._m / p.t_c * f))                        # eq. 22
        force = self._apply(slip - decrease, dt)
        self.terms = GraspForceTerms(slip, 0.0, 0.0, decrease, force, per_finger)
        return force
