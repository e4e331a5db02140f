"""Fifth paper's FLC1/FLC2: membership functions, the rule tables entry by entry, the
properties of Fig. 4, and the hand-written inference against scikit-fuzzy on grids."""

import itertools

import numpy as np
import pytest
import skfuzzy as fuzz
from hypothesis import given, settings
from hypothesis import strategies as st
from skfuzzy import control as ctrl

from handbus.controllers.laws.fuzzy import FLC1, FLC2, centre_of_gravity, trapezoid, triangle

# scikit-fuzzy 0.5 calls np.maximum with a positional out argument on every compute.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

# Defaults of the controllers, restated so the tests say what they expect.
G = 8.0 / 4        # force set spacing (N): sp, pos, lp(start of plateau) at 2, 4, 6; plateau to 8
D = 12.0 / 6       # voltage set spacing (V)
H = 0.020 / 4      # slip-rate set spacing (m/s)
E = 0.005          # x, y error set spacing (m)
EZ = 0.005         # z error set spacing (m)
VOLTAGE_INDEX = {"NVS": -1, "zero": 0, "VS": 1, "S": 2, "M": 3, "L": 4, "VL": 5, "VVL": 6}
FORCE_PEAKS = {"zero": 0.0, "sp": G, "pos": 2 * G, "lp": 3 * G}
SLIP_PEAKS = {"zero": 0.0, "AN": H, "S": 2 * H, "M": 3 * H, "L": 4 * H}
#: lp of FLC1's output is the trapezoid (2g, 3g, 4g, 4g): ramp area g/2 at 2g + 2g/3, plateau
#: area g at 3.5g, so its centre of gravity is (g/2 (8g/3) + g (3.5 g)) / (1.5 g) = 29g/9.
LP_CENTROID = 29.0 * G / 9.0

# Table III of the paper, transcribed here independently of the module.
TABLE_III = {
    "zero": {"zero": "VVL", "sp": "M", "pos": "zero", "lp": "NVS"},
    "AN": {"zero": "VL", "sp": "M", "pos": "VS", "lp": "zero"},
    "S": {"zero": "L", "sp": "L", "pos": "M", "lp": "S"},
    "M": {"zero": "VL", "sp": "VL", "pos": "L", "lp": "M"},
    "L": {"zero": "VVL", "sp": "VL", "pos": "L", "lp": "M"},
}
# Table I: z row -> (x,y paired column) -> force; plus the z-only rules.
TABLE_I = {
    "neg": {"neg": "zero", "zero": "zero", "pos": "sp"},
    "zero": {"neg": "sp", "zero": "sp", "pos": "zero"},
    "pos": {"neg": "pos", "zero": "lp", "pos": "lp"},
}
TABLE_I_Z_ONLY = {"ln": "zero", "lp": "lp"}
XY_PEAKS = {"neg": -E, "zero": 0.0, "pos": E}
Z_PEAKS = {"ln": -2 * EZ, "neg": -EZ, "zero": 0.0, "pos": EZ, "lp": 2 * EZ}
FORCE_CENTROIDS = {"zero": 0.0, "sp": G, "pos": 2 * G, "lp": LP_CENTROID}


def test_membership_functions_by_hand():
    assert triangle(0.5, 0.0, 1.0, 2.0) == pytest.approx(0.5)
    assert triangle(1.5, 0.0, 1.0, 2.0) == pytest.approx(0.5)
    assert triangle(-0.1, 0.0, 1.0, 2.0) == 0.0
    assert trapezoid(3.5, 2.0, 3.0, 4.0, 4.0) == 1.0
    assert trapezoid(2.25, 2.0, 3.0, 4.0, 4.0) == pytest.approx(0.25)


def test_centre_of_gravity_by_hand():
    x = np.linspace(-1.0, 3.0, 401)
    assert centre_of_gravity(x, triangle(x, 0.0, 1.0, 2.0)) == pytest.approx(1.0, abs=1e-9)
    # Right triangle rising 0 -> 2 and cut off at the universe's end: centroid at 2/3 of its base.
    x = np.linspace(-1.0, 2.0, 301)
    assert centre_of_gravity(x, triangle(x, 0.0, 2.0, 2.0)) == pytest.approx(4.0 / 3.0, abs=1e-4)
    assert centre_of_gravity(x, np.zeros_like(x)) is None


