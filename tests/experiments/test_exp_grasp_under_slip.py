"""grasp-under-slip (first paper, Figs. 8-9): the whole run on the emulated rig at both
accelerations, and its controllers and checks on their own (no bus)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from handbus.controllers.runtime import ControlLoop, StabilityError
from handbus.handctl import main as handctl
from handbus.experiments import grasp_under_slip as gus

PAPER = gus.EXPERIMENT.resolve({})


# -- the experiment, end to end -----------------------------------------------------------
@pytest.mark.timeout(120)
def test_both_accelerations_hold_the_object_with_eq12_force(tmp_path, capsys):
    status = handctl.main(["run", "grasp-under-slip", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    failed = [c for c in metrics["checks"] if not c["passed"]]
    assert status == 0, f"failed checks: {failed}\n{out}"
    assert len(metrics["checks"]) == 6 and not failed
    png = tmp_path / "grasp-under-slip.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    assert "6 of 6 checks passed" in out and "s simulated" in out

    runs = metrics["metrics"]["per_acceleration"]
    assert set(runs) == {"0.3", "2"}
    weight = PAPER["mass"] * gus.GRAVITY
    for run in runs.values():
        # the F/T boards feel the whole weight once the object hangs in the fingers
        assert run["weight_felt_N"] == pytest.approx(weight, rel=0.02)
        # eq. 12 in steady state: F = f/mu + Fi, i.e. F0 + 1 N on F0 = m g / (2 mu)
        assert run["F0_hanging_N"] == pytest.approx(weight / (2 * PAPER["mu"]), rel=0.02)
        assert run["final_F_over_F0"] == pytest.approx(1 + PAPER["contact_force"] / run["F0_hanging_N"], rel=0.03)
        # the slip term drove the reference well above the static eq. 12 value while slipping
        assert run["peak_reference_N"] > 2 * (run["F0_hanging_N"] + PAPER["contact_force"])
        assert 0 < run["slip_distance_mm"] < 5 and run["end_object_speed_mm_s"] < 1
        assert abs(run["reaction_time_s"]) < 0.05
    # first paper: the faster the table drops, the further the object slips and the harder it is gripped
    assert runs["2"]["slip_distance_mm"] > runs["0.3"]["slip_distance_mm"]
    assert runs["2"]["peak_grasp_force_N"] > runs["0.3"]["peak_grasp_force_N"]


# -- the controllers, without a bus ------------------------------------------------------
def _inputs(fx: tuple[float, float], fz: tuple[float, float]) -> dict:
    return {"ft_left": {"wrench": np.array([fx[0], 0, fz[0], 0, 0, 0.0])},
            "ft_right": {"wrench": np.array([fx[1], 0, fz[1], 0, 0, 0.0])}}


def _controller(mu=0.4, fi=1.0, k=8.0):
    return gus.SlipGraspController(gus.GraspForceLaw(mu, fi, k), gus.servo_for({"kp": None, "ki": None}))


def test_the_reference_is_eq12_on_the_per_finger_friction_force():
    ctrl = _controller()
    still = _inputs((1.0, 0.96), (3.4, 3.5))
    ctrl.on_activate(still, {"gripper": 0.0})
    for _ in range(10):
        ctrl.update(still, 0.002)
    assert ctrl.reference == pytest.approx(0.98 / 0.4 + 1.0)        # f = mean Fx, df = 0
    # the felt weight grows 0.1 N per finger: k df / mu adds 8 * 0.1 / 0.4 = 2 N for 10 ms
    grown = _inputs((1.1, 1.06), (3.4, 3.5))
    ctrl.update(grown, 0.002)
    assert ctrl.reference == pytest.approx((1.08 + 8 * 0.1) / 0.4 + 1.0)
    assert ctrl.dv == pytest.approx(0.1)                              # dV = df - mu dF, dF = 0
    for _ in range(5):
        ctrl.update(grown, 0.002)
    assert ctrl.reference == pytest.approx(1.08 / 0.4 + 1.0)


def test_the_grasp_controller_starts_bumpless_and_squeezes_when_short_of_eq12():
    ctrl = _controller()
    # F already at eq. 12's value for f = 0: the first command is the one handed over
    at_reference = _inputs((0.0, 0.0), (1.0, 1.0))
    ctrl.on_activate(at_reference, {"gripper": 0.0})
    assert ctrl.update(at_reference, 0.002)["gripper"] == pytest.approx(0.0, abs=1e-9)
    # the weight arrives: the servo closes (positive motor speed squeezes)
    loaded = _inputs((0.5, 0.5), (1.0, 1.0))
    assert ctrl.update(loaded, 0.002)["gripper"] > 0.5
    assert ctrl.command <= gus.SERVO_LIMIT_RAD_S


def test_the_loop_refuses_gains_the_stability_check_rejects():
    ctrl = gus.SlipGraspController(gus.GraspForceLaw(0.4), gus.servo_for({"kp": 5.0, "ki": None}))
    assert _controller().check_stability(0.002) is None
    with pytest.raises(ValueError, match="unstable"):
        ctrl.check_stability(0.002)

    class Device:
        name, faulted, fault = "dev", False, None
        position = velocity = current = torque = 0.0
        latest_valid = None

        def command_velocity(self, v): ...

        def command_torque(self, t): ...

    class Ticker:
        period_s = 0.002

        async def tick(self): ...

    loop = ControlLoop({"gripper": Device(), "ft_left": Device(), "ft_right": Device()}, Ticker(), 0.002)
    with pytest.raises(StabilityError, match="refuses the loop period 2 ms"):
        loop.activate(ctrl)


def test_closing_brakes_toward_the_contact_and_stops_at_the_touch():
    close = gus.CloseOnObject(contact_angle=25.0)
    free = _inputs((0, 0), (0.0, 0.0))
    close.on_activate({"gripper": {"position": 1.0}, **free}, {})

    def speed(position, fz=(0.0, 0.0)):
        return close.update({"gripper": {"position": position}, **_inputs((0, 0), fz)}, 0.002)["gripper"]

    assert speed(1.0) == gus.APPROACH_SPEED
    near = speed(1.0 + 24.0)                                  # 1 rad before the contact
    assert gus.TOUCH_SPEED < near < gus.APPROACH_SPEED
    assert speed(1.0 + 25.0) == pytest.approx(gus.TOUCH_SPEED)
    assert speed(1.0 + 25.2, fz=(0.3, 0.05)) == pytest.approx(gus.TOUCH_SPEED) and not close.touched
    assert speed(1.0 + 25.3, fz=(0.3, 0.2)) == 0.0 and close.touched


# -- the checks fail when they should ---------------------------------------------------
def _trace(*, dip_after_catch: bool = False, slip_m: float = 3e-4, lagging_servo: bool = False) -> gus.Trace:
    """The shape of a held run: f 0 on the table, f = mu F while slipping (30 ms), then
    F = f/mu + Fi with f = m g / 2 per finger."""
    mu, fi, period = PAPER["mu"], PAPER["contact_force"], gus.RIG_PERIOD_S
    hang = PAPER["mass"] * gus.GRAVITY / 2
    trace = gus.Trace(acceleration=0.3, move_end=0.3, end_between_fingers=True,
                      end_pad_forces=(3.4, 3.4), end_object_speed=0.0)
    for t in np.arange(-0.4, 1.0, period):
        if t < 0:
            f, F = 0.0, fi
        elif t < 0.03:
            F = fi + 60.0 * t
            f = mu * F
        else:
            f, F = hang, hang / mu + fi
        ref = f / mu + fi
        if lagging_servo and t > 0.4:
            F = ref - 0.3
        if dip_after_catch and 0.6 <= t < 0.65:
            F = 0.9 * f / mu
        trace.t.append(float(t)); trace.grasp.append(F); trace.friction.append(f); trace.reference.append(ref)
        trace.dv.append(0.0); trace.command.append(0.0); trace.table.append(0.0)
        trace.slip.append(0.0 if t < 0 else min(slip_m, slip_m * t / 0.03))
    return trace


def _verdicts(trace) -> list[bool]:
    return [c.passed for c in gus.evaluate(trace, PAPER)[1]]


def test_checks_pass_on_a_held_run_and_fail_on_each_fault():
    assert _verdicts(_trace()) == [True, True, True]
    assert _verdicts(_trace(slip_m=6e-3)) == [False, True, True]            # slid out of reach
    assert _verdicts(_trace(lagging_servo=True)) == [True, False, True]     # F off eq. 12
    held, _, no_slip = _verdicts(_trace(dip_after_catch=True))              # slipped again
    assert held and not no_slip
    dropped = _trace()
    dropped.end_between_fingers = False
    assert _verdicts(dropped)[0] is False
    metrics = gus.evaluate(_trace(), PAPER)[0]
    assert metrics["slip_caught_s"] == pytest.approx(0.03, abs=2 * gus.RIG_PERIOD_S)
    assert math.isfinite(metrics["reaction_time_s"])
