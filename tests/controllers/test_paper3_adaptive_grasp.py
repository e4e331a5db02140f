"""Third paper, eqs. 14-22 (Table II): slip-adaptive grasp force, by hand and in closed loop.

Closed-loop model (stated, used by the last tests): a cylinder of mass M held between the
thumb (normal force N0, which follows the desired force with the 30 ms lag of the force
loop) and two fingers (N0/2 each, the paper's equilibrium of forces). From t = 0.6 s the
table's support goes over 1 s to the fingers while the hand lifts 40 mm in 5 s (cosine
acceleration profile): load W = M (g + a). Coulomb friction mu = 0.5 at every contact; each
pad carries the share of W its normal force gives. The pad is viscoelastic: under a
tangential load its surface, and with it the centre of pressure, shifts by the
Cattaneo-Mindlin partial-slip displacement 1.5 mu N_i / k_t (1 - (1 - r)^(2/3)),
r = W / (mu sum N), k_t = 300 N/m; at r >= 1 the object slides (counted). Each pad's image
is a Gaussian pressure blob (sigma 3 mm, total N_i) at that centre of pressure, gravity
along the pad's x, quantised to the wire's 0.5 kPa, at 38.8 Hz; `SlipExtractor` turns it
into e_S. The law runs at 250 Hz (what fits the bus), not the paper's 4 kHz.
"""

import math

import numpy as np
import pytest

from handbus.controllers.laws.paper3_adaptive_grasp import (CONSTANT_GAIN, TABLE_II, ConstantGainGraspForce,
                                                    GraspForceParameters, SlipAdaptiveGraspForce)
from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor, corner_cut_grid

STEP = 0.25e-3   # the paper's control step


# --- the equations, by hand -------------------------------------------------------------

def test_one_paper_step_by_hand():
    # f = (1, 0.5, 0.5) N; thumb slipping e_Sx = 3 with e_bar_Sx = 0.1, others still.
    # eq. 16-17: 1 * 2.5/500 * (0.002 + 0.013 / (1 + e^-(3 - 2))) * 3       = 1.72556e-4
    # eq. 18-19 (F_slip < h_slip = 0.005): thumb x: sigmoid(-1000 (3 - 0.012)) ~ 0 -> 0;
    #   every e = 0 term: f m/500 * 0.015 * sigmoid(12) * (0 - 0.04):
    #   thumb y -3.0e-6, fingers x and y 4 x -7.5e-7                        = -6.0e-6
    # eq. 20: thumb e_bar 0.1 >= 0.075 -> out; fingers: 0.5 * 1.25/500 * 0.15 * (0 - 0.025)
    #   and (0 - 0.005)                                                     = -5.625e-6
    law = SlipAdaptiveGraspForce(minimum_force=0.3)
    law.reset(1.0)
    force = law.update([1.0, 0.5, 0.5], [3.0, 0, 0], [0, 0, 0], [0.1, 0, 0], [0, 0, 0], STEP)
    assert law.terms.slip == pytest.approx(1.725564e-4, rel=1e-6)
    assert law.terms.noise_cancel == pytest.approx(-5.999963e-6, rel=1e-6)
    assert law.terms.suppression == pytest.approx(-5.625e-6, rel=1e-9)
    assert force == pytest.approx(1.0 + 1.609315e-4, rel=1e-9)


def test_noise_and_suppression_terms_wait_while_f_slip_is_large():
    # e_Sx = 40 on the thumb at 4 N: F_slip = 4 * 0.005 * (0.002 + 0.013) * 40 = 0.012 > h_slip
    law = SlipAdaptiveGraspForce()
    law.reset(2.0)
    law.update([4.0, 2.0, 2.0], [40.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], STEP)
    assert law.terms.slip == pytest.approx(0.012, rel=1e-6)
    assert law.terms.noise_cancel == 0.0 and law.terms.suppression == 0.0


def test_eq21_22_constant_gain_by_hand():
    # F_slip = 1 * 2.5/500 * 0.20 * 3 = 0.003; sum G_o f = 0.017/500 (2.5 * 1 + 1.25 * 0.5 * 2)
    law = ConstantGainGraspForce(CONSTANT_GAIN, minimum_force=1.0)
    law.reset(1.0)
    force = law.update([1.0, 0.5, 0.5], [3.0, 0, 0], [0, 0, 0], STEP)
    assert law.terms.decrease == pytest.approx(1.275e-4)
    assert force == pytest.approx(1.0 + 0.003 - 1.275e-4)


