"""The three-finger hand's catalog controller runs through hand-daemon (rigs/three_finger.toml,
--sim over udp_multicast on a private port) and does its job: the daemon binds the hand's
layout and drive trains after bring-up, `grasp` runs the catalog's procedure (approach,
contact, hold, adapt) with the finger joints in torque mode, and the object rises with the
hand when the emulated arm lifts it (`sim_arm`, whose reply gives the emulator's ground
truth); `release` lets go and the object stays on the table when the hand lifts again.

The tests run it both free-running (each period's cycle reading the state its own SYNC
sampled, ``--cycle-inputs this-sync``, the default) and lock-step (``--sim-clock lock-step``:
the daemon steps the emulator a period per tick, as the experiment does), scheduled as
deployed (DEPLOYED). With the last SYNC's state (``--cycle-inputs latest``) the disturbance
observers diverged, so such a daemon lists the controller as not served, saying why, and
refuses it before anything moves.

Last, `press` runs the catalog's finger_press: the thumb to its start posture, then against
the emulated wall (`sim_wall`) in the force-constrained position mode, holding F_max."""

from __future__ import annotations

import asyncio
import statistics

import pytest

from daemon_fixtures import broker  # noqa: F401 (fixture)
from daemon_fixtures import ROOT, Api, running_daemon

LIFT_M = 0.02
#: Held: the object rises with the hand to within this (m; the pads' layer shears a little
#: under the weight). Dropped or left: it does not rise at all.
HELD_TOLERANCE_M = 0.004


THREE_FINGER = ROOT / "rigs" / "three_finger.toml"


#: Scheduled as deployed (deploy/systemd): the control thread and hand-sim's simulation
#: thread under SCHED_FIFO (handbus.realtime). Free-running, the emulator stands in for
#: drives that answer every SYNC on time; at normal priority on two shared cores it answered
#: late whenever another process ran, and the grasp failed (docs/design-decisions.md, "The
#: hand through a free-running daemon"). Without root or CAP_SYS_NICE it runs at normal
#: priority, with a warning.
DEPLOYED = {"HANDBUS_RT_PRIORITY": "20"}


@pytest.fixture(scope="module", params=["free-running", "lock-step"])
def hand_daemon(broker, tmp_path_factory, request):  # noqa: F811
    # Free-running: the paced loop, each cycle on its own SYNC's answers (the default). Lock-
    # step: the daemon steps the emulator a period per tick, as the experiment does.
    with running_daemon(broker, "t3h", tmp_path_factory.mktemp("hand"), "--sim-clock", request.param,
                        rig_path=THREE_FINGER, env=DEPLOYED) as d:
        yield d


def test_a_daemon_on_the_last_syncs_state_refuses_the_hand_controller_saying_why(broker, tmp_path):  # noqa: F811
    async def go():
        async with Api(broker, "t3f") as api:
            listed = await api.ok("controllers")
            await api.ok("arm")
            refused = await api.request("grasp", {"controller": "tactile_adaptive_hand"})
            info = await api.ok("info")
            await api.ok("disarm")
            return listed, refused, info
    with running_daemon(broker, "t3f", tmp_path, "--cycle-inputs", "latest", rig_path=THREE_FINGER):
        listed, refused, info = asyncio.run(go())
    assert listed["grasp_controllers"] == []
    entry = next(c for c in listed["controllers"] if c["name"] == "tactile_adaptive_hand")
    assert not entry["servable"] and "--cycle-inputs this-sync" in entry["missing"][0], entry
    assert refused["error"]["code"] == "unknown_device" and "last SYNC's" in refused["error"]["message"], refused
    assert info["active"] == [] and info["clock"] == "free-running" and info["sync"]["inputs_wait_s"] is None


async def test_the_hand_lists_its_controller_and_selects_it_by_default(broker, hand_daemon):  # noqa: F811
    async with Api(broker, "t3h") as api:
        listed = await api.ok("controllers")
    assert listed["grasp_controllers"] == ["tactile_adaptive_hand"]
    assert listed["selected"] == "tactile_adaptive_hand"
    entry = next(c for c in listed["controllers"] if c["name"] == "tactile_adaptive_hand")
    assert entry["servable"] and not entry["missing"]
    assert {p["name"] for p in entry["params"]} >= {"initial_force", "object_radius", "object_shape"}
    # the gripper's controllers are still refused, naming the role
    slip = next(c for c in listed["controllers"] if c["name"] == "slip_grasp")
    assert not slip["servable"] and "role 'gripper'" in slip["missing"][0]


async def test_bad_hand_parameters_are_refused_before_anything_moves(broker, hand_daemon):  # noqa: F811
    async with Api(broker, "t3h") as api:
        await api.ok("arm")
        try:
            reply = await api.request("grasp", {"controller": "tactile_adaptive_hand", "object_radius": 0.055})
            assert reply["error"]["code"] == "bad_params", reply
            assert "out of the fingers' reach" in reply["error"]["message"], reply
            reply = await api.request("grasp", {"law": 1.5})
            assert reply["error"]["code"] == "bad_params" and "whole number" in reply["error"]["message"], reply
            assert (await api.ok("info"))["active"] == []
        finally:
            await api.ok("disarm")