@pytest.mark.parametrize("slip,force", list(itertools.product(SLIP_PEAKS, FORCE_PEAKS)))
def test_flc2_every_table_iii_entry_at_the_set_peaks(slip, force):
    # At the peaks exactly one rule fires with strength 1, so the output is its set's peak.
    expected = VOLTAGE_INDEX[TABLE_III[slip][force]] * D
    assert FLC2().update(FORCE_PEAKS[force], SLIP_PEAKS[slip], 0.004) == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("z,xy", [(z, xy) for z in TABLE_I for xy in XY_PEAKS])
def test_flc1_every_paired_table_i_entry_at_the_set_peaks(z, xy):
    expected = FORCE_CENTROIDS[TABLE_I[z][xy]]
    got = FLC1().update(XY_PEAKS[xy], XY_PEAKS[xy], Z_PEAKS[z], 0.01)
    assert got == pytest.approx(expected, abs=1e-3)


@pytest.mark.parametrize("z", TABLE_I_Z_ONLY)
@pytest.mark.parametrize("x,y", [(-E, E), (E, 0.0), (0.0, 0.0)])
def test_flc1_z_only_rules_ignore_x_and_y(z, x, y):
    assert FLC1().update(x, y, Z_PEAKS[z], 0.01) == pytest.approx(FORCE_CENTROIDS[TABLE_I_Z_ONLY[z]], abs=1e-3)


def test_flc1_mixed_xy_pair_fires_no_rule_and_gives_the_stated_fallback():
    assert FLC1().infer(-E, E, 0.0).aggregate.max() == 0.0
    assert FLC1().update(-E, E, 0.0, 0.01) == 0.0
    assert FLC1(no_rule_output=1.5).update(-E, E, 0.0, 0.01) == 1.5


def test_flc2_zero_voltage_at_zero_slip_on_the_hold_force():
    flc = FLC2()
    assert flc.hold_force == pytest.approx(2 * G)
    assert flc.update(flc.hold_force, 0.0, 0.004) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("force", [G, 2 * G, 3 * G])
def test_flc2_voltage_rises_with_slip_rate_at_the_force_peaks(force):
    slips = np.linspace(0.0, 5 * H, 101)
    volts = np.array([FLC2().update(force, s, 0.004) for s in slips])
    assert np.all(np.diff(volts) >= -1e-9)
    assert volts[-1] - volts[0] >= 2 * D


@settings(max_examples=60, deadline=None)
@given(force=st.floats(3 * G, 5 * G), s1=st.floats(0.0, 5 * H), s2=st.floats(0.0, 5 * H))
def test_flc2_voltage_never_falls_as_slip_grows_from_the_lp_force_up(force, s1, s2):
    low, high = sorted((s1, s2))
    flc = FLC2()
    assert flc.update(force, high, 0.004) >= flc.update(force, low, 0.004) - 1e-9


#: Between the force peaks min/max inference dips against the trend at low slip: by up to
#: 0.50 V between sp and pos, 0.11 V between pos and lp (module docstring).
DIP_BOUNDS = [(G, 2 * G, 0.55), (2 * G, 3 * G, 0.15)]


@settings(max_examples=60, deadline=None)
@given(band=st.sampled_from(DIP_BOUNDS), where=st.floats(0.0, 1.0),
       s1=st.floats(0.0, 5 * H), s2=st.floats(0.0, 5 * H))
def test_flc2_voltage_between_the_force_peaks_falls_no_more_than_the_stated_dip(band, where, s1, s2):
    low_force, high_force, dip = band
    force = low_force + where * (high_force - low_force)
    low, high = sorted((s1, s2))
    flc = FLC2()
    assert flc.update(force, high, 0.004) >= flc.update(force, low, 0.004) - dip
    assert flc.update(force, 4 * H, 0.004) - flc.update(force, 0.0, 0.004) >= 2 * D


def test_flc2_slip_rate_sign_does_not_matter():
    assert FLC2().update(3.0, -0.007, 0.004) == FLC2().update(3.0, 0.007, 0.004)


@pytest.mark.parametrize("kwargs,name", [({"force_range": 0.0}, "force_range"),
                                         ({"slip_rate_range": float("nan")}, "slip_rate_range"),
                                         ({"voltage_range": -1.0}, "voltage_range")])
def test_flc2_rejects_bad_ranges(kwargs, name):
    with pytest.raises(ValueError, match=name):
        FLC2(**kwargs)


