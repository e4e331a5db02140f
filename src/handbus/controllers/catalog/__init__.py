"""The controller catalog: each paper's composed controller as a named entry with its
parameter specs, the device roles it reads and commands, and its stability check
(``Entry.build`` refuses a rig without the roles, bad parameters and unstable gains before
anything runs). The experiments and the daemon take their controllers from here.

    entry = CATALOG["slip_grasp"]
    controller = entry.build(rig_binding.bound_roles(spec), {"mu": 0.5}, period_s=0.002)   # handbus.rig_binding

| entry             | module                  | paper, equations                                   |
|-------------------|-------------------------|----------------------------------------------------|
| close_on_object   | close                   | first paper, the approach of Figs. 8-9             |
| force_servo       | paper1_slip_grasp       | first paper, Fig. 7 PI force servo                 |
| slip_grasp        | paper1_slip_grasp       | first paper, eq. 12 over Fig. 7                    |
| handover_giver    | paper2_handover         | second paper, eq. 9 (giver) over Fig. 7            |
| pid_grasp         | paper4_pid_grasp        | fourth paper, eqs. 1, 9-11                         |
| fuzzy_slip        | paper5_fuzzy_grasp      | fifth paper, FLC2 (Table II)                       |
| tactile_slip      | tactile_slip            | third paper, eqs. 13-20 over Fig. 7                |
| tactile_adaptive_hand | paper3_hand_grasp (law: paper3_tactile_adaptive) | third paper, eqs. 1-12 per finger, 13-22 (three fingers) |
| force_position_finger | paper3_force_position | third paper, eqs. 1-12 on one finger (Figs. 9-10) |
| finger_press      | paper3_finger_press     | the same finger to its posture, then pressing with F_max (hand-daemon press) |
| jog               | jog                     | the operator's dead-man jog                        |

Rig properties come from the rig: which nodes are the gripper and the fingertips from its
device roles (`roles`), the taxel layout from the device layer and a hand's kinematics
from whoever has them (``DeviceRoles.properties``; an entry lists what it needs in ``needs``).

Imports only handbus.controllers (laws, runtime), numpy and the standard library.
"""

from __future__ import annotations

from handbus.controllers.catalog import (close, jog, paper1_slip_grasp, paper2_handover, paper3_force_position,
                                         paper3_finger_press, paper3_hand_grasp, paper4_pid_grasp, paper5_fuzzy_grasp, tactile_slip)
from handbus.controllers.catalog.roles import DeviceRoles, RoleError, TwoFingerGripper
from handbus.controllers.catalog.spec import Entry, MissingRoleError, ParamSpec, RoleUse, UnstableError

CATALOG: dict[str, Entry] = {e.name: e for e in (
    close.ENTRY, paper1_slip_grasp.FORCE_SERVO, paper1_slip_grasp.SLIP_GRASP, paper2_handover.ENTRY,
    paper4_pid_grasp.ENTRY, paper5_fuzzy_grasp.ENTRY, tactile_slip.ENTRY, paper3_hand_grasp.ENTRY,
    paper3_force_position.ENTRY, paper3_finger_press.ENTRY, jog.ENTRY,
)}

#: The entries that hold an object once the fingers have closed on it (what grasp runs).
GRASP_CONTROLLERS = tuple(name for name, e in CATALOG.items() if e.kind == "grasp")


def entry(name: str) -> Entry:
    try:
        return CATALOG[name]
    except KeyError:
        raise ValueError(f"no controller '{name}' in the catalog (controllers: {', '.join(CATALOG)})") from None


def servable(roles: DeviceRoles) -> list[str]:
    """The names of the entries whose device roles this rig has."""
    return [name for name, e in CATALOG.items() if not e.missing(roles)]


__all__ = ["CATALOG", "GRASP_CONTROLLERS", "DeviceRoles", "Entry", "MissingRoleError", "ParamSpec", "RoleError",
           "RoleUse", "TwoFingerGripper", "UnstableError", "entry", "servable"]
