"""Every catalog controller the rig serves runs through hand-daemon on the emulated rig
(--sim: the hand-sim child free-running over udp_multicast on a private port) and does its
job: it holds the object once the table has dropped away from under it. `controllers` lists
the catalog with each controller's parameters and roles; a controller the rig cannot serve
is refused naming the missing role (the three-finger hand has no gripper)."""

from __future__ import annotations

import asyncio
import statistics
import subprocess
import sys

import pytest

from daemon_fixtures import broker, daemon  # noqa: F401 (fixtures)
from daemon_fixtures import ROOT, Api, running_daemon

GRAVITY = 9.81
OBJECT_MASS_KG = 0.2           # rigs/reference.toml [sim]
TABLE_DROP_M = 0.02
#: Per grasp controller: the request's overrides (a force the 0.2 kg object at mu 0.4 needs:
#: m g / (2 mu) = 2.45 N per finger, so the constant-force controllers get more).
GRASPS = {
    "force_servo": {"force": 3.5},
    "slip_grasp": {},
    "handover_giver": {},
    "pid_grasp": {"force": 4.0},
    "fuzzy_slip": {},
    "tactile_slip": {},
}


def _recent(api: Api, device: str, key: str, n: int = 20) -> float:
    return statistics.fmean(m[key] for m in api.telemetry(device)[-n:])


async def _settled(api: Api, seconds: float) -> None:
    """``seconds`` of rig time, read from the telemetry's sample times."""
    start = api.telemetry("ft_left")[-1]["t"]
    await api.wait_for(lambda: api.telemetry("ft_left")[-1]["t"] > start + seconds, timeout_s=120,
                       what=f"{seconds:g} s of rig time")


def test_controllers_lists_the_catalog_with_parameters_roles_and_what_the_rig_serves(broker, daemon):
    async def go():
        async with Api(broker, "t1") as api:
            return await api.ok("controllers")
    result = asyncio.run(go())
    entries = {c["name"]: c for c in result["controllers"]}
    assert set(GRASPS) <= set(entries) and {"close_on_object", "jog"} <= set(entries)
    assert result["grasp_controllers"] == list(GRASPS)
    assert result["roles"]["finger_ft"] == ["ft_left", "ft_right"]
    fuzzy = entries["fuzzy_slip"]
    assert fuzzy["servable"] and "fifth paper" in fuzzy["paper"]
    spec = {p["name"]: p for p in fuzzy["params"]}["force_range"]
    assert spec["unit"] == "N" and spec["default"] == 8.0 and spec["minimum"] < 8.0 < spec["maximum"] and spec["help"]
    assert {r["role"] for r in fuzzy["roles"]} == {"gripper", "finger_ft"}