def test_force_grows_with_slip_and_faster_for_more_slip():
    rises = []
    for e in (0.5, 2.0, 5.0):
        law = SlipAdaptiveGraspForce()
        law.reset(0.5)
        for _ in range(400):     # 0.1 s at the paper's step, the force feeding f_i back
            f = law.force
            law.update([f, f / 2, f / 2], [e, e, e], [0, 0, 0], [e] * 3, [0, 0, 0], STEP)
        rises.append(law.force - 0.5)
    assert 0.0 < rises[0] < rises[1] < rises[2]


def test_without_slip_the_force_decays_to_the_floor_and_no_lower():
    # per second and per newton of thumb force (f_i = f, f/2, f/2), by hand:
    #   thumb  2.5/500 * (0.15 * 0.075 + 2 * 0.015 * 0.04)              eqs. 20, 18
    #   fingers 2 * 0.5 * 1.25/500 * 2 * 0.015 * 0.04 + 0.5 * 1.25/500 * 0.15 * (0.025 + 0.005)
    #   = 7.0875e-5 per 0.25 ms step = 0.2835 / s: a 3.5 s exponential decay
    law = SlipAdaptiveGraspForce(minimum_force=0.3)
    law.reset(1.0)
    forces = []
    for _ in range(5000):        # 20 s at 4 ms
        f = law.force
        forces.append(law.update([f, f / 2, f / 2], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], 4e-3))
    assert np.all(np.diff(forces) <= 0.0)
    assert forces[249] == pytest.approx((1.0 - 0.2835 * 4e-3) ** 250, rel=1e-4)
    assert law.force == pytest.approx(0.3)


def test_rate_does_not_depend_on_the_loop_period():
    def run(dt):
        law = SlipAdaptiveGraspForce()
        law.reset(0.5)
        for _ in range(int(round(0.2 / dt))):
            f = law.force
            law.update([f, f / 2, f / 2], [3.0, 1.0, 1.0], [0.5, 0, 0], [3.0, 1.0, 1.0],
                       [0.5, 0, 0], dt)
        return law.force
    assert run(1e-3) == pytest.approx(run(STEP), rel=2e-3)
    assert run(4e-3) == pytest.approx(run(STEP), rel=1e-2)


def test_cap_and_activation_from_the_measured_force():
    law = SlipAdaptiveGraspForce(maximum_force=2.0)
    law.reset(5.0)
    assert law.force == 2.0
    law.reset(0.2)    # below the floor: kept, not jumped to 0.3
    law.update([0.2, 0.1, 0.1], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], STEP)
    assert law.force == pytest.approx(0.2)


@pytest.mark.parametrize("kwargs, name", [
    (dict(t_c=0.0), "t_c"), (dict(g_s=-0.013), "g_s"), (dict(c_sc=float("nan")), "c_sc"),
    (dict(m=(2.5, -1.25, 1.25)), "m"), (dict(h_px=(0.075, 0.025)), "h_px"), (dict(alpha=1.0), "alpha"),
])
def test_bad_parameters_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        GraspForceParameters(**kwargs)


def test_bad_law_settings_and_inputs_are_named():
    with pytest.raises(ValueError, match="maximum_force"):
        SlipAdaptiveGraspForce(minimum_force=3.0, maximum_force=2.0)
    with pytest.raises(ValueError, match="e_sx"):
        SlipAdaptiveGraspForce().update([1, 1, 1], [0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], STEP)
    with pytest.raises(ValueError, match="dt"):
        ConstantGainGraspForce().update([1, 1, 1], [0, 0, 0], [0, 0, 0], 0.0)


# --- closed loop (model in the module doc) ----------------------------------------------

ROW_COL, XY = corner_cut_grid(9, 10, 0.003)
TAXEL_AREA = 9e-6
G = 9.81


def pad_image(cop_x, force):
    w = np.exp(-((XY[:, 0] - cop_x) ** 2 + XY[:, 1] ** 2) / (2 * 0.003 ** 2))
    pressure = w / w.sum() * force / TAXEL_AREA
    return np.round(pressure / 500.0) * 500.0


