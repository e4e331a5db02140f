"""First paper, eq. 12: F = (f + k df)/mu + Fi, df over the 10 ms sample period."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.controllers.laws.grasp_force_law import (HUMAN_CONTACT_FORCE, ROBOT_CONTACT_FORCE, SLIP_GAIN,
                                              GraspForceLaw)


def test_paper_parameters():
    assert (ROBOT_CONTACT_FORCE, HUMAN_CONTACT_FORCE, SLIP_GAIN) == (1.0, 0.5, 8.0)
    law = GraspForceLaw(mu=0.4)
    assert (law.contact_force, law.slip_gain, law.df_window) == (1.0, 8.0, 0.010)


def test_reference_by_hand():
    # The robot experiment: mu 0.4, Fi 1.0 N, a 0.2 kg object on two fingers: f = 0.981 N.
    law = GraspForceLaw(mu=0.4)
    law.reset(0.981)
    assert law.update(0.981, 0.01) == pytest.approx(0.981 / 0.4 + 1.0)        # 3.4525 N
    # The felt weight grows by 0.1 N in one sample: the slip term adds 8 * 0.1 / 0.4 = 2 N.
    assert law.update(1.081, 0.01) == pytest.approx((1.081 + 0.8) / 0.4 + 1.0)  # 5.7025 N
    assert law.last_df == pytest.approx(0.1)
    # The human fit: Fi = 0.5 N.
    human = GraspForceLaw(mu=0.47, contact_force=HUMAN_CONTACT_FORCE)
    assert human.reference(1.7, 0.05) == pytest.approx((1.7 + 0.4) / 0.47 + 0.5)


def test_slip_term_lasts_one_window_at_a_fast_loop():
    # A 0.1 N step in f at 1 kHz: df = 0.1 N for the 10 ms after it, then 0.
    law = GraspForceLaw(mu=0.4)
    law.reset(1.0)
    out = [law.update(1.0 if i < 5 else 1.1, 0.001) for i in range(30)]
    assert out[:5] == pytest.approx([1.0 / 0.4 + 1.0] * 5)
    assert out[5:15] == pytest.approx([(1.1 + 0.8) / 0.4 + 1.0] * 10)
    assert out[15:] == pytest.approx([1.1 / 0.4 + 1.0] * 15)


def test_same_reference_at_100_hz_and_1_khz_on_a_ramp():
    fast, slow = GraspForceLaw(mu=0.4), GraspForceLaw(mu=0.4)
    fast.reset(0.5)
    slow.reset(0.5)
    ramp = lambda t: 0.5 + 3.0 * t                              # N, t in s
    fast_out = [fast.update(ramp(0.001 * (i + 1)), 0.001) for i in range(200)]
    slow_out = [slow.update(ramp(0.01 * (i + 1)), 0.01) for i in range(20)]
    assert np.array(fast_out)[9::10] == pytest.approx(slow_out)


@settings(max_examples=100, deadline=None)
@given(mu=st.floats(0.1, 1.5), f=st.floats(0.0, 20.0), df=st.floats(-0.05, 2.0),
       more=st.floats(1e-6, 5.0))
def test_reference_is_monotonic_in_f_and_df(mu, f, df, more):
    law = GraspForceLaw(mu=mu)
    base = law.reference(f, df)
    assert law.reference(f + more, df) >= base
    assert law.reference(f, df + more) >= base
    if base > 0.0:                      # strictly, unless clamped at 0 N
        assert law.reference(f + more, df) > base
        assert law.reference(f, df + more) > base


def test_negative_reference_is_clamped_to_zero():
    assert GraspForceLaw(mu=0.4).reference(0.1, -1.0) == 0.0


@pytest.mark.parametrize("kwargs,name", [
    ({"mu": 0.0}, "mu"), ({"mu": -0.1}, "mu"), ({"mu": float("nan")}, "mu"),
    ({"mu": 0.4, "contact_force": -1.0}, "contact_force"),
    ({"mu": 0.4, "slip_gain": -8.0}, "slip_gain"),
    ({"mu": 0.4, "slip_gain": float("nan")}, "slip_gain"),
    ({"mu": 0.4, "df_window": 0.0}, "window"),
])
def test_rejects_bad_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        GraspForceLaw(**kwargs)


def test_rejects_nan_friction_force():
    with pytest.raises(ValueError, match="friction_force"):
        GraspForceLaw(mu=0.4).update(float("nan"), 0.01)
