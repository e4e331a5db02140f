"""Second paper, eq. 9: N = F/mu -/+ alpha, the giver releasing first, and receiver-contact detection."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.controllers.laws.handover import (PAPER_ALPHA, PAPER_MU, HandoverLaw, HandoverPhase, Role,
                                       WeightChangeDetector, handover_grasp_force)

WEIGHT_PER_FINGER = 0.2 * 9.81 / 2         # a 0.2 kg object on two fingers, N


def test_eq9_by_hand():
    assert (PAPER_ALPHA, PAPER_MU) == (0.5, 0.4)
    assert handover_grasp_force(0.981, 0.4, 0.5, "giver") == pytest.approx(0.981 / 0.4 - 0.5)     # 1.9525
    assert handover_grasp_force(0.981, 0.4, 0.5, "receiver") == pytest.approx(0.981 / 0.4 + 0.5)  # 2.9525
    assert handover_grasp_force(0.1, 0.4, 0.5, Role.GIVER) == 0.0        # below mu*alpha: let go


@settings(max_examples=100, deadline=None)
@given(f=st.floats(0.0, 20.0), mu=st.floats(0.05, 1.5), alpha=st.floats(0.0, 3.0))
def test_giver_force_below_receiver_force(f, mu, alpha):
    giver = handover_grasp_force(f, mu, alpha, Role.GIVER)
    receiver = handover_grasp_force(f, mu, alpha, Role.RECEIVER)
    assert giver <= f / mu <= receiver
    if giver > 0.0:
        assert receiver - giver == pytest.approx(2 * alpha)


def test_detector_ignores_noise_and_fires_on_a_weight_change_after_the_filter_delay():
    rng = np.random.default_rng(7)
    detector = WeightChangeDetector(threshold=0.1, time_constant=0.020)
    detector.reset(WEIGHT_PER_FINGER)
    # Two seconds of F/T noise, +-3 counts of 0.0061 N: no contact.
    for _ in range(2000):
        assert not detector.update(WEIGHT_PER_FINGER + 0.0061 * rng.integers(-3, 4), 0.001)
    # The receiver takes 0.3 N: the filter crosses 0.1 N after T ln(0.3/0.2) = 8.1 ms.
    detector.reset(WEIGHT_PER_FINGER)
    fired = next(i for i in range(1, 100) if detector.update(WEIGHT_PER_FINGER - 0.3, 0.001))
    assert fired == math.ceil(0.020 * math.log(0.3 / 0.2) / 0.001)
    assert detector.update(WEIGHT_PER_FINGER, 0.001)          # latched


def test_detector_sees_a_rise_as_well_as_a_fall():
    detector = WeightChangeDetector()
    detector.reset(1.0)
    assert any(detector.update(1.25, 0.002) for _ in range(50))


def felt_weight_during_handover(t: float) -> float:
    """What the robot giver feels: the weight until the receiver touches at 0.5 s, then it
    drops over 0.4 s as the receiver takes the load (and a small bump at 1.2 s)."""
    if t < 0.5:
        return WEIGHT_PER_FINGER
    if t < 0.9:
        return WEIGHT_PER_FINGER * (1 - (t - 0.5) / 0.4)
    return 0.15 if 1.2 <= t < 1.25 else 0.0


def test_giver_holds_then_releases_first_and_stays_released():
    law = HandoverLaw(Role.GIVER)
    law.reset(WEIGHT_PER_FINGER)
    dt = 0.002
    log = []
    for i in range(1, 800):
        t = i * dt
        f = felt_weight_during_handover(t)
        command = law.update(f, dt)
        log.append((t, f, command))
        if command.phase is HandoverPhase.HOLDING:
            assert command.grasp_force == pytest.approx(f / 0.4 + 0.5)
        elif command.phase is HandoverPhase.RELEASING:
            assert command.grasp_force == pytest.approx(f / 0.4 - 0.5)
            assert command.grasp_force < f / 0.4        # below what holds the weight: it slides over
        else:
            assert command.grasp_force == 0.0
    phases = [c.phase for _, _, c in log]
    first_release = next(t for t, _, c in log if c.phase is HandoverPhase.RELEASING)
    released = next(t for t, _, c in log if c.phase is HandoverPhase.RELEASED)
    # Contact: felt weight 0.1 N below 0.981 N (plus the 20 ms filter) a few tens of ms after 0.5 s.
    assert 0.5 < first_release < 0.6
    # Released once F/mu - alpha reaches 0, i.e. F = 0.2 N: at 0.5 + 0.4 (1 - 0.2/0.981) s.
    assert released == pytest.approx(0.5 + 0.4 * (1 - 0.2 / WEIGHT_PER_FINGER), abs=2 * dt)
    assert phases[-1] is HandoverPhase.RELEASED                 # the bump at 1.2 s changed nothing
    assert phases == sorted(phases, key=[HandoverPhase.HOLDING, HandoverPhase.RELEASING,
                                         HandoverPhase.RELEASED].index)


def test_receiver_grasps_harder_as_it_feels_more_weight():
    law = HandoverLaw("receiver")
    law.reset(0.0)
    forces = [law.update(f, 0.002).grasp_force for f in np.linspace(0.0, WEIGHT_PER_FINGER, 50)]
    assert forces[0] == pytest.approx(0.5)                         # contact force alpha
    assert forces[-1] == pytest.approx(WEIGHT_PER_FINGER / 0.4 + 0.5)
    assert np.all(np.diff(forces) > 0)


def test_reset_restarts_the_sequence():
    law = HandoverLaw(Role.GIVER)
    law.reset(1.0)
    for _ in range(100):
        law.update(0.0, 0.002)
    assert law.phase is HandoverPhase.RELEASED
    law.reset(1.0)
    assert law.update(1.0, 0.002).phase is HandoverPhase.HOLDING


@pytest.mark.parametrize("kwargs,name", [({"role": "thief"}, "role"), ({"role": "giver", "mu": 0.0}, "mu"),
                                         ({"role": "giver", "alpha": -0.5}, "alpha"),
                                         ({"role": "giver", "mu": float("nan")}, "mu")])
def test_rejects_bad_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HandoverLaw(**kwargs)


def test_rejects_bad_detector_settings_and_inputs():
    with pytest.raises(ValueError, match="threshold"):
        WeightChangeDetector(threshold=0.0)
    with pytest.raises(ValueError, match="time_constant"):
        WeightChangeDetector(time_constant=-1.0)
    with pytest.raises(ValueError, match="friction_force"):
        HandoverLaw("giver").update(float("nan"), 0.002)