def lift(mass, law, *, mu=0.5, k_t=300.0, duration=12.0, dt=4e-3, adaptive=True):
    """Runs the model; returns times, desired forces and the distance the object slid."""
    pads = [SlipExtractor(ROW_COL, XY, (9, 10)) for _ in range(3)]
    share = np.array([1.0, 0.5, 0.5])
    thumb = law.force
    e_sx, e_sy, e_bx, e_by, f = (np.zeros(3) for _ in range(5))
    next_frame, slid = 0.0, 0.0
    lag = math.exp(-dt / 0.030)
    times, forces = [], []
    for k in range(int(round(duration / dt))):
        t = k * dt
        lifting = t - 0.6
        acc = 0.04 * (2 * math.pi / 5) ** 2 / 2 * math.cos(2 * math.pi * lifting / 5) if 0 < lifting < 5 else 0.0
        load = min(1.0, max(0.0, lifting / 1.0)) * mass * (G + acc)
        normal = thumb * share
        ratio = load / (mu * 2.0 * thumb)
        if ratio >= 1.0:
            slid += 0.01 * dt          # sliding at 10 mm/s while friction cannot hold
            ratio = 1.0
        shift = 1.5 * mu * normal / k_t * (1.0 - (1.0 - ratio) ** (2.0 / 3.0))
        if t >= next_frame:
            next_frame += 1 / 38.8
            for i, pad in enumerate(pads):
                r = pad.update(pad_image(shift[i], normal[i]))
                e_sx[i], e_sy[i], e_bx[i], e_by[i], f[i] = r.e_sx, r.e_sy, r.e_bar_sx, r.e_bar_sy, r.normal_force
        desired = law.update(f, e_sx, e_sy, e_bx, e_by, dt) if adaptive else law.update(f, e_sx, e_sy, dt)
        thumb = desired + (thumb - desired) * lag
        times.append(t)
        forces.append(desired)
    return np.array(times), np.array(forces), slid


@pytest.fixture(scope="module")
def cylinder_runs():
    runs = {}
    for extra in (0.0, 0.1, 0.2, 0.3):
        mass = 0.052 + extra          # the paper's 52 g cylinder plus weights
        law = SlipAdaptiveGraspForce(TABLE_II, minimum_force=0.3)
        law.reset(0.3)
        runs[mass] = lift(mass, law)
    return runs


def test_steady_grasp_force_grows_in_proportion_to_mass(cylinder_runs):
    masses = np.array(sorted(cylinder_runs))
    steady = np.array([cylinder_runs[m][1][cylinder_runs[m][0] > 9.0].mean() for m in masses])
    peak = np.array([cylinder_runs[m][1].max() for m in masses])
    assert np.all(np.diff(steady) > 0) and np.all(np.diff(peak) >= 0)
    slope, intercept = np.polyfit(masses, steady, 1)
    fitted = slope * masses + intercept
    r2 = 1 - np.sum((steady - fitted) ** 2) / np.sum((steady - steady.mean()) ** 2)
    assert r2 > 0.97
    assert abs(intercept) < 0.1 * steady[-1]          # through the origin: proportional
    # held just above what friction needs, M g / (2 mu): a margin like the humans' 1.1-1.4
    margin = steady / (masses * G / (2 * 0.5))
    assert np.all(margin > 1.0) and np.all(margin < 1.6)


def test_the_cylinder_is_not_dropped(cylinder_runs):
    for mass, (_, forces, slid) in cylinder_runs.items():
        assert slid < 0.005, f"{mass} kg slid {slid * 1e3:.1f} mm"


def test_slippery_cube_held_by_eq21_where_the_initial_force_drops_it():
    # mu = 0.2 (powder), 0.1 kg: needs 0.98 N / 0.4 = 2.45 N; the 1.0 N start holds 0.4 N.
    law = ConstantGainGraspForce(CONSTANT_GAIN, minimum_force=1.0)
    law.reset(1.0)
    times, forces, slid = lift(0.1, law, mu=0.2, duration=6.0, adaptive=False)
    assert slid < 0.005
    assert forces[times > 4.0].min() > 0.1 * G / (2 * 0.2)