async def test_the_tactile_adaptive_hand_grasps_and_holds_the_cylinder_as_the_arm_lifts_it(broker, hand_daemon):  # noqa: F811
    async with Api(broker, "t3h") as api:
        refused = await api.request("sim_arm", {"height": LIFT_M})
        assert refused["error"]["code"] == "not_armed", refused          # it moves the hand: armed only
        await api.ok("arm")
        await api.ok("set_params", {"close_timeout": 60.0})
        try:
            result = await api.ok("grasp", {"controller": "tactile_adaptive_hand"}, timeout_s=180)
            assert result["controller"] == "tactile_adaptive_hand" and result["phase"] == "adapting", result
            # every pad felt its share of the initial 0.3 N thumb force (20 % of it at least)
            assert all(f >= 0.2 * 0.3 * 0.6 for f in result["pad_forces"].values()), result
            start = await api.ok("sim_arm", {"height": 0.0, "time_s": 0.1}, timeout_s=120)
            lifted = await api.ok("sim_arm", {"height": LIFT_M, "time_s": 2.0}, timeout_s=120)
            await asyncio.sleep(0.5)
            held = await api.ok("sim_arm", {"height": LIFT_M, "time_s": 0.5}, timeout_s=120)
            info = await api.ok("info")
            assert "tactile_adaptive_hand" in info["active"], info
            rise = held["object_position"][2] - start["object_position"][2]
            assert lifted["arm_height"] == pytest.approx(LIFT_M, abs=1e-3)
            assert rise == pytest.approx(LIFT_M, abs=HELD_TOLERANCE_M), (start, lifted, held)
            # down again, then let go: the controller stops once the fingertips are open
            await api.ok("sim_arm", {"height": 0.0, "time_s": 2.0}, timeout_s=120)
            released = await api.ok("release")
            assert released["releasing"] == "tactile_adaptive_hand" and released["opening_s"] > 0
            for _ in range(200):
                if not (await api.ok("info"))["active"]:
                    break
                await asyncio.sleep(0.1)
            assert (await api.ok("info"))["active"] == []
            again = await api.ok("sim_arm", {"height": LIFT_M, "time_s": 1.0}, timeout_s=120)
            left = await api.ok("sim_arm", {"height": 0.0, "time_s": 1.0}, timeout_s=120)
            # let go: the hand rose without it
            assert again["object_position"][2] - start["object_position"][2] == pytest.approx(0.0, abs=0.002)
            assert left["arm_height"] == pytest.approx(0.0, abs=1e-3)
        finally:
            await api.ok("disarm")


async def test_a_finger_presses_the_wall_with_f_max_in_the_force_constrained_mode(broker, hand_daemon):  # noqa: F811
    # Last in the module: the wall takes the object out of the fingers' way.
    f_max = 0.5
    async with Api(broker, "t3h") as api:
        await api.ok("arm")
        try:
            await api.ok("sim_wall", {"finger": "thumb", "gap": 0.005}, timeout_s=60)
            result = await api.ok("press", {"finger": "thumb", "f_max": f_max, "travel": 0.012}, timeout_s=120)
            assert result["controller"] == "finger_press" and result["phase"] == "pressing", result
            # the commanded travel goes 7 mm through the wall; the mode holds the force at F_max
            # (on the mean: the 0.08 N m gear friction makes it hunt, as in wall-push)
            await api.subscribe("telemetry/ft_thumb")
            start = (await api.ok("sim_arm", {"height": 0.0, "time_s": 0.1}, timeout_s=120))["sim_time"]
            truth = []
            while (reply := await api.ok("sim_arm", {"height": 0.0, "time_s": 0.1}, timeout_s=120))["sim_time"] < start + 2.0:
                truth.append(reply["contact_forces"]["thumb"])
            measured = [m["fz"] for m in api.telemetry("ft_thumb")[-50:]]
            assert statistics.fmean(truth) == pytest.approx(f_max, rel=0.15), truth
            assert statistics.fmean(measured) == pytest.approx(f_max, rel=0.15), measured
            assert "finger_press" in (await api.ok("info"))["active"]
            released = await api.ok("release")
            assert released["releasing"] == "finger_press"
            for _ in range(200):
                if not (await api.ok("info"))["active"]:
                    break
                await asyncio.sleep(0.1)
            assert (await api.ok("info"))["active"] == []
            truth = await api.ok("sim_arm", {"height": 0.0, "time_s": 0.1}, timeout_s=120)
            assert truth["contact_forces"]["thumb"] < 0.05, truth                      # off the wall
        finally:
            await api.ok("disarm")
