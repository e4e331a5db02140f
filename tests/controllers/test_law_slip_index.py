"""First paper, eq. 11: slip index V = f - mu F and its change dV over the 10 ms sample period."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.controllers.laws.slip_index import PAPER_SAMPLE_PERIOD, SlipIndex

forces = st.floats(-5.0, 30.0, allow_nan=False)


def test_v_dv_and_ratio_by_hand():
    law = SlipIndex(mu=0.4)
    law.reset(friction_force=1.0, grasp_force=3.0)
    state = law.update(1.0, 3.0, 0.01)
    assert state.v == pytest.approx(1.0 - 0.4 * 3.0)        # -0.2 N: safe
    assert state.dv == pytest.approx(0.0)
    state = law.update(1.1, 3.0, 0.01)
    assert state.v == pytest.approx(-0.1)
    assert state.dv == pytest.approx(0.1)                   # df = 0.1, dF = 0: toward the edge
    assert state.friction_ratio == pytest.approx(1.1 / 3.0)
    state = law.update(1.1, 3.5, 0.01)
    assert state.dv == pytest.approx(0.0 - 0.4 * 0.5)       # grasping harder: away from the edge


def test_v_is_zero_at_the_edge_of_slip():
    law = SlipIndex(mu=0.47)
    law.reset(0.0, 0.0)
    state = law.update(0.47 * 2.0, 2.0, 0.01)
    assert state.v == pytest.approx(0.0, abs=1e-12)
    assert state.friction_ratio == pytest.approx(0.47)


def test_dv_is_the_change_over_10_ms_at_a_faster_loop():
    # f ramps by 0.01 N every 2 ms tick: over 10 ms that is 0.05 N.
    law = SlipIndex(mu=0.4)
    law.reset(1.0, 3.0)
    dvs = [law.update(1.0 + 0.01 * (i + 1), 3.0, 0.002).dv for i in range(20)]
    assert dvs[:4] == pytest.approx([0.01, 0.02, 0.03, 0.04])   # history starts at the reset value
    assert dvs[4:] == pytest.approx([0.05] * 16)


def test_dv_interpolates_when_the_period_does_not_divide_10_ms():
    law = SlipIndex(mu=0.4)
    law.reset(0.0, 0.0)
    rate = 2.0                                       # N/s, sampled every 3 ms
    dvs = [law.update(rate * 0.003 * (i + 1), 0.0, 0.003).dv for i in range(12)]
    assert dvs[4:] == pytest.approx([rate * PAPER_SAMPLE_PERIOD] * 8)


@settings(max_examples=80, deadline=None)
@given(mu=st.floats(0.05, 1.5), f0=forces, F0=forces, f1=forces, F1=forces)
def test_dv_is_df_minus_mu_dF(mu, f0, F0, f1, F1):
    law = SlipIndex(mu=mu)
    law.reset(f0, F0)
    state = law.update(f1, F1, PAPER_SAMPLE_PERIOD)
    assert state.v == pytest.approx(f1 - mu * F1)
    assert state.dv == pytest.approx((f1 - f0) - mu * (F1 - F0), abs=1e-9)


def test_ratio_is_nan_without_grasp_force():
    law = SlipIndex(mu=0.4)
    law.reset(0.0, 0.0)
    assert math.isnan(law.update(0.5, 0.0, 0.01).friction_ratio)


@pytest.mark.parametrize("mu", [0.0, -0.4, float("nan"), float("inf")])
def test_rejects_bad_mu(mu):
    with pytest.raises(ValueError, match="mu"):
        SlipIndex(mu=mu)


def test_rejects_bad_inputs():
    law = SlipIndex(mu=0.4)
    with pytest.raises(ValueError, match="window"):
        SlipIndex(mu=0.4, window=0.0)
    with pytest.raises(ValueError, match="friction_force"):
        law.update(float("nan"), 1.0, 0.01)
    with pytest.raises(ValueError, match="dt"):
        law.update(1.0, 1.0, -0.01)
