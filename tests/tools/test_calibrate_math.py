"""The calibration math on its own: gain proposal, least-squares fit, load-set check,
verification, taxel classification; and the emulated test loads on the MuJoCo world."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.firmware_sim.world import World
from handbus.firmware_sim.world.test_loads import FtTestLoad
from handbus.protocol.ft_board import ADC_MAX
from handbus.calibration import ft_gain_tuning as gt
from handbus.calibration.ft_matrix_fit import DegenerateLoads, check_load_set, fit_matrix
from handbus.calibration.ft_verify import verify
from handbus.calibration.load_plans import RATED, fit_plan, gain_plan, parse_load, wrench_matrix
from handbus.calibration.tactile_check import TactileCheckError, classify
from tools_fixtures import synthetic_taxel_codes


# -- gains --------------------------------------------------------------------------------------
def _probe(sensitivity: np.ndarray, zero: np.ndarray, registers) -> gt.Probe:
    """Counts of a linear sensor: swing = sensitivity (counts per rated load at gain 1) x gain."""
    gains = np.asarray(registers, dtype=float) / 100.0
    loads = wrench_matrix(gain_plan(RATED)) / np.asarray(RATED)       # +-1 on each axis
    analog = zero + (loads @ sensitivity.T) * gains
    counts = np.clip(np.rint(analog), 0, ADC_MAX)
    return gt.Probe(zero, counts, (analog <= 0) | (analog >= ADC_MAX), tuple(registers))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(200, 3000), min_size=6, max_size=6),
       st.lists(st.floats(1500, 2600), min_size=6, max_size=6),
       st.integers(0, 2**31))
def test_proposed_gains_land_in_the_window(diagonal, zero, seed):
    rng = np.random.default_rng(seed)
    sensitivity = np.diag(diagonal) + rng.normal(0, 20, (6, 6))
    zero = np.asarray(zero)
    registers = (200,) * 6
    for _ in range(12):                      # clipped probes halve; then one proposal
        proposal = gt.propose_gains(_probe(sensitivity, zero, registers))
        registers = proposal.registers
        if not proposal.retry:
            break
    used = gt.utilisation(_probe(sensitivity, zero, registers))
    assert gt.within_window(used), (used, registers)


def test_a_channel_that_never_moves_is_named():
    sensitivity = np.diag([1000.0, 1000, 0, 1000, 1000, 1000])
    with pytest.raises(gt.GainTuningError, match=r"channel\(s\) 2 do not respond"):
        gt.propose_gains(_probe(sensitivity, np.full(6, 2048.0), (50,) * 6))


def test_clipped_channels_are_halved_and_the_others_kept():
    sensitivity = np.diag([5000.0, 100, 100, 100, 100, 100])
    proposal = gt.propose_gains(_probe(sensitivity, np.full(6, 2048.0), (100,) * 6))
    assert proposal.retry and proposal.clipped == (0,)
    assert proposal.registers == (50, 100, 100, 100, 100, 100)


# -- fit ----------------------------------------------------------------------------------------
def test_fit_recovers_a_matrix_and_reports_residuals():
    rng = np.random.default_rng(4)
    true = np.diag([10, 10, 20, 0.24, 0.24, 0.24]) + rng.normal(0, 0.01, (6, 6))
    W = wrench_matrix(fit_plan(RATED))
    S = W @ np.linalg.inv(true).T + rng.normal(0, 1e-5, W.shape)
    fit = fit_matrix(S, W, RATED)
    assert np.abs(fit.matrix - true).max() < 1e-3
    assert fit.dof == len(W) - 6 and fit.condition < 10
    assert np.all(fit.residual_rms > 0) and np.all(fit.residual_max >= fit.residual_rms)


def test_load_set_checks():
    check_load_set(wrench_matrix(fit_plan(RATED)), RATED)          # the default plan is fine
    without_mz = wrench_matrix(fit_plan(RATED))
    without_mz[:, 5] = 0.0
    with pytest.raises(DegenerateLoads, match="Mz is never loaded"):
        check_load_set(without_mz, RATED)
    with pytest.raises(DegenerateLoads, match="at least 7 in all"):
        check_load_set(np.diag(RATED), RATED)


def test_a_dead_gauge_makes_the_fit_refuse():
    W = wrench_matrix(fit_plan(RATED))
    S = W @ np.linalg.inv(np.diag([10, 10, 20, 0.24, 0.24, 0.24])).T
    S[:, 3] = 0.0
    with pytest.raises(DegenerateLoads, match=r"channel\(s\) 3 never changed"):
        fit_matrix(S, W, RATED)


def test_parse_load():
    assert parse_load("Fz=20, mx=-0.1").wrench == (0, 0, 20, -0.1, 0, 0)
    for bad in ("Fz", "Fz=abc", "Q=1", "Fz=inf"):
        with pytest.raises(ValueError):
            parse_load(bad)


def test_verify_percent_of_rated_per_axis():
    applied = np.array([[10.0, 0, 0, 0, 0, 0]])
    measured = np.array([[10.25, 0, 0, 0, 0, 0.003]])
    v = verify(["Fx +10 N"], applied, measured, RATED)
    assert v.rows[0].error_percent == pytest.approx(1.0)          # 0.25 N of 25 N rated
    assert v.worst_percent[5] == pytest.approx(1.0)               # cross-talk on Mz: 0.003 of 0.3
    assert v.passed
    assert not verify(["x"], applied, measured * 1.1, RATED).passed


# -- taxels ---------------------------------------------------------------------------------------
def test_classify_dead_stuck_saturated():
    base, light, heavy = synthetic_taxel_codes(1)     # taxel 20 stuck at code 33
    for arr in (base, light, heavy):
        arr[:, 7] = 0                     # dead
        arr[:, 30] = 255                  # saturated
    report = classify(base, [light, heavy])
    assert report.dead == [7] and report.stuck == [(20, 33)] and report.saturated == [30]
    assert report.bad == [7, 20, 30] and not report.healthy
    with pytest.raises(TactileCheckError, match="did not reach the pad"):
        classify(base, [base, base])


# -- emulated loads ---------------------------------------------------------------------------------
def test_ft_test_load_is_read_back_by_the_sensor_and_moves_nothing():
    world = World.reference()
    world.step(100)
    motor = world.joint_position("motor")
    load = FtTestLoad(world, "ft_left")
    for wrench in ([25, 0, 0, 0, 0, 0], [0, 0, -50, 0, 0, 0], [3, -7, 12, 0.1, -0.2, 0.05]):
        load.apply(wrench)
        world.step(40)                                 # 20 ms: the fingertip spring settles
        assert np.allclose(world.ft_wrench("ft_left"), wrench, atol=1e-5)
        assert np.allclose(world.ft_wrench("ft_right"), 0.0, atol=1e-6)
        assert abs(world.joint_position("motor") - motor) < 1e-4
    load.close()
    world.step(40)
    assert np.allclose(world.ft_wrench("ft_left"), 0.0, atol=1e-6)