def test_flc1_rejects_bad_ranges_and_inputs():
    with pytest.raises(ValueError, match="xy_error_range"):
        FLC1(xy_error_range=-0.001)
    with pytest.raises(ValueError, match="z_error"):
        FLC1().update(0.0, 0.0, float("nan"), 0.01)
    with pytest.raises(ValueError, match="dt"):
        FLC1().update(0.0, 0.0, 0.0, 0.0)


# --- scikit-fuzzy as the reference ------------------------------------------------------

def _antecedent(name, labels, peaks):
    # 100 samples per set spacing, so every breakpoint lies on scikit-fuzzy's grid too.
    universe = np.linspace(peaks[0], peaks[-1], 100 * (len(peaks) - 1) + 1)
    var = ctrl.Antecedent(universe, name)
    step = peaks[1] - peaks[0]
    for label, peak in zip(labels, peaks):
        var[label] = fuzz.trimf(universe, [peak - step, peak, peak + step])
    return var


def _skfuzzy_flc2():
    force = _antecedent("force", list(FORCE_PEAKS), list(FORCE_PEAKS.values()))
    slip = _antecedent("slip", list(SLIP_PEAKS), list(SLIP_PEAKS.values()))
    voltage = ctrl.Consequent(np.linspace(-2 * D, 7 * D, 901), "voltage", defuzzify_method="centroid")
    for label, index in VOLTAGE_INDEX.items():
        voltage[label] = fuzz.trimf(voltage.universe, [(index - 1) * D, index * D, (index + 1) * D])
    rules = [ctrl.Rule(slip[s] & force[f], voltage[v]) for s, row in TABLE_III.items() for f, v in row.items()]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


def _skfuzzy_flc1():
    x = _antecedent("x", list(XY_PEAKS), list(XY_PEAKS.values()))
    y = _antecedent("y", list(XY_PEAKS), list(XY_PEAKS.values()))
    z = _antecedent("z", list(Z_PEAKS), list(Z_PEAKS.values()))
    force = ctrl.Consequent(np.linspace(-G, 4 * G, 1001), "force", defuzzify_method="centroid")
    force["zero"] = fuzz.trimf(force.universe, [-G, 0.0, G])
    force["sp"] = fuzz.trimf(force.universe, [0.0, G, 2 * G])
    force["pos"] = fuzz.trimf(force.universe, [G, 2 * G, 3 * G])
    force["lp"] = fuzz.trapmf(force.universe, [2 * G, 3 * G, 4 * G, 4 * G])
    rules = [ctrl.Rule(x[xy] & y[xy] & z[zl], force[out]) for zl, row in TABLE_I.items() for xy, out in row.items()]
    rules += [ctrl.Rule(z[zl], force[out]) for zl, out in TABLE_I_Z_ONLY.items()]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


#: Agreement with scikit-fuzzy: 0.001 V of the 12 V range, 0.001 N of the 8 N range. The two
#: take the centroid integral differently (the paper's sampled sum here, the exact
#: piecewise-linear area there); on random inputs they differ by under 1e-4.
VOLTAGE_TOLERANCE = 1e-3
FORCE_TOLERANCE = 1e-3


def test_flc2_matches_scikit_fuzzy_on_a_grid():
    reference = _skfuzzy_flc2()
    flc = FLC2()
    worst = 0.0
    # Off the set peaks (where only one rule fires) and beyond both ends (where both clip).
    for force in np.linspace(-0.37, 6.61, 17):
        for slip in np.linspace(0.0, 0.0223, 13):
            reference.input["force"] = force
            reference.input["slip"] = slip
            reference.compute()
            worst = max(worst, abs(flc.update(force, slip, 0.004) - reference.output["voltage"]))
    assert worst <= VOLTAGE_TOLERANCE


def test_flc1_matches_scikit_fuzzy_on_a_grid():
    reference = _skfuzzy_flc1()
    flc = FLC1()
    compared = 0
    worst = 0.0
    grid_xy = np.linspace(-1.1 * E, 1.1 * E, 6)
    for x, y, z in itertools.product(grid_xy, grid_xy, np.linspace(-2.3 * EZ, 2.3 * EZ, 11)):
        if flc.infer(x, y, z).aggregate.max() == 0.0:
            continue      # no rule fires (mixed x/y pair): scikit-fuzzy has no answer there
        reference.input["x"], reference.input["y"], reference.input["z"] = x, y, z
        reference.compute()
        worst = max(worst, abs(flc.update(x, y, z, 0.01) - reference.output["force"]))
        compared += 1
    assert compared >= 100
    assert worst <= FORCE_TOLERANCE