def test_handctl_daemon_controllers_prints_the_catalog_with_the_daemons_values(broker, daemon):
    done = subprocess.run([sys.executable, "-m", "handbus.handctl.main", "daemon", "controllers",
                           "--mqtt", broker.url("operator"), "--rig-id", "t1"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert "fuzzy_slip (grasp, fifth paper" in done.stdout and ": serves" in done.stdout, done.stdout
    assert "force_range=8 N [0.5..40]" in done.stdout, done.stdout
    # the daemon's own default (API v1) where it differs from the catalog's
    assert "delay_periods=5 (default 1) periods [1..20]" in done.stdout, done.stdout


@pytest.mark.parametrize("name", list(GRASPS))
async def test_each_catalog_grasp_controller_holds_the_object_when_the_table_drops(broker, daemon, name):
    async with Api(broker, "t1") as api:
        await api.subscribe("telemetry/ft_left")
        await api.subscribe("telemetry/ft_right")
        await api.ok("arm")
        await api.ok("enable")                  # the gripper (velocity) and the table (homed once)
        await api.ok("set_params", {"close_timeout": 60.0})
        try:
            result = await api.ok("grasp", {"controller": name, **GRASPS[name]}, timeout_s=120)
            assert result["controller"] == name
            await _settled(api, 1.0)
            await api.ok("jog", {"axis": "table", "by": -TABLE_DROP_M}, timeout_s=120)
            await _settled(api, 1.0)
            status = (await api.ok("info"))["active"]
            assert name in status, f"{name} is no longer running: {status}"
            weight = _recent(api, "ft_left", "fx") + _recent(api, "ft_right", "fx")
            squeeze = min(_recent(api, "ft_left", "fz"), _recent(api, "ft_right", "fz"))
            # Held: the fingers carry the whole weight (the table is 20 mm below) and squeeze.
            assert weight == pytest.approx(OBJECT_MASS_KG * GRAVITY, rel=0.25), (name, weight, squeeze)
            assert squeeze > 1.0, (name, weight, squeeze)
            # Back under the object (1 mm short), then let go onto it.
            await api.ok("jog", {"axis": "table", "by": TABLE_DROP_M - 0.001}, timeout_s=120)
        finally:
            await api.ok("release")
            await api.wait_for(lambda: api.telemetry("ft_left")[-1]["fz"] < 0.2, timeout_s=60, what="fingers open")
            await _settled(api, 0.6)
            await api.ok("jog", {"axis": "table", "by": 0.001}, timeout_s=120)
            await api.ok("disarm")


async def test_a_live_switch_between_catalog_controllers_is_bumpless_and_keeps_holding(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.subscribe("telemetry/ft_left")
        await api.ok("arm")
        await api.ok("enable", {"device": "gripper"})
        await api.ok("set_params", {"close_timeout": 60.0})
        try:
            await api.ok("grasp", {"controller": "slip_grasp"}, timeout_s=120)
            await _settled(api, 1.0)
            before = _recent(api, "ft_left", "fz")
            switched = await api.ok("select_controller", {"name": "fuzzy_slip"})
            assert switched["switched_live"] is True
            await _settled(api, 0.3)
            assert "fuzzy_slip" in (await api.ok("info"))["active"]
            assert api.telemetry("ft_left")[-1]["fz"] > 0.5 * before
        finally:
            await api.ok("select_controller", {"name": "force_servo"})
            await api.ok("release")
            await api.wait_for(lambda: api.telemetry("ft_left")[-1]["fz"] < 0.2, timeout_s=60, what="fingers open")
            await api.ok("disarm")


async def test_bad_controller_parameters_are_refused_before_anything_moves(broker, daemon):
    async with Api(broker, "t1") as api:
        await api.ok("arm")
        await api.ok("enable", {"device": "gripper"})
        try:
            reply = await api.request("grasp", {"controller": "fuzzy_slip", "force_range": 1000.0})
            assert reply["error"]["code"] == "bad_params" and "force_range" in reply["error"]["message"]
            reply = await api.request("grasp", {"controller": "fuzzy_slip", "k_gp": 0.1})
            assert reply["error"]["code"] == "bad_params" and "no parameter 'k_gp'" in reply["error"]["message"]
            reply = await api.request("grasp", {"controller": "no_such"})
            assert reply["error"]["code"] == "bad_params" and "fuzzy_slip" in reply["error"]["message"]
            assert (await api.ok("info"))["active"] == []
        finally:
            await api.ok("disarm")


def test_the_three_finger_hand_is_refused_the_gripper_controllers_naming_the_missing_role(broker, tmp_path):
    async def go():
        async with Api(broker, "t3") as api:
            listed = await api.ok("controllers")
            await api.ok("arm")
            refused = await api.request("grasp", {"controller": "slip_grasp"})
            selected = await api.request("select_controller", {"name": "fuzzy_slip"})
            await api.ok("disarm")
            return listed, refused, selected
    with running_daemon(broker, "t3", tmp_path, rig_path=ROOT / "rigs" / "three_finger.toml"):
        listed, refused, selected = asyncio.run(go())
    assert listed["grasp_controllers"] == ["tactile_adaptive_hand"]      # its own: tests/daemon/test_daemon_hand.py
    slip = next(c for c in listed["controllers"] if c["name"] == "slip_grasp")
    assert not slip["servable"] and "role 'gripper'" in slip["missing"][0]
    for reply in (refused, selected):
        assert reply["error"]["code"] == "unknown_device", reply
        assert "role 'gripper'" in reply["error"]["message"], reply
