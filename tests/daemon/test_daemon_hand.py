"""The three-finger hand's catalog controller runs through hand-daemon (rigs/three_finger.toml,
--sim over udp_multicast on a private port) and does its job: the daemon binds the hand's
layout and drive trains after bring-up, `grasp` runs the catalog's procedure (approach,
contact, hold, adapt) with the finger joints in torque mode, and the object rises with the
hand when the emulated arm lifts it (`sim_arm`, whose reply gives the emulator's ground
truth); `release` lets go and the object stays on the table when the hand lifts again.

It works free-running, each period's cycle reading the state its own SYNC sampled
(``--cycle-inputs this-sync``, the default), and lock-step (``--sim-clock lock-step``: the
daemon steps the emulator a period per tick, as the experiment does). With the last SYNC's
state (``--cycle-inputs latest``) the disturbance observers diverged, so such a daemon lists
the controller as not served, saying why, and refuses it before anything moves."""

from __future__ import annotations

import asyncio

import pytest

from daemon_fixtures import broker  # noqa: F401 (fixture)
from daemon_fixtures import ROOT, Api, running_daemon

LIFT_M = 0.02
#: Held: the object rises with the hand to within this (m; the pads' layer shears a little
#: under the weight). Dropped or left: it does not rise at all.
HELD_TOLERANCE_M = 0.004


THREE_FINGER = ROOT / "rigs" / "three_finger.toml"


CLOCKS = {"free-running": (), "lock-step": ("--sim-clock", "lock-step")}


@pytest.fixture(scope="module", params=list(CLOCKS))
def hand_daemon(request, broker, tmp_path_factory):  # noqa: F811
    with running_daemon(broker, "t3h", tmp_path_factory.mktemp("hand"), *CLOCKS[request.param],
                        rig_path=THREE_FINGER) as d:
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
