"""tactile-adaptive-grasp (third paper, Figs. 13-15): bad parameters refused before anything
moves, the missing rig reported as such, the tactile grasp-force layer on pressure images,
and the evaluation and figure on recorded traces."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from handbus.controllers.laws.paper3_slip_extractor import SlipExtractor, corner_cut_grid
from handbus.handctl import main as handctl
from handbus.experiments import get_experiment
from handbus.experiments import tactile_adaptive_grasp as tag
from handbus.experiments import tactile_adaptive_report as rep
from handbus.controllers.catalog.paper3_tactile_adaptive import ADAPTIVE, CONSTANT, EQ21, TactileGraspForce

ROW_COL, XY = corner_cut_grid(9, 10, 0.003)


def _status(args, capsys):
    status = handctl.main(args)
    captured = capsys.readouterr()
    return status, captured.out + captured.err


# -- the experiment on the emulated three-finger rig (reduced: one cylinder, runs ending soon
# after the paper's 5 s lift) --------------------------------------------------------------
@pytest.mark.timeout(900)
def test_a_short_run_on_the_rig_holds_the_cylinder_and_separates_the_cube_controllers(tmp_path, capsys):
    status, out = _status(["run", "tactile-adaptive-grasp", "--out", str(tmp_path),
                           "--param", "added_mass", "0.1", "--param", "duration", "6",
                           "--param", "steady_from", "5.8", "--param", "cube_duration", "6"], capsys)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    checks = {c["name"]: c for c in metrics["checks"]}
    assert status == (0 if all(c["passed"] for c in checks.values()) else 1), out
    assert checks["cylinder 52 g + 100 g: lifted, not dropped (world)"]["passed"], out
    cube = metrics["metrics"]["cube"]
    # Fig. 15: eqs. 21-22 raise the force above what friction needs and hold the cube; the
    # constant 1.0 N (less than the 2.21 N the powdered cube needs) lets it slide out
    assert cube["adaptive"]["held"] and cube["adaptive"]["peak_desired_N"] > cube["minimum_holding_N"]
    assert not cube["constant"]["held"] and cube["constant"]["desired_N"] == pytest.approx(1.0)
    assert cube["constant"]["slid_mm"] > 5.0
    cylinder = metrics["metrics"]["per_mass"]["152 g"]
    assert cylinder["steady_desired_N"] > cylinder["minimum_holding_N"]
    assert metrics["simulated_s"] > 18.0
    png = tmp_path / "tactile-adaptive-grasp.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000


# -- parameters ---------------------------------------------------------------------------
def test_listed_with_the_papers_defaults():
    experiment = get_experiment("tactile-adaptive-grasp")
    params = experiment.resolve({})
    assert params["cylinder_mass"] == 0.052 and params["initial_force"] == 0.3
    assert params["cube_initial_force"] == 1.0 and params["lift_height"] == 0.04
    assert tag.added_masses(params) == (0.0, 0.1, 0.2, 0.3)
    assert tag.added_masses(experiment.resolve({"added_mass": "0.2"})) == (0.2,)


@pytest.mark.parametrize("given, fragment", [
    ({"cylinder_mass": "-0.05"}, "must be > 0 kg"),
    ({"cylinder_friction": "0"}, "must be > 0"),
    ({"cube": "0.5"}, "cube must be 0 or 1"),
    ({"cop_average_frames": "2.5"}, "whole number of images"),
    ({"slip_average_frames": "0.5"}, "slip_average_frames"),
    ({"slip_average_frames": "3.5"}, "whole number of images"),
    ({"steady_from": "3"}, "steady_from 3 s must lie between"),
    ({"duration": "5"}, "raise --param duration"),
    ({"added_mass": "0.5", "cylinder_friction": "0.4"}, "not below the thumb's 4 N"),
    ({"cube_mass": "0.01"}, "constant-force comparison would hold it too"),
    ({"cube_mass": "0.5", "cube_friction": "0.3"}, "not below the thumb's 4 N: lower --param cube_mass"),
    ({"gain": "1"}, "unknown parameter(s) gain"),
])
def test_bad_parameters_are_refused_before_anything_moves(given, fragment, capsys, tmp_path):
    args = ["run", "tactile-adaptive-grasp", "--out", str(tmp_path)]
    for name, value in given.items():
        args += ["--param", name, value]
    status, out = _status(args, capsys)
    assert status == 2
    assert fragment in out
    assert not (tmp_path / "metrics.json").exists()


def test_without_the_three_finger_rig_it_says_so(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(tag, "THREE_FINGER_RIG", tmp_path / "no_such_rig.toml")
    status, out = _status(["run", "tactile-adaptive-grasp", "--out", str(tmp_path)], capsys)
    assert status == 1
    assert "the three-finger rig is not available" in out
    assert not (tmp_path / "metrics.json").exists()


# -- the tactile grasp-force layer -------------------------------------------------------
def _image(cop_y: float, force: float) -> np.ndarray:
    """A Gaussian pressure blob (sigma 3 mm) of ``force`` N at (0, cop_y), 0.5 kPa codes."""
    w = np.exp(-(XY[:, 0] ** 2 + (XY[:, 1] - cop_y) ** 2) / (2 * 0.003 ** 2))
    return np.round(w / w.sum() * force / 9e-6 / 500.0) * 500.0


def _grasp(law: str, initial: float) -> TactileGraspForce:
    return TactileGraspForce(law, [SlipExtractor(ROW_COL, XY, (9, 10)) for _ in range(3)],
                             initial_force=initial, slip_axis="y")


def _drive(grasp: TactileGraspForce, cop_of_time, seconds: float, dt: float = 2e-3):
    """Feeds images at 38.8 Hz (new timestamps) and runs the law every ``dt``."""
    frame, stamp, forces = 0.0, 0.0, []
    images = None
    for k in range(int(round(seconds / dt))):
        t = k * dt
        if images is None or t >= frame:
            frame += 1 / 38.8
            stamp = t
            f = grasp.force
            images = [(_image(cop_of_time(t), f * share), stamp) for share in (1.0, 0.5, 0.5)]
        forces.append(grasp.update(images, dt))
    return np.array(forces)


def test_a_still_contact_lets_the_adaptive_force_decay_to_the_initial_force():
    grasp = _grasp(ADAPTIVE, 0.3)
    grasp.reset(1.0, [(_image(0.0, f), 0.0) for f in (1.0, 0.5, 0.5)])
    forces = _drive(grasp, lambda t: 0.0, 6.0)
    assert np.all(np.diff(forces) <= 1e-12)
    assert forces[-1] < 0.5 and forces[-1] >= 0.3
    assert grasp.e_sx.max() == 0.0


def test_a_creeping_contact_raises_the_force_along_the_slip_axis_only():
    # the contact creeps down the pad (pad y) at 2 mm/s: eq. 13 sees it as slip on the law's x
    grasp = _grasp(ADAPTIVE, 0.3)
    grasp.reset(0.3, [(_image(0.0, f), 0.0) for f in (0.3, 0.15, 0.15)])
    forces = _drive(grasp, lambda t: -0.002 * t, 1.0)
    assert forces[-1] > 0.4
    assert grasp.e_sx[0] > 1.0 and grasp.e_sy[0] == pytest.approx(0.0, abs=0.2)
    assert grasp.slip_term > 0.0


def test_eq21_rises_with_slip_and_the_constant_force_does_not_move():
    creeping = lambda t: -0.002 * t
    eq21, constant = _grasp(EQ21, 1.0), _grasp(CONSTANT, 1.0)
    for grasp in (eq21, constant):
        grasp.reset(1.0, [(_image(0.0, f), 0.0) for f in (1.0, 0.5, 0.5)])
    assert _drive(eq21, creeping, 1.0)[-1] > 1.2
    assert np.all(_drive(constant, creeping, 1.0) == 1.0)


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="law must be one of"):
        TactileGraspForce("fuzzy", [], initial_force=0.3)
    with pytest.raises(ValueError, match="slip_axis"):
        TactileGraspForce(ADAPTIVE, [], initial_force=0.3, slip_axis="z")
    with pytest.raises(ValueError, match="finger weights"):
        TactileGraspForce(ADAPTIVE, [SlipExtractor(ROW_COL, XY, (9, 10))], initial_force=0.3)


# -- evaluation and figure on recorded traces ----------------------------------------------
def _trace(mass, friction, *, kind="cylinder", controller="adaptive (eqs. 14-20)", steady=None, peak=None,
           drop=False, duration=16.0, dt=0.01):
    t = np.arange(0.0, duration, dt)
    need = rep.minimum_holding_force(mass, friction)
    steady = 1.2 * need if steady is None else steady
    peak = 1.6 * need if peak is None else peak
    desired = np.where(t < 3.0, 0.3 + (peak - 0.3) * t / 3.0, steady + (peak - steady) * np.exp(-(t - 3.0) / 1.0))
    hand = np.clip((t - 0.6) / 5.0, 0.0, 1.0) * 0.04
    height = hand - (np.clip(t - 2.0, 0.0, None) * 0.02 if drop else 0.0)
    trace = rep.LiftTrace(f"{kind} {1e3 * mass:g} g", kind, controller, mass, friction, 0.04, 0.6, 5.6)
    for k in range(t.size):
        trace.t.append(t[k])
        trace.desired.append(desired[k])
        trace.thumb_force.append(desired[k] * 0.98)
        trace.pad_force.append([desired[k], desired[k] / 2, desired[k] / 2])
        trace.e_sx.append([0.1, 0.0, 0.0])
        trace.e_bar_sx.append(0.1)
        trace.slip_term.append(0.0)
        trace.height.append(height[k])
        trace.hand_height.append(hand[k])
    trace.end_contact_forces = (0.0, 0.0, 0.0) if drop else (steady, steady / 2, steady / 2)
    trace.simulated_s = duration
    return trace


def test_linear_fit_by_hand():
    fit = rep.linear_fit([0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    assert fit.slope == pytest.approx(10.0) and fit.intercept == pytest.approx(0.0, abs=1e-12)
    assert fit.r2 == pytest.approx(1.0)
    scattered = rep.linear_fit([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 1.0, 3.0])
    # Sxy = 4.5, Sxx = 5: slope 0.9, intercept 1.25 - 0.9 * 1.5 = -0.1;
    # residuals (0.1, 0.2, -0.7, 0.4): 0.7 against a total spread of 4.75
    assert scattered.slope == pytest.approx(0.9) and scattered.intercept == pytest.approx(-0.1)
    assert scattered.r2 == pytest.approx(1 - 0.7 / 4.75)
    flat = rep.linear_fit([0.1, 0.2, 0.3], [4.0, 4.0, 4.0 + 1e-15])
    assert flat.slope == pytest.approx(0.0, abs=1e-9) and flat.r2 == 0.0     # nothing explained
    with pytest.raises(ValueError, match="two different masses"):
        rep.linear_fit([0.1, 0.1], [1.0, 2.0])


def test_proportional_forces_pass_and_a_flat_one_fails():
    masses = [0.052, 0.152, 0.252, 0.352]
    metrics, checks = rep.evaluate_cylinders([_trace(m, 0.8) for m in masses], steady_from=12.0)
    assert all(c.passed for c in checks), [c for c in checks if not c.passed]
    fit = metrics["steady_fit"]
    # 1.2 m g / (2 mu): slope 1.2 * 9.81 / 1.6, through the origin
    assert fit["slope_N_per_kg"] == pytest.approx(1.2 * 9.81 / 1.6, rel=1e-3)
    assert abs(fit["intercept_N"]) < 1e-3 and fit["r2"] > 0.9999
    assert metrics["per_mass"]["352 g"]["steady_over_minimum"] == pytest.approx(1.2, rel=1e-3)

    flat = [_trace(m, 0.8, steady=1.5) for m in masses[:3]] + [_trace(masses[3], 0.8, steady=1.6)]
    _, checks = rep.evaluate_cylinders(flat, steady_from=12.0)
    failed = {c.name for c in checks if not c.passed}
    assert "steady desired force proportional to mass (Fig. 14)" in failed


def test_a_dropped_object_fails_its_check():
    _, checks = rep.evaluate_cylinders([_trace(0.152, 0.8, drop=True)], steady_from=12.0)
    assert len(checks) == 1 and not checks[0].passed and "DROPPED" in checks[0].measured


def test_cube_checks_want_the_adaptive_held_and_the_constant_dropped():
    held = _trace(0.1, 0.2, kind="cube", controller="eqs. 21-22", duration=8.0)
    dropped = _trace(0.1, 0.2, kind="cube", controller="constant force", steady=1.0, peak=1.0, drop=True,
                     duration=8.0)
    metrics, checks = rep.evaluate_cube(held, dropped)
    assert [c.passed for c in checks] == [True, True]
    assert metrics["minimum_holding_N"] == pytest.approx(0.1 * 9.81 / 0.4)
    _, checks = rep.evaluate_cube(dropped, held)
    assert [c.passed for c in checks] == [False, False]


def test_the_figure_is_written(tmp_path):
    cylinders = [_trace(m, 0.8) for m in (0.052, 0.152, 0.252, 0.352)]
    cube = (_trace(0.1, 0.2, kind="cube", controller="eqs. 21-22", duration=8.0),
            _trace(0.1, 0.2, kind="cube", controller="constant force", steady=1.0, peak=1.0, drop=True,
                   duration=8.0))
    path = rep.plot(cylinders, cube, 12.0, tmp_path / "f.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 50_000


# -- the hand's layout against its model ----------------------------------------------------
def test_layout_matches_the_model_and_balances_the_three_forces():
    from handbus.firmware_sim.world import HandWorld
    from handbus.controllers.catalog import paper3_hand_grasp as grasp
    from handbus.controllers.catalog import paper3_hand_layout as hand

    world = HandWorld.packaged()
    geometry = world.hand_geometry()
    palm = np.asarray(geometry.wrist_position, dtype=float)
    layout = hand.hand_layout(geometry, palm)
    # the fingers at +-35 deg press with 1/(2 cos 35 deg) of the thumb's force: radial balance
    shares = {f: layout[f].share for f in hand.FINGERS}
    assert shares["thumb"] == 1.0 and shares["index"] == pytest.approx(1 / (2 * math.cos(math.radians(35))))
    radial = sum(shares[f] * np.array([math.cos(layout[f].azimuth), math.sin(layout[f].azimuth)])
                 for f in hand.FINGERS)
    assert radial == pytest.approx(np.zeros(2), abs=1e-9)
    postures = {f: grasp.pregrasp_posture(layout[f], 0.027) for f in hand.FINGERS}
    world.set_joint_positions({f"{f}_{j}": q for f in hand.FINGERS for j, q in zip(hand.JOINTS, postures[f])})
    for f in hand.FINGERS:
        p, R = layout[f].kinematics.forward(postures[f])
        origin, pad_axes = world.pad_frame(f)
        assert p + palm == pytest.approx(origin, abs=1e-9)             # the pad face centre
        assert grasp.radial_distance(layout[f], postures[f]) == pytest.approx(0.027, abs=1e-9)
        # the pad stands vertical (its normal horizontal), facing the palm axis along CNT y
        assert pad_axes[2, 2] == pytest.approx(0.0, abs=1e-9)
        assert pad_axes[:, 2] == pytest.approx(layout[f].base_R_cnt[:, 1], abs=1e-9)
        # CNT x is the finger's flexion axis (base y): the tilt component rx is the flexion's
        assert layout[f].base_R_cnt[:, 0] == pytest.approx(geometry.fingers[f].base_rotation[:, 1], abs=1e-9)
    with pytest.raises(ValueError, match="out of the fingers' reach"):
        grasp.pregrasp_posture(layout["thumb"], 0.08)


def test_the_grasp_posture_keeps_the_finger_away_from_the_aligned_phalanges_singularity(monkeypatch):
    # With flexion 2 near 0 the contact map J^T (eq. 5) nearly loses a direction (the fingertip
    # along the aligned proximal and middle phalanges), F_ref settles in it and the grasp
    # force falls short of its command: the planner keeps every finger's weakest lever >= 4 mm
    # and refuses the old, nearly straight finger.
    from handbus.firmware_sim.world import HandWorld
    from handbus.controllers.catalog import paper3_hand_grasp as grasp
    from handbus.controllers.catalog import paper3_hand_layout as hand

    geometry = HandWorld.packaged().hand_geometry()
    layout = hand.hand_layout(geometry, np.asarray(geometry.wrist_position, dtype=float))
    for f in hand.FINGERS:
        for radius in (0.027, 0.022, 0.022 / math.cos(math.radians(35))):   # cylinder, cube faces
            q = grasp.pregrasp_posture(layout[f], radius)
            assert hand.contact_space(layout[f], np.ones(4)).weakest_lever(q) >= grasp.MIN_LEVER_M
    monkeypatch.setattr(grasp, "FLEX2_SHARE", -0.2)
    with pytest.raises(ValueError, match=r"near-singular \(weakest lever 1\.0 mm < 4 mm\)"):
        grasp.pregrasp_posture(layout["thumb"], 0.027)
