"""handover (second paper, Fig. 7): the whole run once on the emulated hand-over rig through
handctl, its numbers against eq. 9; the checks failing on traces where the hand-over fails;
the giver controller without a bus; bad parameters refused before anything moves."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from handbus.controllers.laws.handover import HandoverLaw, HandoverPhase, Role
from handbus.handctl import main as handctl
from handbus.experiments import handover as ho

PAPER = ho.EXPERIMENT.resolve({})
G = ho.GRAVITY


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("handover")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = handctl.main(["run", "handover", "--out", str(out_dir)])
    return status, stdout.getvalue(), json.loads((out_dir / "metrics.json").read_text()), out_dir


@pytest.mark.timeout(180)
def test_the_run_passes_every_check_and_draws_the_figure(run):
    status, out, metrics, out_dir = run
    failed = [c for c in metrics["checks"] if not c["passed"]]
    assert status == 0, f"failed checks: {failed}\n{out}"
    assert len(metrics["checks"]) == 6 and "6 of 6 checks passed" in out and "s simulated" in out
    png = out_dir / "handover.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    assert metrics["simulated_s"] > 3.0 and metrics["wall_s"] > 0


def test_the_numbers_follow_eq9(run):
    m = run[2]["metrics"]
    mu, alpha, weight = PAPER["mu"], PAPER["alpha"], PAPER["mass"] * G
    # holding: the F/T boards feel m g / 2 per finger, the grip is eq. 9 with +alpha
    assert m["holding_F2_N"] == pytest.approx(weight / 2, rel=0.01)
    assert m["holding_N2_N"] == pytest.approx(weight / (2 * mu) + alpha, abs=0.03)
    # the receiver's contact is felt in the weight (after its touch, before it carries half)
    # and eq. 9 steps from +alpha to -alpha
    assert 0 < m["contact_detected_after_touch_s"] < m["receiver_half_load_after_touch_s"]
    assert m["receiver_share_at_detection"] < 0.5
    assert m["reference_step_at_detection_N"] == pytest.approx(-2 * alpha, abs=0.05)
    # the giver slides at the edge of slip (F2/N2 = mu); its slip potential V2 = F2 - mu N2
    # rises by mu alpha (from -mu alpha holding to 0 released), the receiver's falls
    assert m["max_F2_over_N2_releasing"] == pytest.approx(mu, rel=0.05)
    assert m["delta_V2_N"] == pytest.approx(mu * alpha, abs=0.04)
    assert m["delta_V4_N"] < 0 and m["max_F4_over_N4"] < m["receiver_mu"]
    # the grasp forces cross while the load is shared; the receiver ends with all of it
    assert 0.1 < m["at_crossing"]["receiver_share"] < 0.9
    assert m["at_crossing"]["N2_N"] == pytest.approx(m["at_crossing"]["N4_N"], abs=0.05)
    assert 0 < m["release_duration_s"] < 1.0 and 0 < m["load_transfer_s"] < 1.0
    assert m["receiver_final_load_N"] == pytest.approx(weight, rel=0.01)
    assert m["robot_pads_end_N"] < 0.01
    assert m["object_sag_mm"] < 1.0 and m["object_end_speed_mm_s"] < 0.5


# -- the checks fail when the hand-over does -------------------------------------------------
def ideal_trace(mass: float = 0.2, mu: float = 0.4, alpha: float = 0.5, mu_r: float = 0.5) -> ho.Trace:
    """A hand-over as eq. 9 has it: hold, contact felt at 0.2 s, the giver slides at mu and
    its share falls to 0 by 0.6 s, the receiver grips 1.4 x its share / mu_r."""
    t = np.round(np.arange(-0.5, 1.5, 0.002), 6)
    half = mass * G / 2
    F2 = np.clip(half * (0.6 - t) / 0.4, 0.0, half)
    N2 = np.where(t < 0.2, F2 / mu + alpha, F2 / mu)
    ref = np.where(t < 0.2, F2 / mu + alpha, np.maximum(F2 / mu - alpha, 0.0))
    F4 = half - F2
    N4 = np.where(t < 0.0, 0.0, np.maximum(0.3, 1.4 * F4 / mu_r))
    trace = ho.Trace(t=list(t), grasp=list(N2), friction=list(F2), reference=list(ref),
                     receiver_grasp=list(N4), receiver_load=list(F4), receiver_grip_cmd=list(N4),
                     receiver_lift_cmd=list(np.where(t < 0.1, 0.0, 0.25 * 2 * half)), object_z=[0.04] * len(t))
    trace.robot_pads = list(np.where(t < 0.7, N2, 0.0))
    trace.armed_at, trace.started_at, trace.touched_at = -0.5, -0.4, 0.0
    trace.detected_at, trace.released_at, trace.opened_at = 0.2, 0.6 - 0.4 * alpha * mu / half, 0.7
    trace.z_before, trace.end_speed, trace.receiver_mu = 0.04, 0.0, mu_r
    return trace


def _failed(trace: ho.Trace) -> set[str]:
    return {c.name for c in ho.evaluate(trace, PAPER)[1] if not c.passed}


def test_an_ideal_handover_passes_and_a_drop_or_a_robot_that_holds_on_fails():
    assert _failed(ideal_trace()) == set()
    dropped = ideal_trace()
    dropped.object_z = list(np.where(np.asarray(dropped.t) > 0.8, 0.04 - 0.03, 0.04))
    assert _failed(dropped) == {"nothing drops (world: object height)"}
    clinging = ideal_trace()
    clinging.grasp = [max(n, 2.95) for n in clinging.grasp]
    clinging.detected_at = clinging.released_at = math.nan
    failed = _failed(clinging)
    assert "robot releases first: N2 drops below N4" in failed
    assert "receiver's contact felt in the weight, then eq. 9 -alpha" in failed


# -- the controllers, without a bus ------------------------------------------------------
def _inputs(fx: float, fz: float) -> dict:
    wrench = np.array([fx, 0, fz, 0, 0, 0.0])
    return {"ft_left": {"wrench": wrench}, "ft_right": {"wrench": wrench}}


def test_the_giver_ignores_weight_changes_until_armed_then_releases_with_minus_alpha():
    giver = ho.HandoverGiver(HandoverLaw(Role.GIVER), ho.servo_for({}))
    giver.on_activate(_inputs(0.0, 1.0), {"gripper": 0.0})
    for fx in np.linspace(0.0, 0.981, 100):          # the table moves away: weight arrives
        giver.update(_inputs(fx, 2.9), 0.002)
    assert giver.phase is HandoverPhase.HOLDING and not giver.contact
    assert giver.reference == pytest.approx(0.981 / 0.4 + 0.5)
    giver.arm()
    for _ in range(50):
        giver.update(_inputs(0.981, 2.95), 0.002)
    assert giver.phase is HandoverPhase.HOLDING
    for _ in range(30):                              # the receiver lifts 0.25 N per finger
        giver.update(_inputs(0.731, 2.95), 0.002)
    assert giver.contact and giver.phase is HandoverPhase.RELEASING
    assert giver.reference == pytest.approx(0.731 / 0.4 - 0.5)
    assert giver.command < 0                          # N above the reference: it opens
    assert giver.check_stability(0.002) is None


def test_opening_stops_after_its_angle():
    opener = ho.OpenGripper(angle=3.0, speed=50.0)
    opener.on_activate({"gripper": {"position": 10.0}}, {})
    assert opener.update({"gripper": {"position": 9.0}}, 0.002) == {"gripper": -50.0}
    assert opener.update({"gripper": {"position": 7.0}}, 0.002) == {"gripper": 0.0} and opener.done


# -- bad input, refused before anything moves -------------------------------------------------
@pytest.mark.parametrize("given, words", [
    ({"mu": "0"}, ["mu", "> 0"]),
    ({"alpha": "-0.5"}, ["alpha", ">= 0"]),
    ({"mass": "0.9", "mu": "0.05"}, ["mass 0.9", "lower --param mass"]),
    ({"contact_threshold": "0.9", "mass": "0.1"}, ["contact_threshold 0.9", "could never be felt"]),
    ({"receiver_margin": "0.9"}, ["receiver_margin", ">= 1.05"]),
    ({"beta": "1"}, ["unknown parameter", "beta"]),
])
def test_bad_parameters_are_refused_with_the_reason(given, words):
    with pytest.raises(ValueError) as exc:
        ho.EXPERIMENT.resolve(given)
    for word in words:
        assert word in str(exc.value)


def test_handctl_exits_2_on_a_bad_parameter_before_anything_runs(tmp_path, capsys):
    assert handctl.main(["run", "handover", "--param", "mu", "-1", "--out", str(tmp_path)]) == 2
    assert "mu" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()


def test_the_papers_values_are_the_defaults():
    assert (PAPER["mu"], PAPER["alpha"]) == (0.4, 0.5)
