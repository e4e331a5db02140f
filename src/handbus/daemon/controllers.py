"""The controllers the daemon runs in its ControlLoop, all from the controller catalog
(handbus.controllers.catalog): the jog, the closing phase of a grasp, and every catalog grasp
controller whose device roles the rig has (force_servo, slip_grasp, handover_giver,
pid_grasp, fuzzy_slip, tactile_slip on the reference rig; tactile_adaptive_hand, with its own
approach and contact, on the three-finger hand).

The rig's device roles come from its rig file (``role = ...`` in each node); the tactile
arrays' taxel layout from the device layer; a hand's layout and finger wirings from its rig
file's ``[hand]`` and its drives' gear ratios, bound once the rig is up (handbus.rig_binding).
A controller the rig cannot serve is refused naming the missing role (`RoleError`).

Parameters: ``PARAMS`` is everything set_params may set: the grasp procedure's own (closing,
release) and every catalog grasp controller's. The first paper's controllers keep the daemon's
defaults of API version 1 (``delay_periods`` 5: a free-running loop over a real bus lags more
than lock-step's one period). A grasp builds its controller from the daemon's parameters with
the request's overrides on top, each checked against the controller's own spec.

The jog is a dead-man inside the loop itself: ``JogVelocity`` counts its hold time down by
the loop's dt and commands 0 once it has run out, whatever the MQTT link is doing.
"""

from __future__ import annotations

from typing import Any, Mapping

from handbus.controllers.catalog import CATALOG, GRASP_CONTROLLERS, DeviceRoles, Entry, ParamSpec
from handbus.controllers.catalog.close import ENTRY as CLOSE_ENTRY
from handbus.controllers.catalog.close import CloseOnObject
from handbus.controllers.catalog.jog import JogVelocity
from handbus.controllers.catalog.paper1_slip_grasp import ForceHold, SlipGraspController
from handbus.controllers.catalog.roles import FINGER_JOINT, RoleError

__all__ = ["CONTROLLERS", "FINGER_JOINT", "PARAMS", "CloseOnObject", "ForceHold", "JogVelocity", "RoleError",
           "SlipGraspController", "build", "closing", "entry_of", "is_hand_controller", "why_not"]

#: The grasp procedure's own parameters (closing on the object, releasing it).
_PROCEDURE = (
    *CLOSE_ENTRY.params,
    ParamSpec("close_timeout", 8.0, "s", "grasp: longest the fingers may take to touch (rig time)", 0.5, 60.0),
    ParamSpec("open_speed", 20.0, "rad/s", "release: motor speed opening the fingers", 0.5, 60.0),
    ParamSpec("open_time", 0.5, "s", "release: how long the fingers open", 0.0, 5.0),
)
#: API version 1's defaults where the daemon differs from the catalog's. g_dis (the hand's
#: disturbance observer): free-running over the bus the torque lands 0.3-0.8 of a period after
#: the state it answers; the paper's 140 rad/s at 9 ms (g_dis T = 1.26, lock-step's) has no
#: margin for that and diverged, 30 rad/s grasps and holds (tests/daemon/test_daemon_hand.py).
_DAEMON_DEFAULTS = {"delay_periods": 5.0, "g_dis": 30.0}


def _merged() -> dict[str, ParamSpec]:
    specs: dict[str, ParamSpec] = {}
    for p in _PROCEDURE:
        specs[p.name] = p
    for name in GRASP_CONTROLLERS:
        for p in CATALOG[name].params:
            if p.name not in specs:      # the first controller declaring a name sets its range
                default = _DAEMON_DEFAULTS.get(p.name, p.default)
                specs[p.name] = ParamSpec(p.name, default, p.unit, f"{name}: {p.help}", p.minimum, p.maximum)
    return specs


#: Everything set_params may set, checked here before it reaches a law.
PARAMS: dict[str, ParamSpec] = _merged()

#: The grasp controllers, name -> what it does (info.controllers).
CONTROLLERS = {name: f"{CATALOG[name].paper}: {CATALOG[name].summary}" for name in GRASP_CONTROLLERS}


#: Why a hand's controller is refused on a loop that reads the last SYNC's state (measured:
#: docs/design-decisions.md, "The hand through the daemon").
STALE_INPUTS_HAND = ("the hand's controllers need each period's own state: with --cycle-inputs latest the cycle "
                     "reads the last SYNC's, and the disturbance observers diverged on that period of delay "
                     "(every joint at its torque limit within 0.3 s); run the daemon with --cycle-inputs this-sync "
                     "(the default) or lock-step")


def why_not(entry: Entry, roles: DeviceRoles, *, inputs_fresh: bool) -> list[str]:
    """Why this daemon cannot run ``entry`` (empty: it can): the rig's missing roles and
    properties, or a hand's controller on a loop that reads the last SYNC's state
    (``inputs_fresh`` False: free-running without waiting for each SYNC's answers)."""
    problems = entry.missing(roles)
    if not problems and is_hand_controller(entry) and not inputs_fresh:
        problems.append(STALE_INPUTS_HAND)
    return problems


def is_hand_controller(entry: Entry) -> bool:
    """A controller of a multi-finger hand (torque-mode finger joints), not of the gripper."""
    return any(use.role == FINGER_JOINT for use in entry.roles)


def entry_of(name: str) -> Entry:
    """The catalog grasp controller ``name`` (ValueError listing them if there is none)."""
    if name not in CONTROLLERS:
        raise ValueError(f"no grasp controller '{name}' (controllers: {', '.join(CONTROLLERS)})")
    return CATALOG[name]


def controller_params(entry: Entry, params: Mapping[str, Any]) -> dict:
    """The entry's parameters from the daemon's (names the entry does not take are left out)."""
    names = {p.name for p in entry.params}
    return {k: v for k, v in params.items() if k in names}


def build(name: str, roles: DeviceRoles, params: Mapping[str, Any], period_s: float):
    """Grasp controller ``name`` bound to the rig's roles, its stability checked at ``period_s``
    (MissingRoleError naming the role; ValueError for a parameter or unstable gains)."""
    entry = entry_of(name)
    return entry.build(roles, controller_params(entry, params), period_s)


def closing(roles: DeviceRoles, params: Mapping[str, Any], period_s: float) -> CloseOnObject:
    return CLOSE_ENTRY.build(roles, controller_params(CLOSE_ENTRY, params), period_s)
